"""The CLF–CBF cone shield of a switching system with learned per-region residuals (T ch. 6).

Each step, at the state estimate ``x`` and parameters ``p`` from ``info``, the shield builds the nominal
rows ``A u ≤ b`` of every certificate of its safety model (``ψ̂ = b − A u``), adds the active region's
learned residual ``Δ = mean · ū`` with ``σ = ‖Lᵀ ū‖`` (a :class:`~shields.learning.ResidualPredictor`,
e.g. :class:`~shields.learning.models.switching_gp.SwitchingResidualGP`) and solves::

    min ‖u − u_req‖²_W + ρ Σ s_j²
    s.t.  aᵢᵀ ū − β ‖Lᵢᵀ ū‖ ≥ 0          every active CBF row (hard cones)
          aⱼᵀ ū − β ‖Lⱼᵀ ū‖ ≥ −s_j, s_j ≥ 0   every CLF row (soft cones, T ch. 6)
          u in the region's box

with ``a = [b, −A] + mean`` (:func:`shields.learning.cone.solve_cone_filter`). A CLF ``V`` with the
condition ``V̇ ≤ −λ V`` is a row of the same safety model: the "barrier" ``−V`` with gain ``λ``
(``−V̇ − λ V ≥ 0``), marked soft. The region (and its input box) comes from ``region(x, p)``, the
known layout; ``active(x, p)`` may switch CBF rows on and off by region (e.g. a per-region barrier
enforced from a preview distance before its region starts).

The shield is the :class:`~shields.core.ShieldCore` of :class:`~shields.CBFShield` with
:class:`SwitchingConeFilter` as its filter stage, so it makes every check of the core: request dtype,
shape and finiteness (:mod:`shields.inputs`), the state read from ``info``, the stale-state guard
(:mod:`shields.stale`, checked before the env is stepped), the invalid-data path (``on_invalid_state``,
the env's backup policy as the default fallback, ``"last_certified"`` by name), rows that overflow
(:func:`~shields.core.rows_finite`) and the core's ``shield_*`` keys. :class:`VectorSwitchingGPShield`
is the same filter on the core of :class:`~shields.VectorCBFShield`.

The shield also records its transitions: :meth:`SwitchingGPShield.dataset` gives the residual targets
``z = (h(x_{k+1}) − h(x_k))/Δt + α h(x_k) − ψ̂(x_k, u_k)`` of every row (relative degree 1; the forward
difference along the logged trajectory, never the simulator's model), for the next fit.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from shields.backends import Status
from shields.backends.base import request_box
from shields.inputs import InvalidStateError
from shields.learning.cone import (
    ConeConstraint,
    ConeStep,
    ConicFilter,
    saturated,
    solve_cone_filter,
    stack_steps,
)
from shields.learning.dataset import ResidualDataset, ResidualPredictor
from shields.options import ShieldOptions, nonnegative, take_options
from shields.safety_model import SafetyModel
from shields.typing import ArrayLike, FloatArray
from shields.wrappers.single import CBFShield
from shields.wrappers.vector import VectorCBFShield

__all__ = [
    "SwitchingConeFilter",
    "SwitchingGPShield",
    "SwitchingOptions",
    "VectorSwitchingGPShield",
    "solve_soft_1d",
]

BoolFn = Callable[[np.ndarray, np.ndarray], Any]
_NO_PARAMS = np.zeros(0)
_NO_PARAMS.flags.writeable = False


def _params(p: Any) -> np.ndarray:
    """The parameters as the layout functions and the predictor get them: a float vector (empty when
    the model has none and the info holds none)."""
    return _NO_PARAMS if p is None else np.asarray(p, dtype=float).reshape(-1)


def solve_soft_1d(
    u_req: np.ndarray, cons: list[ConeConstraint], lo: float, hi: float, w: float, rho: float
) -> tuple[np.ndarray, Status, float, np.ndarray]:
    """One input: the hard cones' interval (closed form), then the soft rows' penalised slack.

    The hard rows give an interval ``[l, r]`` (projecting the box ends on it, relaxed to the least
    worst-row violation if empty); the objective ``w (u − u_req)² + ρ Σ max(0, −g_j(u))²`` over the
    soft rows is convex in ``u``, minimised on ``[l, r]`` by grid refinement (4 rounds of 65 points).
    ``u_req`` must be of the problem's scale (the filter saturates it to the request box first).
    Returns ``(u (1,), status, slack, soft_slack per constraint)``.
    """
    hard = [c for c in cons if not c.soft]
    status, l, r = Status.OPTIMAL, lo, hi
    if hard:
        left = solve_cone_filter([lo], None, hard, [lo], [hi], margin=False)
        right = solve_cone_filter([hi], None, hard, [lo], [hi], margin=False)
        status, l, r = left.status, float(left.u[0]), float(right.u[0])
    soft = [c for c in cons if c.soft]
    u = min(max(float(u_req[0]), l), r)  # no soft row to trade against (or a one-point interval)
    if soft and r > l:
        A = np.array([c.a for c in soft])  # (s, 2)
        Ls = np.array([c.L for c in soft])  # (s, 2, q)
        B = np.array([c.beta for c in soft])
        ur = float(u_req[0])
        lo_, hi_ = l, r
        best = u
        for _ in range(4):  # convex in u: grid refinement, exact to (r − l)/64⁴
            grid = np.r_[np.linspace(lo_, hi_, 65), best]
            sig = np.linalg.norm(Ls[:, 0, :, None] + Ls[:, 1, :, None] * grid, axis=1)
            short = np.maximum(0.0, B[:, None] * sig - A[:, :1] - A[:, 1:] * grid)
            cost = w * (grid - ur) ** 2 + rho * (short**2).sum(axis=0)
            best = float(grid[int(np.argmin(cost))])
            step = (hi_ - lo_) / 64
            lo_, hi_ = max(l, best - step), min(r, best + step)
        u = best
    g = np.array([c.value(np.array([u])) for c in cons])
    hard_g = [v for v, c in zip(g, cons, strict=True) if not c.soft]
    slack = max(0.0, -min(hard_g)) if hard_g and status is not Status.OPTIMAL else 0.0
    soft_slack = np.array([max(0.0, -v) if c.soft else 0.0 for v, c in zip(g, cons, strict=True)])
    return np.array([u]), status, slack, soft_slack


class SwitchingConeFilter:
    """The filter stage of the switching shields (a :class:`shields.filters.Filter`): soft CLF cones
    and hard CBF cones at the active region's learned residual, in the region's input box (T ch. 6).

    At the nominal rows ``A u ≤ b`` the core built at ``(x, p)``, every enforced row ``i`` becomes the
    cone ``aᵢᵀū − β‖Lᵢᵀū‖ ≥ 0`` with ``a = [b − margin, −A] + mean`` (``margin`` on hard rows only), soft
    rows with a slack penalised by ``soft_penalty · s²``; at a switching step the hard cones of every
    region the state may reach within the hold, in the intersection of their boxes. One input with a
    finite box: the hard interval in closed form and the soft trade-off by grid refinement
    (:func:`solve_soft_1d`); otherwise one persistent Clarabel problem (:class:`ConicFilter`), with the
    hard rows alone if it fails. The request is saturated to the step box's request box first
    (:func:`~shields.learning.cone.saturated`), so requests of any magnitude are filtered at the
    problem's scale.

    Args:
        u_low, u_high: the shield's box (action space ∩ model bounds); the region boxes lie within it.
        W: ``W`` of ``‖u − u_req‖²_W`` (an ``(m, m)`` matrix).
        model: the safety model whose rows the core builds (for the names and the row count).
        predictor, region, step_regions, soft, active, boxes, beta, soft_penalty, margin: as in
            :class:`SwitchingGPShield`.

    Info keys (:attr:`info_keys`): ``shield_soft_slack`` (per row), ``shield_region`` (``-1`` on the
    invalid-data path), ``shield_sigma`` (``σ`` of each row at the applied input; NaN on that path).
    """

    info_keys: tuple[str, ...] = ("shield_soft_slack", "shield_region", "shield_sigma")

    def __init__(
        self,
        u_low: np.ndarray,
        u_high: np.ndarray,
        W: np.ndarray,
        model: SafetyModel,
        predictor: ResidualPredictor | None,
        *,
        region: Callable[[np.ndarray, np.ndarray], int],
        step_regions: Callable[[np.ndarray, np.ndarray], Sequence[int]] | None = None,
        soft: Sequence[int] = (),
        active: BoolFn | None = None,
        boxes: Sequence[tuple[Any, Any]] | None = None,
        beta: float = 2.326,
        soft_penalty: float = 1e-2,
        margin: float = 0.0,
    ) -> None:
        self.u_low, self.u_high = np.asarray(u_low, dtype=float), np.asarray(u_high, dtype=float)
        self.W = np.asarray(W, dtype=float)
        m, nb = model.input_dim, model.n_barriers
        self.m, self.nb, self.names = m, nb, model.barrier_names
        self.predictor, self.region, self.step_regions, self.active = predictor, region, step_regions, active
        self.soft = tuple(sorted({int(i) for i in soft}))
        if any(not 0 <= i < nb for i in self.soft):
            raise ValueError(f"soft must index the model's {nb} rows, got {soft!r}")
        self.boxes = (
            [(self.u_low, self.u_high)]
            if boxes is None
            else [self._region_box(q, b) for q, b in enumerate(boxes)]
        )
        if not (math.isfinite(beta) and beta >= 0):
            raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
        if not (math.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")
        self.beta, self.margin = float(beta), float(margin)
        self.conic = ConicFilter(soft_penalty=float(soft_penalty))

    def _region_box(self, q: int, box: tuple[Any, Any]) -> tuple[np.ndarray, np.ndarray]:
        """Region ``q``'s box ``(u_low, u_high)`` within the shield's box; ``ValueError`` if it is not
        ``m`` real bounds each, or is empty there."""
        try:
            lo, hi = (np.asarray(v, dtype=float).reshape(-1) for v in box)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"boxes[{q}] must be a pair (u_low, u_high) of {self.m} numbers, got {box!r}"
            ) from exc
        if lo.shape != (self.m,) or hi.shape != (self.m,) or np.isnan(lo).any() or np.isnan(hi).any():
            raise ValueError(f"boxes[{q}] must be a pair (u_low, u_high) of {self.m} numbers, got {box!r}")
        lo, hi = np.maximum(self.u_low, lo), np.minimum(self.u_high, hi)
        if np.any(lo > hi):
            raise ValueError(
                f"boxes[{q}] = {box!r} does not intersect the shield's box [{self.u_low}, {self.u_high}]"
            )
        return lo, hi

    def box(self, q: int) -> tuple[np.ndarray, np.ndarray]:
        """Region ``q``'s input box; ``ValueError`` for a region without one."""
        if len(self.boxes) == 1:
            return self.boxes[0]
        if not 0 <= q < len(self.boxes):
            raise ValueError(f"region {q} has no box: boxes were given for {len(self.boxes)} regions")
        return self.boxes[q]

    def predict(self, x: np.ndarray, p: np.ndarray, q: int, several: bool) -> tuple[np.ndarray, np.ndarray]:
        """Residual mean and factors of region ``q`` (zeros without a predictor)."""
        if self.predictor is None:
            return np.zeros((self.nb, self.m + 1)), np.zeros((self.nb, self.m + 1, 1))
        by_region = getattr(self.predictor, "predict_region", None)
        if by_region is not None:
            mean, L = by_region(x, p, q)
        elif several:
            raise TypeError("step_regions needs a predictor with predict_region(x, p, region)")
        else:
            mean, L = self.predictor.predict(x, p)
        mean, L = np.asarray(mean, dtype=float), np.asarray(L, dtype=float)
        if not (np.isfinite(mean).all() and np.isfinite(L).all()):
            raise ValueError(
                f"the residual predictor {type(self.predictor).__name__} returned non-finite values for "
                f"region {q} at x={x!r}: mean={mean!r}, L={L!r}"
            )
        return mean, L

    def solve_1d(self, u_req: np.ndarray, cons: list[ConeConstraint], lo: float, hi: float):
        """:func:`solve_soft_1d` with this filter's weight and soft penalty."""
        return solve_soft_1d(u_req, cons, lo, hi, float(self.W[0, 0]), self.conic.soft_penalty)

    def filter(
        self, u_req: np.ndarray, A: np.ndarray, b: np.ndarray, x: np.ndarray, p: FloatArray | None
    ) -> ConeStep:
        """The cones at the rows ``A``, ``b`` built at ``(x, p)`` (see the class docstring)."""
        p = _params(p)
        nb = self.nb
        r = int(self.region(x, p))
        visit = [r] if self.step_regions is None else sorted({int(q) for q in self.step_regions(x, p)} | {r})
        lo, hi = self.box(visit[0])
        for q in visit[1:]:
            lo, hi = np.maximum(lo, self.box(q)[0]), np.minimum(hi, self.box(q)[1])
        on = np.ones(nb, bool) if self.active is None else np.asarray(self.active(x, p), bool)
        rows = [i for i in range(nb) if on[i] or i in self.soft]
        cons, of_row, sig_L = [], [], None
        for q in visit:
            mean, L = self.predict(x, p, q, len(visit) > 1)
            sig_L = L if q == r else sig_L
            for i in rows:
                if q != r and i in self.soft:  # the CLF rows of the present region only
                    continue
                soft = i in self.soft
                a = np.r_[b[i] - (0.0 if soft else self.margin), -A[i]] + mean[i]
                cons.append(ConeConstraint.unchecked(a, L[i], self.beta, self.names[i], soft))
                of_row.append(i)
        assert sig_L is not None
        finite = bool(np.isfinite(lo).all() and np.isfinite(hi).all())
        u_r = saturated(u_req, lo, hi, request_box(lo, hi) if finite else None, A, b)
        if self.m == 1 and finite:
            u, status, slack, row_slack = self.solve_1d(u_r, cons, float(lo[0]), float(hi[0]))
        else:
            sol = solve_cone_filter(u_r, self.W, cons, lo, hi, solver=self.conic, margin=False)
            if sol.status == Status.SOLVER_ERROR:  # the conic solver failed: enforce the hard rows alone
                sol = solve_cone_filter(u_r, self.W, [c for c in cons if not c.soft], lo, hi, margin=False)
            u, status, slack, row_slack = sol.u, sol.status, sol.slack, sol.soft_slack
        soft_slack = np.zeros(nb)
        for j, i in enumerate(of_row):
            if cons[j].soft and j < row_slack.size:
                soft_slack[i] = row_slack[j]
        ub = np.r_[1.0, u]
        sigma = np.linalg.norm(np.einsum("bkr,k->br", sig_L, ub), axis=1)
        return ConeStep(
            u, status, slack, {"shield_soft_slack": soft_slack, "shield_region": r, "shield_sigma": sigma}
        )

    def filter_batch(
        self, u_req: np.ndarray, A: np.ndarray, b: np.ndarray, X: np.ndarray, P: FloatArray | None
    ):
        """:meth:`filter` for each of ``N`` states, one after another."""
        steps = [self.filter(u_req[i], A[i], b[i], X[i], None if P is None else P[i]) for i in range(len(X))]
        return stack_steps(steps, self.m)

    def step_info(self, result: Any, n: int | None) -> dict[str, Any]:
        """The switching keys of ``result``."""
        return dict(result.info)

    def invalid_info(self, n: int | None) -> dict[str, Any]:
        """Region ``-1``, NaN slack and ``σ`` (nothing was predicted or solved)."""
        shape: tuple[int, ...] = () if n is None else (n,)
        return {
            "shield_soft_slack": np.full((*shape, self.nb), np.nan),
            "shield_region": -1 if n is None else np.full(n, -1),
            "shield_sigma": np.full((*shape, self.nb), np.nan),
        }


