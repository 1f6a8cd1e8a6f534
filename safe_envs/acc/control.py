"""The nominal ACC controller: closed form of the min-norm CLF-QP for speed tracking.

Ames et al. 2014 track the desired speed with the CLF ``V = (v − v_d)²`` and the condition
``V̇ ≤ −c V`` (rate ``c = 5``, 1/s); the min-norm CLF-QP is T eq. 3.23 (CLF: T Def. 3.5, eq. 3.21).
With ``V̇ = 2 e (u − F_r)/m`` (``e = v − v_d``) the constraint is ``e u ≤ e F_r − (c/2) m e²`` and the
QP ``min u²`` has the closed form of :func:`clf_force`. See ``docs/envs/acc.md``.
"""

from __future__ import annotations

from typing import overload

import numpy as np

from safe_envs.acc.params import ACCParams
from safe_envs.acc.plant import clip_value, select

__all__ = ["CLF_RATE", "clf_action", "clf_force"]

CLF_RATE = 5.0
"""Rate ``c`` of the CLF condition ``V̇ ≤ −c V``, 1/s (Ames et al. 2014)."""


@overload
def clf_force(v: float, road: ACCParams, rate: float = CLF_RATE) -> float: ...
@overload
def clf_force(v: np.ndarray, road: ACCParams, rate: float = CLF_RATE) -> np.ndarray: ...
def clf_force(v: float | np.ndarray, road: ACCParams, rate: float = CLF_RATE) -> float | np.ndarray:
    """Min-norm force (N) with ``V̇ ≤ −rate · V`` for ``V = (v − v_d)²`` under the resistance of ``road``.

    ``e = v − v_d``; ``u = max(0, F_r − (rate/2) m e)`` for ``e < 0`` (speed up: the smallest force
    that does it), ``u = min(0, F_r − (rate/2) m e)`` for ``e > 0``, ``u = 0`` at ``e = 0``;
    ``F_r = f0 + f1 v + f2 v²`` and ``m``, ``v_d`` of ``road``. Not bounded (see :func:`clf_action`).
    ``v`` a float gives a float, an array of speeds (m/s) the array of forces, element by element the same.

    >>> from safe_envs.acc import ACCParams
    >>> clf_force(24.0, ACCParams()), round(clf_force(23.9, ACCParams()), 2)  # F_r + 2.5 m · 0.1
    (0.0, 674.9)
    >>> clf_force(np.array([24.0, 23.9]), ACCParams()).round(2).tolist()
    [0.0, 674.9]
    """
    fr = road.f0 + road.f1 * v + road.f2 * v * v
    e = v - road.vd
    k = 0.5 * rate
    u = fr - k * road.mass * e
    # e < 0: max(0, u); e > 0: min(0, u); e = 0: 0 (the comparisons as Python's max/min make them)
    return select(e < 0, select(u > 0.0, u, 0.0), select((e > 0) & (u < 0.0), u, 0.0))


def clf_action(
    v: float | np.ndarray, road: ACCParams, action_scale: float, action_bound: float, rate: float = CLF_RATE
) -> np.ndarray:
    """:func:`clf_force` as an action ``(1,)`` float32: ``u / action_scale``, clipped to the tighter of
    the road's force bound ``u_max / action_scale`` and ``action_bound`` (the action space's); for an
    array of ``N`` speeds the ``(N, 1)`` actions."""
    bound = min(road.u_max / action_scale, action_bound)
    if v.__class__ is float:  # the single env: clf_force's arithmetic on floats, without its select calls
        e = v - road.vd
        f = road.f0 + road.f1 * v + road.f2 * v * v - 0.5 * rate * road.mass * e
        f = (f if f > 0.0 else 0.0) if e < 0 else (f if e > 0 and f < 0.0 else 0.0)
        s = f / action_scale
        return np.array([-bound if s < -bound else bound if s > bound else s], dtype=np.float32)
    u = clf_force(v, road, rate)
    a = clip_value(u / action_scale, -bound, bound)
    if isinstance(a, np.ndarray):
        return np.asarray(a, dtype=np.float32)[..., None]
    return np.array([a], dtype=np.float32)
