"""The one ODE integrator (lowest layer: the envs' plants and the shields' model predictions use it): classical Runge–Kutta (RK4) with a zero-order-hold input.

Each control period of length ``dt`` is split into ``substeps`` equal sub-steps; the right-hand side
receives the time at each stage (road profiles, wind) and an optional hook runs after every sub-step
(mechanical stops clip the steering angles there). Time advances by repeated addition ``t ← t + h`` so
that results do not depend on how a period is split into calls.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["rk4"]

RHS = Callable[[Any, np.ndarray], np.ndarray]
"""``(t, x) ↦ ẋ``; ``t`` a float, or an array of per-column times for a batch (columns of ``x``)."""


def rk4(
    fun: RHS,
    x: np.ndarray,
    dt: float,
    substeps: int = 1,
    t0: float | np.ndarray = 0.0,
    after_substep: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """Integrate ``ẋ = fun(t, x)`` from ``t0`` over ``dt`` seconds with ``substeps`` RK4 sub-steps.

    Args:
        fun: right-hand side ``(t, x) ↦ ẋ`` (the input is held constant by the caller's closure).
        x: state at ``t0``.
        dt: integration length, s (> 0).
        substeps: number of equal sub-steps (≥ 1).
        t0: time at the start, s (an array: one per column of a batched ``x``).
        after_substep: optional ``x ↦ x'`` applied after each sub-step (e.g. clipping to mechanical stops).

    Returns:
        The state at ``t0 + dt`` (a new array).
    """
    h = dt / substeps
    t = t0
    for _ in range(substeps):
        k1 = fun(t, x)
        k2 = fun(t + 0.5 * h, x + 0.5 * h * k1)
        k3 = fun(t + 0.5 * h, x + 0.5 * h * k2)
        k4 = fun(t + h, x + h * k3)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        if after_substep is not None:
            x = after_substep(x)
        t += h
    return x
