"""The GP-HOCBF shield: one chance-constrained cone per barrier, solved as an SOCP (T ch. 5).

:class:`GPCBFShield` is a :class:`~shields.CBFShield` sibling on the same :class:`~shields.ShieldCore`
(state validation, rows ``A u ≤ b`` of the nominal safety model, the box, the ``shield_*`` info keys and
statistics, the fallback on invalid states); only the filter differs. At each step, for barrier ``i``::

    nominal condition   ψ̂_i(u) = b_i − A_i u                (T eq. 4.37–4.40)
    learned residual    μ_i(u) = mean_i · ū,  σ_i(u) = ‖L_iᵀ ū‖   (a ResidualPredictor)
    chance constraint   ψ̂_i + μ_i − β σ_i ≥ 0                (a cone, shields.learning.cone)

If the residual ``Δ_i(x, u)`` is Gaussian with that mean and standard deviation, the constraint holds
the true condition ``ψ_i ≥ 0`` with probability at least ``1 − δ`` per step and barrier for
``β = Φ⁻¹(1 − δ)`` (:func:`beta_gaussian`); Cantelli's inequality gives the distribution-free
``β = √((1 − δ)/δ)`` (:func:`beta_cantelli`) for any residual with that mean and variance. What the
bound does *not* cover: a wrong posterior (model misspecification, too few data, hyperparameters), the
sampled-data gap between the condition at the sampling instants and in between, the union over steps and
barriers, and the estimate error. See docs/learning.md.
"""

from __future__ import annotations

import math
import time
from typing import Any

import gymnasium as gym
import numpy as np

from shields.backends import Status
from shields.core import InvalidStateError, rows_finite
from shields.learning.cone import ConeConstraint, ConicFilter, solve_cone_filter
from shields.learning.dataset import ResidualPredictor
from shields.wrappers.single import CBFShield

__all__ = ["BETA_PRESETS", "GPCBFShield", "beta_cantelli", "beta_gaussian", "pin_blas_threads"]


def beta_gaussian(delta: float) -> float:
    """One-sided Gaussian quantile ``Φ⁻¹(1 − δ)`` (δ = 0.05, 0.01, 0.001 → 1.645, 2.326, 3.090)."""
    from scipy.stats import norm

    if not 0 < delta < 1:
        raise ValueError(f"delta must be in (0, 1), got {delta!r}")
    return float(norm.ppf(1.0 - delta))


def beta_cantelli(delta: float) -> float:
    """Cantelli's distribution-free one-sided multiplier ``√((1 − δ)/δ)`` (δ = 0.01 → 9.95)."""
    if not 0 < delta < 1:
        raise ValueError(f"delta must be in (0, 1), got {delta!r}")
    return math.sqrt((1.0 - delta) / delta)


#: Named multipliers: ``"gauss95"``, ``"gauss99"``, ``"gauss999"`` (1.645, 2.326, 3.090) and Cantelli's.
BETA_PRESETS = {
    "gauss95": 1.645,
    "gauss99": 2.326,
    "gauss999": 3.090,
    "cantelli95": beta_cantelli(0.05),
    "cantelli99": beta_cantelli(0.01),
}


def pin_blas_threads(n: int = 1) -> bool:
    """Limit BLAS to ``n`` threads in this process (threadpoolctl); ``False`` if it is not installed.

    A per-step prediction of a few hundred points is far below the size where a BLAS thread pool
    pays; its wake-up latency dominates. This is a process-wide setting (setting ``OMP_NUM_THREADS=1``
    before numpy starts is the equivalent without threadpoolctl).
    """
    try:
        from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]
    except ImportError:  # pragma: no cover - optional
        return False
    threadpool_limits(limits=n, user_api="blas")
    return True


def check_beta_predictor(beta: float | str, predictor: ResidualPredictor | None) -> float:
    """``beta`` as a number (a preset name of :data:`BETA_PRESETS` or a finite number ``≥ 0``), after
    checking that ``predictor`` is ``None`` or follows :class:`ResidualPredictor`; the shared argument
    checks of the single-env and vector GP shields."""
    if isinstance(beta, str):
        if beta not in BETA_PRESETS:
            raise ValueError(f"beta must be a number >= 0 or one of {sorted(BETA_PRESETS)}, got {beta!r}")
        beta = BETA_PRESETS[beta]
    if not (math.isfinite(float(beta)) and float(beta) >= 0):
        raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
    if predictor is not None and not isinstance(predictor, ResidualPredictor):
        raise TypeError(
            f"predictor must have predict(x, params) and fit(dataset), got {type(predictor).__name__}"
        )
    return float(beta)


