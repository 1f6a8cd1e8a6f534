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
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from shields.core import ShieldCore
from shields.learning.cone import ConeConstraint, ConeFilter, ConicFilter
from shields.learning.dataset import ResidualPredictor
from shields.options import take_options
from shields.typing import FloatArray
from shields.wrappers.single import CBFShield

__all__ = [
    "BETA_PRESETS",
    "ConeOptions",
    "ConeViews",
    "GPCBFShield",
    "beta_cantelli",
    "beta_gaussian",
    "check_beta_predictor",
    "pin_blas_threads",
    "use_cone_filter",
]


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


@dataclass(frozen=True, eq=False)
class ConeOptions:
    """The options of the GP cone filter (:class:`GPCBFShield`, :class:`~shields.learning.VectorGPCBFShield`).

    Attributes:
        beta: the multiplier ``β`` of the chance constraint ``ψ̂ + μ − β σ ≥ 0``: a finite number ``>= 0``
            or a key of :data:`BETA_PRESETS` (stored as the number); default 2.326 (Gaussian, δ = 0.01).
        feasibility_margin: compute the per-step feasibility margin (``info["shield_feasibility_margin"]``)
            also when the step is feasible (for several inputs a second SOCP).
        soft_penalty: weight of the soft rows' slack (several inputs; see :class:`ConicFilter`), finite ``> 0``.
        pin_threads: pin BLAS to one thread (:func:`pin_blas_threads`) when the shield is built.
    """

    beta: float | str = 2.326
    feasibility_margin: bool = True
    soft_penalty: float = 1e4
    pin_threads: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "beta", check_beta_predictor(self.beta, None))
        sp = self.soft_penalty
        if (
            isinstance(sp, bool)
            or not isinstance(sp, int | float | np.integer | np.floating)
            or not (math.isfinite(sp) and sp > 0)
        ):
            raise ValueError(f"soft_penalty must be a finite number > 0, got {sp!r}")
        object.__setattr__(self, "soft_penalty", float(sp))
        object.__setattr__(self, "feasibility_margin", bool(self.feasibility_margin))
        object.__setattr__(self, "pin_threads", bool(self.pin_threads))


def use_cone_filter(core: ShieldCore, predictor: ResidualPredictor | None, cone: ConeOptions) -> ConeFilter:
    """Give the shield core ``core`` the GP cone filter of ``cone`` (built from the core's box and weights;
    the single-env and the vector GP shield share it) and return it."""
    check_beta_predictor(cone.beta, predictor)
    if cone.pin_threads:
        pin_blas_threads(1)
    qp = core.qp
    f = ConeFilter(
        qp.u_low,
        qp.u_high,
        qp.W,
        predictor,
        float(cone.beta),
        core.safety_model.barrier_names,
        soft_penalty=cone.soft_penalty,
        feasibility_margin=cone.feasibility_margin,
    )
    core.use_filter(f)
    return f


class ConeViews:
    """Mixin of the GP shields: views of the cone filter in their core's filter stage."""

    core: ShieldCore

    @property
    def cone_filter(self) -> ConeFilter:
        """The core's filter stage."""
        f = self.core.filter
        assert isinstance(f, ConeFilter)
        return f

    @property
    def predictor(self) -> ResidualPredictor | None:
        """The residual model (settable: a refitted or replaced predictor is used from the next step)."""
        return self.cone_filter.predictor

    @predictor.setter
    def predictor(self, value: ResidualPredictor | None) -> None:
        check_beta_predictor(self.beta, value)
        self.cone_filter.predictor = value

    @property
    def beta(self) -> float:
        """The cone multiplier ``β``."""
        return self.cone_filter.beta

    @property
    def want_margin(self) -> bool:
        """Whether the feasibility margin is computed for feasible steps too."""
        return self.cone_filter.want_margin

    @property
    def conic(self) -> ConicFilter:
        """The persistent Clarabel solver of the cone filter."""
        return self.cone_filter.conic


class GPCBFShield(ConeViews, CBFShield):
    """CBF shield with a learned residual and a chance constraint per barrier (an SOCP).

    Args:
        env: the environment (provides the nominal safety model and ``info["state_estimate"]``).
        predictor: a :class:`~shields.learning.ResidualPredictor` (e.g. :class:`~shields.learning.AffineGP`);
            ``None``: no residual (the cone filter then reduces to the nominal CBF-QP).
        cone: the cone filter's options (:class:`ConeOptions`: ``beta``, ``feasibility_margin``,
            ``soft_penalty``, ``pin_threads``).
        options: the shield options (:class:`~shields.options.ShieldOptions`: ``weights``, ``margin``,
            ``on_invalid_state``, …). ``solver`` and ``solver_options`` concern its QP, which this shield
            does not use.
        safety_model: override the env's safety model.
        **flat: the fields of either as flat keywords (``beta=3.09``, ``margin=0.1``), replacing theirs;
            any other keyword raises ``TypeError``.

    Info keys, in addition to the ``shield_*`` keys of :class:`~shields.CBFShield`:
    ``shield_feasibility_margin`` (``max_{u∈box} min_i g_i(u)``, condition units; negative: infeasible,
    the step was relaxed), ``shield_residual_mean`` and ``shield_residual_std`` (per barrier, at the
    applied input). ``shield_solve_time_s`` covers the rows, the prediction, the cone build and the solve;
    :attr:`timings` keeps the last step's breakdown.

    The shield is the :class:`~shields.core.ShieldCore` of :class:`~shields.CBFShield` with the cone
    filter (:class:`~shields.learning.cone.ConeFilter`) as its filter stage: request and state checks,
    the stale-state guard, the invalid-data path (``on_invalid_state``, the env's backup by default),
    rows that overflow, records and info keys are the core's. Requests of any magnitude are saturated
    to the request box before the cone solver (as the QP does).
    """

    def __init__(
        self,
        env: gym.Env,
        predictor: ResidualPredictor | None = None,
        *,
        cone: ConeOptions | None = None,
        **flat: Any,
    ) -> None:
        cone_opts = take_options(ConeOptions, type(self).__name__, cone, flat)
        check_beta_predictor(cone_opts.beta, predictor)
        super().__init__(env, **flat)
        use_cone_filter(self.core, predictor, cone_opts)

    @property
    def timings(self) -> dict[str, float]:
        """The last step's breakdown, s: ``rows`` (the rest of ``shield_solve_time_s``: rows, margin,
        checks; 0 with ``record_time=False``), ``predict``, ``cones``, ``solve``."""
        parts = self.cone_filter.timings
        if not parts:
            return {}
        total = float((self.last_info or {}).get("shield_solve_time_s", 0.0))
        return {"rows": max(0.0, total - sum(parts.values())), **parts}

    def cones(
        self, A: np.ndarray, b: np.ndarray, x: np.ndarray, p: FloatArray | None
    ) -> list[ConeConstraint]:
        """The chance constraints at ``(x, p)`` from the nominal rows ``A u ≤ b``."""
        return self.cone_filter.cones(A, b, x, p)
