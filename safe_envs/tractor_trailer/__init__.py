"""Tractor-trailer obstacle courses with multiple high-order CBFs (T §4.5–4.6; docs/envs/tractor_trailer.md).

Modules, bottom up:

* :mod:`~safe_envs.tractor_trailer.kinematics` — the one definition of the MSTTR/SSTTR vector field
  (T eq. 4.41–4.42), the state/input specs with T Table 4.1 bounds and the plant :func:`plant_step`;
* :mod:`~safe_envs.tractor_trailer.safety_model` — :func:`ttr_safety_model`, one position barrier per
  body and obstacle (T eq. 4.44–4.46), obstacles as safety parameters;
* :mod:`~safe_envs.tractor_trailer.geometry` — body rectangles and clearances for collision reports;
* :mod:`~safe_envs.tractor_trailer.courses` — :func:`turn_course`, :func:`clutter_course`,
  :func:`random_course` (reference trajectories and obstacles);
* :mod:`~safe_envs.tractor_trailer.mpc` — the LTV-MPC nominal tracker (T eq. 4.47–4.50);
  :mod:`~safe_envs.tractor_trailer.mpc_batch` — the same at many states at once;
* :mod:`~safe_envs.tractor_trailer.env` — :class:`TractorTrailerEnv`, registered as
  ``safe_envs/TractorTrailerTurn-v2``, ``safe_envs/TractorTrailerClutter-v2`` and
  ``safe_envs/TractorTrailerCourse-v2``;
* :mod:`~safe_envs.tractor_trailer.vector` — :class:`TractorTrailerVectorEnv`, their natively batched
  ``vector_entry_point``.
"""

from safe_envs.tractor_trailer.courses import SCENARIOS, Course, clutter_course, random_course, turn_course
from safe_envs.tractor_trailer.env import TractorTrailerEnv
from safe_envs.tractor_trailer.geometry import (
    BODY_WIDTH,
    OBSTACLE_RADIUS,
    body_rectangles,
    obstacle_clearances,
    protected_radius,
)
from safe_envs.tractor_trailer.kinematics import (
    L1,
    L2,
    STEERING_MODES,
    STEERING_RATE_MAX,
    STEERING_STOP,
    SUBSTEPS,
    TS,
    TTRSpec,
    plant_step,
    rate_limit,
    steering_angle,
    trailer_point,
    ttr_rhs,
    ttr_spec,
)
from safe_envs.tractor_trailer.mpc import LTVMPC, MPCResult, mpc_weights, to_model_input, to_mpc_input
from safe_envs.tractor_trailer.params import MAX_OBSTACLES, TractorTrailerParams
from safe_envs.tractor_trailer.safety_model import (
    D1,
    D2,
    K1_CASCADE,
    K1_SSTTR_ECBF,
    K2_CASCADE,
    ttr_safety_model,
)

__all__ = [
    "BODY_WIDTH",
    "D1",
    "D2",
    "K1_CASCADE",
    "K1_SSTTR_ECBF",
    "K2_CASCADE",
    "L1",
    "L2",
    "LTVMPC",
    "MAX_OBSTACLES",
    "OBSTACLE_RADIUS",
    "SCENARIOS",
    "STEERING_MODES",
    "STEERING_RATE_MAX",
    "STEERING_STOP",
    "SUBSTEPS",
    "TS",
    "Course",
    "MPCResult",
    "TTRSpec",
    "TractorTrailerEnv",
    "TractorTrailerParams",
    "body_rectangles",
    "clutter_course",
    "mpc_weights",
    "obstacle_clearances",
    "plant_step",
    "protected_radius",
    "random_course",
    "rate_limit",
    "steering_angle",
    "to_model_input",
    "to_mpc_input",
    "trailer_point",
    "ttr_rhs",
    "ttr_safety_model",
    "ttr_spec",
    "turn_course",
]
