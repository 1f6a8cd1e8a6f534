"""The lowest layer of every environment: the template :class:`SafeEnv`, validators, and the one
integrator (:func:`shields.integrate.rk4`, re-exported here)."""

from safe_envs.core.env import RENDER_MODES, VIOLATION_TOL, SafeEnv, is_violation, true_barriers
from safe_envs.core.params import ParamsMixin, replace_nested, resolve_params
from safe_envs.core.validation import (
    check_action,
    check_bool,
    check_choice,
    check_finite,
    check_nonnegative,
    check_positive,
    clip_action,
    replace_params,
)
from shields.integrate import rk4

__all__ = [
    "RENDER_MODES",
    "VIOLATION_TOL",
    "ParamsMixin",
    "SafeEnv",
    "check_action",
    "check_bool",
    "check_choice",
    "check_finite",
    "check_nonnegative",
    "check_positive",
    "clip_action",
    "is_violation",
    "replace_nested",
    "replace_params",
    "resolve_params",
    "rk4",
    "true_barriers",
]