def _check_model(safety_model: Any) -> SafetyModel:
    if not isinstance(safety_model, SafetyModel):
        raise TypeError(f"safety_model must be a SafetyModel, got {type(safety_model).__name__}")
    if any(r != 1 for r in safety_model.relative_degrees):
        raise ValueError(
            f"SwitchingGPShield needs rows of relative degree 1, got {safety_model.relative_degrees}"
        )
    if not safety_model.barriers:
        raise ValueError("safety_model carries no barriers (unpickled?); give the original model")
    return safety_model


def _region_of(region: Any, predictor: Any) -> Callable[[np.ndarray, np.ndarray], int]:
    region = region if region is not None else getattr(predictor, "region", None)
    if region is None:
        raise ValueError("give region=(x, p) -> int (or a predictor with a `region` attribute)")
    if not callable(region):
        raise TypeError(f"region must be callable (x, p) -> int, got {region!r}")
    return region


@dataclass(frozen=True, eq=False)
class SwitchingOptions:
    """The options of the switching cone filter (:class:`SwitchingGPShield`, :class:`VectorSwitchingGPShield`).

    Attributes:
        region: ``(x, p) -> r``, the active region (the known layout); ``None``: ``predictor.region``.
        step_regions: ``(x, p) -> regions`` the state may reach within the coming hold period (e.g.
            from the speed and the layout); at such a switching step the hard cones of every one of
            them are enforced, in the intersection of their boxes (needs ``predictor.predict_region``).
            ``None``: the present region only.
        soft: indices of the soft (CLF) rows.
        active: ``(x, p) -> bool (rows,)``, which rows to enforce; ``None``: all.
        boxes: per region ``(u_low, u_high)`` (intersected with the action space); ``None``: the
            model's box in every region.
        beta: cone multiplier ``β``, finite ``>= 0`` (``Φ⁻¹(0.99) = 2.326``: one-sided Gaussian, δ = 1 %).
        soft_penalty: ``ρ``, weight of the squared CLF slack (per squared condition unit, in units of
            the squared action), finite ``> 0``: small, the request dominates; large, the CLF does.
        margin: subtracted from every hard row's condition, in its units (e.g. m/s), finite ``>= 0``: a
            bound on what the posterior does not describe — the interpolation error of the mean between
            data points and the finite-difference and sampled-data error of the targets. (The shield
            option :attr:`ShieldOptions.margin <shields.options.ShieldOptions.margin>`, action units,
            is given as ``options=ShieldOptions(margin=...)``.)
    """

    region: Callable[[np.ndarray, np.ndarray], int] | None = None
    step_regions: Callable[[np.ndarray, np.ndarray], Sequence[int]] | None = None
    soft: Sequence[int] = ()
    active: BoolFn | None = None
    boxes: Sequence[tuple[Any, Any]] | None = None
    beta: float = 2.326
    soft_penalty: float = 1e-2
    margin: float = 0.0

    def __post_init__(self) -> None:
        for name in ("region", "step_regions", "active"):
            fn = getattr(self, name)
            if fn is not None and not callable(fn):
                raise TypeError(f"{name} must be callable (x, p) -> ... or None, got {fn!r}")
        object.__setattr__(self, "soft", tuple(int(i) for i in self.soft))
        object.__setattr__(self, "beta", nonnegative("beta", self.beta))
        object.__setattr__(self, "margin", nonnegative("margin", self.margin))
        sp = self.soft_penalty
        if (
            isinstance(sp, bool)
            or not isinstance(sp, int | float | np.integer | np.floating)
            or not (math.isfinite(sp) and sp > 0)
        ):
            raise ValueError(f"soft_penalty must be a finite number > 0, got {sp!r}")


