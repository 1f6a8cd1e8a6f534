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

from shields.learning.dataset import ResidualPredictor
from shields.learning.shields.gp import ConeOptions, ConeViews, check_beta_predictor, use_cone_filter
from shields.options import take_options
from shields.wrappers.vector import VectorCBFShield

__all__ = ["VectorGPCBFShield"]


class VectorGPCBFShield(ConeViews, VectorCBFShield):
    """Chance-constrained cone filter for every sub-env of a vector env.

    Args:
        env: the vector env (sub-envs provide the safety model and ``state_estimate``).
        predictor: a :class:`~shields.learning.ResidualPredictor` shared by the sub-envs, or ``None``.
        cone: the cone filter's options (:class:`~shields.learning.shields.gp.ConeOptions`), as in
            :class:`~shields.learning.GPCBFShield`.
        **flat: the shield options (``options=``, :class:`~shields.options.ShieldOptions`) of
            :class:`~shields.VectorCBFShield`, and the fields of either as flat keywords.
    """

    def __init__(
        self,
        env: gym.vector.VectorEnv,
        predictor: ResidualPredictor | None = None,
        *,
        cone: ConeOptions | None = None,
        **flat: Any,
    ) -> None:
        cone_opts = take_options(ConeOptions, type(self).__name__, cone, flat)
        check_beta_predictor(cone_opts.beta, predictor)
        super().__init__(env, **flat)
        use_cone_filter(self.core, predictor, cone_opts)
