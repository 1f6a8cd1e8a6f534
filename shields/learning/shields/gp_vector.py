"""The GP-HOCBF shield for a ``gymnasium.vector`` env (T ch. 5; one cone per barrier and sub-env).

:class:`VectorGPCBFShield` is the :class:`~shields.VectorCBFShield` sibling of
:class:`~shields.learning.GPCBFShield`: the nominal rows of all ``N`` sub-envs come from one native
call (:meth:`~shields.ShieldCore.rows_batch`), then each sub-env's cones are built from the residual
predictor and solved — in closed form for one input, with one persistent Clarabel solver otherwise
(:class:`~shields.learning.cone.ConeFilter`, the filter stage of the core of
:class:`~shields.VectorCBFShield`; per-sub-env checks, fallback and overflow handling are the core's).
The per-sub-env solves run one after another (the one-input closed form costs tens of microseconds;
a vectorised interval computation over the batch is not implemented). The info holds the same keys as
the single-env shield, as ``(N,)`` arrays (``(N, n_barriers)`` for the residual keys).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from shields.learning.cone import ConeFilter, ConicFilter
from shields.learning.dataset import ResidualPredictor
from shields.learning.shields.gp import check_beta_predictor, pin_blas_threads
from shields.wrappers.vector import VectorCBFShield

__all__ = ["VectorGPCBFShield"]


class VectorGPCBFShield(VectorCBFShield):
    """Chance-constrained cone filter for every sub-env of a vector env.

    Args:
        env: the vector env (sub-envs provide the safety model and ``state_estimate``).
        predictor: a :class:`~shields.learning.ResidualPredictor` shared by the sub-envs, or ``None``.
        beta, feasibility_margin, soft_penalty, pin_threads: as in :class:`~shields.learning.GPCBFShield`.
        **kwargs: the options of :class:`~shields.VectorCBFShield`.
    """

    def __init__(
        self,
        env: gym.vector.VectorEnv,
        predictor: ResidualPredictor | None = None,
        *,
        beta: float | str = 2.326,
        feasibility_margin: bool = True,
        soft_penalty: float = 1e4,
        pin_threads: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        beta = check_beta_predictor(beta, predictor)
        if pin_threads:
            pin_blas_threads(1)
        core = self.core
        #: the core's filter stage (the cone filter, shared with the single-env shield)
        self.cone_filter = ConeFilter(
            core.qp.u_low,
            core.qp.u_high,
            core.qp.W,
            predictor,
            beta,
            core.safety_model.barrier_names,
            soft_penalty=soft_penalty,
            feasibility_margin=feasibility_margin,
        )
        core.use_filter(self.cone_filter)

    @property
    def predictor(self) -> ResidualPredictor | None:
        """The shared residual model (settable, as for the single-env shield)."""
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
    def conic(self) -> ConicFilter:
        """The persistent Clarabel solver of the cone filter."""
        return self.cone_filter.conic