def _switching_setup(
    owner: str, safety_model: Any, predictor: Any, switching: SwitchingOptions | None, flat: dict[str, Any]
) -> tuple[SafetyModel, SwitchingOptions]:
    """The checked model and the switching options (the flat keywords among ``flat`` that name its
    fields popped and merged in; ``margin`` is the filter's), with ``region`` resolved."""
    sw = take_options(SwitchingOptions, owner, switching, flat)
    model = _check_model(safety_model)
    return model, dataclasses.replace(sw, region=_region_of(sw.region, predictor))


class _SwitchingAccess:
    """Read-only views of the switching filter shared by the single-env and vector shields."""

    core: Any

    @property
    def cone_filter(self) -> SwitchingConeFilter:
        """The core's filter stage."""
        f = self.core.filter
        assert isinstance(f, SwitchingConeFilter)
        return f

    @property
    def predictor(self) -> ResidualPredictor | None:
        """The residual model (settable: a refitted or replaced one is used from the next step)."""
        return self.cone_filter.predictor

    @predictor.setter
    def predictor(self, value: ResidualPredictor | None) -> None:
        self.cone_filter.predictor = value

    @property
    def region(self) -> Callable[[np.ndarray, np.ndarray], int]:
        """``(x, p) -> r``: the active region."""
        return self.cone_filter.region

    @property
    def soft(self) -> tuple[int, ...]:
        """Indices of the soft (CLF) rows."""
        return self.cone_filter.soft

    @property
    def beta(self) -> float:
        """The cone multiplier ``β``."""
        return self.cone_filter.beta

    @property
    def margin(self) -> float:
        """Subtracted from every hard row's condition, in its units."""
        return self.cone_filter.margin