class GPCBFShield(CBFShield):
    """CBF shield with a learned residual and a chance constraint per barrier (an SOCP).

    Args:
        env: the environment (provides the nominal safety model and ``info["state_estimate"]``).
        predictor: a :class:`~shields.learning.ResidualPredictor` (e.g. :class:`~shields.learning.AffineGP`);
            ``None``: no residual (the cone filter then reduces to the nominal CBF-QP).
        beta: the multiplier ``β`` (a number or a key of :data:`BETA_PRESETS`); default 2.326
            (Gaussian, δ = 0.01).
        feasibility_margin: compute the per-step feasibility margin
            (``info["shield_feasibility_margin"]``) also when the step is feasible (for several inputs a
            second SOCP).
        soft_penalty: weight of the soft rows' slack (several inputs; see :class:`ConicFilter`).
        pin_threads: pin BLAS to one thread (:func:`pin_blas_threads`) at construction.
        **kwargs: the options of :class:`~shields.CBFShield` (``weights``, ``margin``, ``safety_model``,
            ``on_invalid_state``, …). ``solver`` and ``solver_options`` concern its QP, which this
            shield does not use.

    Info keys, in addition to the ``shield_*`` keys of :class:`~shields.CBFShield`:
    ``shield_feasibility_margin`` (``max_{u∈box} min_i g_i(u)``, condition units; negative: infeasible,
    the step was relaxed), ``shield_residual_mean`` and ``shield_residual_std`` (per barrier, at the
    applied input). ``shield_solve_time_s`` covers the rows, the prediction, the cone build and the solve;
    :attr:`timings` keeps the last step's breakdown.
    """

    def __init__(
        self,
        env: gym.Env,
        predictor: ResidualPredictor | None = None,
        *,
        beta: float | str = 2.326,
        feasibility_margin: bool = True,
        soft_penalty: float = 1e4,
        pin_threads: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        self.beta = check_beta_predictor(beta, predictor)
        self.predictor = predictor
        self.want_margin = bool(feasibility_margin)
        self.conic = ConicFilter(soft_penalty=soft_penalty)
        self.timings: dict[str, float] = {}
        if pin_threads:
            pin_blas_threads(1)
        m = self.safety_model.input_dim
        self._c = m + 1
        self._names = self.safety_model.barrier_names

    def cones(self, A: np.ndarray, b: np.ndarray, x: np.ndarray, p: Any) -> list[ConeConstraint]:
        """The chance constraints at ``(x, p)`` from the nominal rows ``A u ≤ b``."""
        a = np.hstack([b[:, None], -A])
        nb = len(b)
        if self.predictor is None:
            L = np.zeros((nb, self._c, 1))
        else:
            mean, L = self.predictor.predict(x, p)
            a = a + mean
        return [ConeConstraint(a[i], L[i], self.beta, self._names[i]) for i in range(nb)]

    def _invalid(self, u_req: np.ndarray, exc: InvalidStateError) -> tuple[np.ndarray, dict[str, Any]]:
        """The core's invalid-data path (raise or fallback) with the GP keys set to NaN."""
        u, info = self.core.on_invalid(u_req, self._info, exc)
        info.update(shield_feasibility_margin=math.nan)
        nb = self.safety_model.n_barriers
        info.update(shield_residual_mean=np.full(nb, np.nan), shield_residual_std=np.full(nb, np.nan))
        return u, info

    def filter_action(self, action: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter ``action`` through the cone filter at the last state estimate."""
        core = self.core
        u_req = core.validate_action(action)
        try:
            x, p = self.current_state()
        except InvalidStateError as exc:
            return self._invalid(u_req, exc)
        t0 = time.perf_counter()
        h, A, b = core.rows(x, p)
        if not rows_finite(A, b):  # the nominal rows themselves: no predictor is to blame
            u, info = self._invalid(u_req, core.invalid_rows(x, p, A, b))
            info["shield_h"] = h
            return u, info
        t1 = time.perf_counter()
        a = np.hstack([b[:, None], -A])
        nb = len(b)
        if self.predictor is None:
            mean, L = np.zeros((nb, self._c)), np.zeros((nb, self._c, 1))
        else:
            mean, L = self.predictor.predict(x, p)
        t2 = time.perf_counter()
        a = a + mean
        if not (np.isfinite(a).all() and np.isfinite(L).all()):
            raise ValueError(
                f"the residual predictor {type(self.predictor).__name__} returned non-finite values at "
                f"x={x!r}: mean={mean!r}, L={L!r}"
            )
        cones = [ConeConstraint.unchecked(a[i], L[i], self.beta, self._names[i]) for i in range(nb)]
        t3 = time.perf_counter()
        res = solve_cone_filter(
            u_req, core.qp.W, cones, core.qp.u_low, core.qp.u_high, solver=self.conic, margin=self.want_margin
        )
        t4 = time.perf_counter()
        self.timings = {"rows": t1 - t0, "predict": t2 - t1, "cones": t3 - t2, "solve": t4 - t3}
        core.check_rows(A)
        u = res.u.astype(core.dtype)
        if res.status is Status.OPTIMAL:
            core.last_certified = u
        core.record(x, p, u)
        info = core.shield_info(u_req, u, res.status, res.slack, t4 - t0, h)
        ub = np.concatenate([[1.0], res.u])
        info["shield_feasibility_margin"] = res.feasibility_margin
        info["shield_residual_mean"] = mean @ ub
        info["shield_residual_std"] = np.linalg.norm(np.einsum("bcr,c->br", L, ub), axis=1)
        return u, info
