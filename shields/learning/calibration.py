"""Calibration of a residual model's one-sided bound on held-out data, and a conformal ``β``.

The learned shields enforce, per barrier ``i``, the cone ``ψ̂_i + μ_i − β σ_i ≥ 0``
(:class:`~shields.learning.GPCBFShield`, :mod:`shields.learning.cone`): the true condition
``ψ_i = ψ̂_i + Δ_i`` then holds wherever the true residual lies *above* the lower bound,

    Δ_i(x, u) ≥ μ_i(x, u) − β σ_i(x, u),     μ_i = mean_i · ū,  σ_i = ‖L_iᵀ ū‖,  ū = [1; u].

That is the side checked here. With held-out targets ``z_j`` (a :class:`ResidualDataset` the model was
not fitted on) the *normalised residual* of row ``i`` at point ``j`` is

    r_ij = (μ_i(x_j, u_j) − z_ij) / σ_i(x_j, u_j)

(``+inf`` where ``σ = 0`` and ``μ > z``, ``−inf`` where ``σ = 0`` and ``μ ≤ z``): the bound holds at
``j`` iff ``r_ij ≤ β``. :func:`coverage` is the fraction of held-out points where it holds, per row
and over all rows; a Gaussian posterior that is right gives ``Φ(β)`` (0.99 at ``β = 2.326``).

**Split-conformal β** (:func:`conformal_beta`; V. Vovk, A. Gammerman, G. Shafer, *Algorithmic
Learning in a Random World*, Springer 2005; A. N. Angelopoulos, S. Bates, "A gentle introduction to
conformal prediction and distribution-free uncertainty quantification", arXiv:2107.07511, 2021, §1
and Thm. D.1). With ``n`` held-out scores ``r_1 … r_n`` of one row and ``k = ⌈(n + 1)(1 − δ)⌉``,
``β = r_(k)``, the ``k``-th smallest (the ``k/n`` empirical quantile). If a new point's score is
exchangeable with the held-out ones (e.g. all are i.i.d. draws of the same distribution), then

    1 − δ ≤ P(r_new ≤ β) ≤ 1 − δ + 1/(n + 1)

marginally over the held-out set and the new point, *whatever* the residual's distribution and
however wrong the GP is; conditionally on the held-out set the coverage is Beta(k, n + 1 − k)
distributed (Angelopoulos & Bates §3.2), so a finite test set sees a spread around it. ``k > n``
(``n < 1/δ − 1``) admits no finite ``β``: :func:`conformal_beta` raises. With several rows the shield
uses one ``β`` for all of them: the maximum of the per-row quantiles, so each row keeps its own
guarantee. A negative quantile is raised to 0 (the shield needs ``β ≥ 0``; a larger ``β`` only covers
more).

What exchangeability does *not* give: the shield's closed loop draws states from a different
distribution than the data episodes (the filter moves the trajectory; a new policy visits new states),
points of one trajectory are correlated (split by episode, :func:`split_holdout`, where there are
several), and the guarantee is per (state, input) marginally, not over the steps of an episode.
Check the coverage where the shield is used (``scripts/reproduce_learning.py`` reports it on the
evaluation episodes).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shields.learning.dataset import ResidualDataset

__all__ = [
    "Calibration",
    "Coverage",
    "calibrate",
    "conformal_beta",
    "conformal_quantile",
    "coverage",
    "normalised_residuals",
    "split_holdout",
]

logger = logging.getLogger("shields.learning")


def _check_delta(delta: Any) -> float:
    if isinstance(delta, bool) or not isinstance(delta, (int, float, np.floating)) or not 0 < delta < 1:
        raise ValueError(f"delta must be a number in (0, 1), got {delta!r}")
    return float(delta)


def normalised_residuals(predictor: Any, data: ResidualDataset) -> np.ndarray:
    """``r_ij = (μ_i − z_ij)/σ_i`` at every row of ``data`` (``(N, n_outputs)``; NaN where invalid).

    ``predictor`` follows :class:`~shields.learning.ResidualPredictor` (``predict(x, params)`` →
    ``(mean (n_out, m+1), L (n_out, m+1, r))``); ``data`` holds the states, parameters, applied inputs
    and residual targets (in the condition's units) of points the predictor was not fitted on.
    Infinite where ``σ = 0`` (see the module docstring).
    """
    if not isinstance(data, ResidualDataset):
        raise TypeError(f"data must be a ResidualDataset, got {type(data).__name__}")
    N, n_out = data.targets.shape
    out = np.full((N, n_out), np.nan)
    batch = getattr(predictor, "residual_batch", None)
    if callable(batch):  # a vectorised path (AffineGP): the same numbers without the per-point loop
        mu, sd = batch(data.states, data.params if data.params.shape[1] else None, data.inputs)
        if mu.shape != (N, n_out):
            raise ValueError(f"the predictor has {mu.shape[1]} outputs, the data {n_out}")
        d = mu - data.targets
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(sd > 0, d / np.where(sd > 0, sd, 1.0), np.where(d > 0, np.inf, -np.inf))
        ok = data.valid & np.isfinite(data.targets)
        out[ok] = r[ok]
        return out
    for j in range(N):
        ok = data.valid[j] & np.isfinite(data.targets[j])
        if not ok.any():
            continue
        p = data.params[j] if data.params.shape[1] else None
        mean, L = predictor.predict(data.states[j], p)
        if mean.shape[0] != n_out:
            raise ValueError(f"the predictor has {mean.shape[0]} outputs, the data {n_out}")
        ub = np.concatenate([[1.0], np.asarray(data.inputs[j], dtype=float).reshape(-1)])
        mu = np.asarray(mean) @ ub
        sd = np.linalg.norm(np.einsum("bcr,c->br", np.asarray(L), ub), axis=1)
        d = mu - data.targets[j]
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(sd > 0, d / np.where(sd > 0, sd, 1.0), np.where(d > 0, np.inf, -np.inf))
        out[j, ok] = r[ok]
    return out


@dataclass(frozen=True)
class Coverage:
    """Empirical coverage of the lower bound ``Δ ≥ μ − β σ`` on held-out points.

    Attributes:
        beta: the multiplier checked.
        per_row: fraction of each row's valid points where the bound holds, ``(n_outputs,)`` (NaN for a
            row without valid points).
        n: valid points per row, ``(n_outputs,)``.
        overall: fraction over all valid (point, row) pairs.
        worst: the smallest per-row fraction (rows with points).
        output_names: the rows' names.
    """

    beta: float
    per_row: np.ndarray
    n: np.ndarray
    overall: float
    worst: float
    output_names: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return {
            "beta": self.beta,
            "overall": self.overall,
            "worst_row": self.worst,
            "per_row": dict(zip(self.output_names, map(float, self.per_row), strict=True)),
            "n": dict(zip(self.output_names, map(int, self.n), strict=True)),
        }


def _coverage_of(r: np.ndarray, beta: float, names: tuple[str, ...]) -> Coverage:
    ok = ~np.isnan(r)
    hit = (r <= beta) & ok
    n = ok.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_row = np.where(n > 0, hit.sum(axis=0) / np.maximum(n, 1), np.nan)
    total = int(n.sum())
    overall = float(hit.sum() / total) if total else math.nan
    worst = float(np.nanmin(per_row)) if (n > 0).any() else math.nan
    return Coverage(float(beta), per_row, n, overall, worst, names)


def coverage(predictor: Any, held_out: ResidualDataset, beta: float) -> Coverage:
    """Fraction of held-out points where the true residual target lies above ``μ − β σ``.

    Args:
        predictor: a :class:`~shields.learning.ResidualPredictor`, fitted without ``held_out``.
        held_out: states, parameters, inputs and residual targets of other points (e.g. the second part
            of :func:`split_holdout`, or episodes recorded under the shield).
        beta: the multiplier (a finite number ``≥ 0``, as the shield's).

    Returns:
        per row and overall (:class:`Coverage`).
    """
    b = float(beta)
    if not (math.isfinite(b) and b >= 0):
        raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
    return _coverage_of(normalised_residuals(predictor, held_out), b, held_out.output_names)


def conformal_quantile(scores: np.ndarray, delta: float) -> float:
    """The split-conformal quantile ``r_(k)``, ``k = ⌈(n + 1)(1 − δ)⌉``, of finite-or-infinite scores.

    NaN scores are dropped. Raises ``ValueError`` when ``k > n`` (fewer than ``1/δ − 1`` scores).
    """
    d = _check_delta(delta)
    s = np.sort(np.asarray(scores, dtype=float).reshape(-1))
    s = s[~np.isnan(s)]
    n = s.size
    k = math.ceil((n + 1) * (1.0 - d) - 1e-9)  # the tolerance keeps exact products (e.g. 99 × 0.99…) exact
    if k > n:
        raise ValueError(
            f"the conformal quantile at delta={d} needs at least {math.ceil(1.0 / d - 1.0)} held-out "
            f"points, got {n}"
        )
    return float(s[max(k, 1) - 1])


def conformal_beta(predictor: Any, held_out: ResidualDataset, delta: float = 0.01) -> float:
    """Split-conformal ``β`` for the shield: the largest per-row quantile of the held-out scores.

    Each row's bound ``Δ_i ≥ μ_i − β σ_i`` then holds with probability ``≥ 1 − δ`` at a new point
    exchangeable with ``held_out`` (module docstring); raised to 0 if negative. ``ValueError`` if a
    row has too few valid held-out points (see :func:`conformal_quantile`); ``inf`` if a row's
    bound fails at a point where ``σ = 0`` often enough to decide the quantile (the shield rejects it).
    """
    d = _check_delta(delta)
    r = normalised_residuals(predictor, held_out)
    qs = []
    for i, name in enumerate(held_out.output_names):
        try:
            qs.append(conformal_quantile(r[:, i], d))
        except ValueError as exc:
            raise ValueError(f"row {name!r}: {exc}") from None
    return max(0.0, max(qs))


@dataclass(frozen=True)
class Calibration:
    """What a fit with a held-out split measured (stored on the model as ``calibration``).

    Attributes:
        delta: the per-row risk ``δ`` the quantities refer to.
        gaussian_beta: ``Φ⁻¹(1 − δ)``.
        coverage_gaussian: :class:`Coverage` of the held-out points at ``gaussian_beta``.
        conformal_beta: the split-conformal ``β`` (:func:`conformal_beta`; NaN when the held-out set is
            too small for ``δ``).
        scores: the held-out normalised residuals ``(n_held, n_outputs)`` (NaN: invalid).
        n_train, n_held: rows fitted on and held out.
        split: ``"episodes"`` or ``"blocks"`` (see :func:`split_holdout`).
    """

    delta: float
    gaussian_beta: float
    coverage_gaussian: Coverage
    conformal_beta: float
    scores: np.ndarray = field(repr=False)
    n_train: int
    n_held: int
    split: str
    output_names: tuple[str, ...] = ()

    def coverage_at(self, beta: float) -> Coverage:
        """Held-out coverage at another ``β``."""
        return _coverage_of(self.scores, float(beta), self.output_names)

    def summary(self) -> str:
        """One line: held-out coverage at the Gaussian ``β`` per row, and the conformal ``β``."""
        c = self.coverage_gaussian
        rows = ", ".join(f"{n} {v:.4f}" for n, v in zip(self.output_names, c.per_row, strict=True))
        return (
            f"held-out coverage of Δ ≥ μ − βσ at the Gaussian β = {self.gaussian_beta:.3f} (δ = {self.delta:g}): "
            f"{c.overall:.4f} overall ({rows}; {self.n_held} held-out rows by {self.split}, "
            f"{self.n_train} fitted); conformal β = {self.conformal_beta:.3f}"
        )

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields (without the scores)."""
        return {
            "delta": self.delta,
            "gaussian_beta": self.gaussian_beta,
            "coverage_gaussian": self.coverage_gaussian.as_dict(),
            "conformal_beta": self.conformal_beta,
            "n_train": self.n_train,
            "n_held": self.n_held,
            "split": self.split,
        }


def _subset(data: ResidualDataset, rows: np.ndarray, episode: np.ndarray | None = None) -> ResidualDataset:
    return ResidualDataset(
        data.states[rows],
        data.params[rows],
        data.inputs[rows],
        data.targets[rows],
        data.valid[rows],
        data.h[rows],
        data.episode[rows] if episode is None else episode[rows],
        data.output_names,
        data.dt,
        dict(data.meta),
    )


def split_holdout(
    data: ResidualDataset, fraction: float, seed: int = 0, *, block: int = 50
) -> tuple[ResidualDataset, ResidualDataset, str]:
    """Split ``data`` into a fitting part and a held-out part of about ``fraction`` of its rows.

    Whole episodes are held out when there are at least two (points of one trajectory are correlated,
    so a row split would make the held-out points look like the fitted ones): ``round(fraction · E)``
    episodes, at least one and at most ``E − 1``, drawn with ``numpy.random.default_rng(seed)``. With
    one episode it is cut into contiguous blocks of ``block`` rows, each block its own episode id
    (consecutive rows stay consecutive steps, as :class:`~shields.learning.MVGPPredictor` needs), and
    ``round(fraction · blocks)`` blocks are held out.

    Returns:
        ``(fit, held_out, how)`` with ``how`` ``"episodes"`` or ``"blocks"``.
    """
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction < 1:
        raise ValueError(f"fraction (holdout) must be a number in (0, 1), got {fraction!r}")
    if isinstance(block, bool) or not isinstance(block, int) or block < 2:
        raise ValueError(f"block must be an int >= 2, got {block!r}")
    rng = np.random.default_rng(seed)
    episodes = np.unique(data.episode)
    if episodes.size >= 2:
        units, ep, how = data.episode, None, "episodes"
    else:
        units = np.arange(len(data)) // block
        ep, how = units, "blocks"
    ids = np.unique(units)
    if ids.size < 2:
        raise ValueError(f"a holdout split needs >= 2 episodes or >= {2 * block} rows, got {len(data)} rows")
    k = min(max(round(fraction * ids.size), 1), ids.size - 1)
    held_ids = rng.choice(ids, size=k, replace=False)
    held = np.isin(units, held_ids)
    return _subset(data, np.flatnonzero(~held), ep), _subset(data, np.flatnonzero(held), ep), how


def calibrate(
    predictor: Any, held_out: ResidualDataset, delta: float = 0.01, *, n_train: int = 0, split: str = ""
) -> Calibration:
    """The :class:`Calibration` of a fitted ``predictor`` on ``held_out`` (logged on ``shields.learning``)."""
    from scipy.stats import norm

    d = _check_delta(delta)
    r = normalised_residuals(predictor, held_out)
    gb = float(norm.ppf(1.0 - d))
    try:
        cb = max(0.0, max(conformal_quantile(r[:, i], d) for i in range(r.shape[1])))
    except ValueError:
        cb = math.nan
    cal = Calibration(
        d,
        gb,
        _coverage_of(r, gb, held_out.output_names),
        cb,
        r,
        int(n_train),
        len(held_out),
        split,
        held_out.output_names,
    )
    logger.info("%s: %s", type(predictor).__name__, cal.summary())
    return cal


def fit_with_holdout(
    predictor: Any, fit: Any, dataset: ResidualDataset, holdout: float | None, seed: int, delta: float
) -> Calibration | None:
    """``fit(dataset)`` (``holdout`` falsy), or ``fit`` on a :func:`split_holdout` part and
    :func:`calibrate` on the rest; the fitted models' shared ``fit(..., holdout=)`` path."""
    if not holdout:
        fit(dataset)
        return None
    train, held, how = split_holdout(dataset, holdout, seed)
    fit(train)
    return calibrate(predictor, held, delta, n_train=len(train), split=how)