class SwitchingGPShield(_SwitchingAccess, CBFShield):
    """Soft CLF cones and hard CBF cones at the active region's learned residual (T ch. 6).

    The core of :class:`~shields.CBFShield` with :class:`SwitchingConeFilter` as its filter stage
    (module docstring): requests must be numeric real arrays of the input shape (bool, str, complex,
    object and datetime values raise ``TypeError``, NaN/inf ``ValueError``), the state estimate and
    parameters are validated every step, and the env must be stepped through the shield.

    Args:
        env: an env providing ``info["state_estimate"]`` (and ``info["safety_params"]`` if the model
            has parameters) on reset and step.
        safety_model: the nominal, unswitched model whose rows are the CLF and CBF conditions (all of
            relative degree 1), in the predictor's output order.
        predictor: the residual model (``predict(x, p) -> (mean (rows, m+1), L (rows, m+1, r))``);
            ``None``: the nominal rows alone.
        switching: the switching filter's options (:class:`SwitchingOptions`: ``region`` (default
            ``predictor.region``), ``step_regions``, ``soft``, ``active``, ``boxes``, ``beta``,
            ``soft_penalty``, ``margin``, the hard-row condition margin).
        options: the shield options (:class:`~shields.options.ShieldOptions`: ``weights``,
            ``intervention_tol``, ``intervention_penalty``, ``record_time``, ``on_invalid_state``,
            ``fallback_action``, …) as for :class:`~shields.CBFShield`: ``"raise"`` (default) an
            :class:`~shields.core.InvalidStateError` for an invalid or stale state or rows that overflow,
            ``"fallback"`` the env's backup policy (``env.unwrapped.backup_policy``; ACC: full brake)
            unless another fallback is declared (``"last_certified"`` by name), status ``invalid_input``.
            The QP's ``solver`` options are unused (the filter is the cone filter).
        **flat: the fields of either as flat keywords (``region=…``, ``beta=…``, ``weights=…``); a name
            of both (``margin``) is the switching filter's. Any other keyword raises ``TypeError``.
        record: log transitions for :meth:`dataset` (steps with status ``optimal`` or ``relaxed`` whose
            next state is valid).

    Info keys added each step: the core's ``shield_*`` keys (``shield_slack``: largest hard-row
    violation when relaxed; ``shield_h``: the nominal rows' ``h`` on the estimate), and
    ``shield_soft_slack`` (per row), ``shield_region``, ``shield_sigma`` (``σ`` of each row at the
    applied input).
    """

    def __init__(
        self,
        env: gym.Env,
        safety_model: SafetyModel,
        predictor: ResidualPredictor | None = None,
        *,
        switching: SwitchingOptions | None = None,
        options: ShieldOptions | None = None,
        record: bool = True,
        **flat: Any,
    ) -> None:
        model, sw = _switching_setup(type(self).__name__, safety_model, predictor, switching, flat)
        CBFShield.__init__(self, env, options=options, safety_model=model, **flat)
        _use_switching_filter(self.core, model, predictor, sw)
        self._alpha = np.array([bar.ecbf_gains[0] for bar in model.barriers or ()])
        self.record = bool(record)
        self._rows: list[tuple] = []
        self._episode = -1
        self._step_state: tuple[np.ndarray, Any] | None = None

    # ----------------------------------------------------------------- filter and gym API
    def filter_action(self, action: ArrayLike) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter ``action`` at the last state estimate (:meth:`CBFShield.filter_action`), keeping the
        state it was filtered at for the transition record."""
        u_req = self.core.validate_action(action)
        self._step_state = None
        try:
            x, p = self.current_state()
        except InvalidStateError as exc:
            return self.core.on_invalid(u_req, self._info, exc)
        self._step_state = (x, p)
        return self.core.filter_action(u_req, x, p, self._info)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        out = super().reset(seed=seed, options=options)
        self._episode += 1
        return out

    def step(self, action: ArrayLike):
        obs, reward, terminated, truncated, info = super().step(action)
        st = self._step_state
        self._step_state = None
        if self.record and st is not None and info["shield_status"] in (Status.OPTIMAL, Status.RELAXED):
            try:  # an invalid next state is not recorded; the next step's read takes the invalid path
                x1, p1 = self.core.read_state(info)
            except InvalidStateError:
                pass
            else:
                u = np.asarray(info["shield_applied"], dtype=float)
                x, p = st
                self._rows.append(
                    (
                        self._episode,
                        np.array(x, dtype=float),
                        _params(p),
                        u,
                        np.array(x1, dtype=float),
                        _params(p1),
                    )
                )
        return obs, reward, terminated, truncated, info

    # ----------------------------------------------------------------- data
    def dataset(self, dt: float | None = None) -> ResidualDataset:
        """The recorded transitions as a :class:`~shields.learning.ResidualDataset` (one output per row).

        ``dt``: the hold period, s (default ``env.unwrapped.dt``).
        """
        if not self._rows:
            raise ValueError("no transitions recorded yet: run an episode with record=True first")
        dt = float(getattr(self.env.unwrapped, "dt", math.nan) if dt is None else dt)
        if not dt > 0:
            raise ValueError(f"dt must be > 0 (give dt=...), got {dt!r}")
        sm = self.safety_model
        ep, X, P, U, X1, P1 = (np.array([r[k] for r in self._rows]) for k in range(6))
        usep = sm.param_dim > 0
        c0 = sm.constraints_batch(X, P if usep else None)
        h1 = sm.constraints_batch(X1, P1 if usep else None).h
        psi_hat = c0.b - np.einsum("nbm,nm->nb", c0.A, U)
        z = (h1 - c0.h) / dt + self._alpha * c0.h - psi_hat
        regions = np.array([int(self.region(x, p)) for x, p in zip(X, P, strict=True)])
        regions1 = np.array([int(self.region(x, p)) for x, p in zip(X1, P1, strict=True)])
        valid = np.repeat((regions == regions1)[:, None], sm.n_barriers, axis=1) & np.isfinite(z)
        return ResidualDataset(
            X, P, U, np.where(valid, z, 0.0), valid, np.array(c0.h), ep, sm.barrier_names, dt
        )

    def clear_data(self) -> None:
        """Forget the recorded transitions."""
        self._rows.clear()


class VectorSwitchingGPShield(_SwitchingAccess, VectorCBFShield):
    """:class:`SwitchingGPShield` for a ``gymnasium.vector`` env: :class:`SwitchingConeFilter` on the
    core of :class:`~shields.VectorCBFShield`, so each sub-env gets every check of that core (its own
    invalid-data path and fallback, the stale-state guard per sub-env, rows that overflow per sub-env)
    and the ``shield_*`` keys as ``(N,)`` arrays (``(N, rows)`` for ``shield_soft_slack`` and
    ``shield_sigma``). The sub-envs are filtered one after another. It records no transitions (fit
    the predictor from a single-env :class:`SwitchingGPShield`'s :meth:`~SwitchingGPShield.dataset`).

    Args:
        env: the vector env; the other arguments as in :class:`SwitchingGPShield` and
            :class:`~shields.VectorCBFShield`.
    """

    def __init__(
        self,
        env: gym.vector.VectorEnv,
        safety_model: SafetyModel,
        predictor: ResidualPredictor | None = None,
        *,
        switching: SwitchingOptions | None = None,
        options: ShieldOptions | None = None,
        **flat: Any,
    ) -> None:
        model, sw = _switching_setup(type(self).__name__, safety_model, predictor, switching, flat)
        VectorCBFShield.__init__(self, env, options=options, safety_model=model, **flat)
        _use_switching_filter(self.core, model, predictor, sw)


def _use_switching_filter(core: Any, model: SafetyModel, predictor: Any, sw: SwitchingOptions) -> None:
    """Give the shield core ``core`` its :class:`SwitchingConeFilter`, built from the core's box and
    weights and the options ``sw`` (the single and the vector switching shield share it)."""
    qp = core.qp
    assert sw.region is not None
    core.use_filter(
        SwitchingConeFilter(
            qp.u_low,
            qp.u_high,
            qp.W,
            model,
            predictor,
            region=sw.region,
            step_regions=sw.step_regions,
            soft=sw.soft,
            active=sw.active,
            boxes=sw.boxes,
            beta=sw.beta,
            soft_penalty=sw.soft_penalty,
            margin=sw.margin,
        )
    )
