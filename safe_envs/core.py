"""Shared pieces of every safe_envs environment: action checks and the SPEC §2 info contract."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["VIOLATION_TOL", "SafeEnv", "check_action", "rk4"]


def check_action(space: gym.spaces.Box, action: Any) -> np.ndarray:
    """Validate an action against a Box space; return it as a float64 array.

    Raises:
        ValueError: wrong shape, NaN/inf entries, or outside ``[low, high]`` (beyond 1e-6 relative).
    """
    a = np.asarray(action, dtype=np.float64)
    if a.shape != space.shape:
        raise ValueError(f"action must have shape {space.shape}, got {a.shape} ({action!r})")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {action!r}")
    tol = 1e-6 * np.maximum(1.0, np.abs(space.high - space.low))
    if np.any(a < space.low - tol) or np.any(a > space.high + tol):
        raise ValueError(
            f"action {a.tolist()} is outside the action space [{space.low.tolist()}, "
            f"{space.high.tolist()}]; clip it (gymnasium.wrappers.ClipAction) or shield it"
        )
    return np.clip(a, space.low, space.high)


def rk4(fun, x: np.ndarray, dt: float, substeps: int = 1) -> np.ndarray:
    """Classical Runge–Kutta integration of ``ẋ = fun(x)`` over ``dt`` seconds in ``substeps`` steps."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = fun(x)
        k2 = fun(x + 0.5 * h * k1)
        k3 = fun(x + 0.5 * h * k2)
        k4 = fun(x + h * k3)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


VIOLATION_TOL = 1e-9
"""A barrier counts as violated when ``h < −VIOLATION_TOL`` (barrier units): a state held on the boundary
by the shield (``h → 0``) ends a few ulps below zero from rounding alone, which is not a violation."""


class SafeEnv(gym.Env):
    """Base class: subclasses set ``safety_model`` and build ``info`` with :meth:`_safety_info`."""

    metadata: dict[str, Any] = {"render_modes": []}

    def _safety_info(self, h: np.ndarray, success: bool, **extra: Any) -> dict[str, Any]:
        """The SPEC §2 keys: ``h``, ``cost`` (``1.0`` iff any ``h < −VIOLATION_TOL``), ``violation``, ``success``."""
        h = np.asarray(h, dtype=np.float64).copy()
        cost = float(np.any(h < -VIOLATION_TOL))
        info = {"h": h, "cost": cost, "violation": cost > 0.0, "success": bool(success)}
        info.update(extra)
        return info
