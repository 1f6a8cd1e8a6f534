"""The ACC plant: one right-hand side for every road (the lead's seeded manoeuvres: :mod:`safe_envs.acc.state`).

The plant state is ``s = [p, v, z, v_lead]`` (m, m/s, m, m/s): the safety model's ``[p, v, z]``
(Ames et al. 2014) plus the lead's speed, which the plant integrates from the lead's acceleration.
The road constants enter as an :class:`~safe_envs.acc.ACCParams` for the surface *under the ego at
the stage's position*, so a switching road (T §3.1.3, eq. 3.4) is the same right-hand side with a
state-dependent ``road`` (see ``docs/envs/acc.md``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from safe_envs.acc.params import ACCParams

__all__ = [
    "LEAD_ACCEL_RANGE",
    "clip_value",
    "lead_acceleration",
    "plant_derivatives",
    "plant_rhs",
    "plant_step",
    "select",
]

LEAD_ACCEL_RANGE = (-3.0, 1.5)
"""Range of the random lead profile's accelerations, m/s² (*proposed*): it brakes harder than the ego can
(``c_d g = 2.94`` m/s²)."""


def select(cond: Any, a: Any, b: Any) -> Any:
    """``a`` where ``cond`` else ``b``: :func:`numpy.where` for arrays, the scalar branch for scalars (the
    same values; the branch keeps the single env's step fast, ``np.where`` on scalars costs ~10x)."""
    if cond.__class__ is bool and not isinstance(a, np.ndarray) and not isinstance(b, np.ndarray):
        return a if cond else b  # Python floats (the single env): the cheapest test first
    if isinstance(cond, np.ndarray) or isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.where(cond, a, b)
    return a if cond else b


def clip_value(x: Any, lo: float, hi: float) -> Any:
    """:func:`numpy.clip` for arrays, the scalar branch for scalars (a float; the same value: ``x`` itself
    unless it is strictly outside ``[lo, hi]``, NaN stays NaN)."""
    if isinstance(x, np.ndarray):
        return np.clip(x, lo, hi)
    return lo if x < lo else hi if x > hi else float(x)


def lead_acceleration(v_lead: Any, a_lead: Any, lead_accel_max: float | None = None) -> Any:
    """The lead's acceleration (m/s²) the plant applies at lead speed ``v_lead`` (m/s) for a commanded
    ``a_lead``: clipped to ``±lead_accel_max`` if given, and 0 where the lead stands (``v_lead ≤ 0``) and
    would brake. Floats give a float, arrays (broadcast) an array, element by element the same."""
    if lead_accel_max is not None:
        a_lead = clip_value(a_lead, -lead_accel_max, lead_accel_max)
        a_lead = a_lead if isinstance(a_lead, np.ndarray) and a_lead.ndim else float(a_lead)
    stands = (v_lead <= 0.0) & (a_lead < 0.0)
    return (0.0 if stands else a_lead) if stands.__class__ is bool else select(stands, 0.0, a_lead)


def plant_derivatives(
    v: Any,
    v_lead: Any,
    force: Any,
    a_lead: Any,
    road: ACCParams,
    lead_accel_max: float | None = None,
    mass_scale: float = 1.0,
    friction_scale: float = 1.0,
) -> tuple[Any, Any, Any, Any]:
    """``(ṗ, v̇, ż, v̇_lead)`` of the ACC plant at ego speed ``v`` and lead speed ``v_lead`` (m/s): the
    one definition of the plant (:func:`plant_rhs` packs it in an array). Floats give floats (the
    single env's RK4 stages, :func:`plant_step`), arrays give arrays, element by element the same."""
    m = road.mass * mass_scale
    fr = friction_scale * (road.f0 + road.f1 * v + road.f2 * v * v)
    acc = (force - fr) / m
    stop = (v <= 0.0) & (acc < 0.0)
    acc = (0.0 if stop else acc) if stop.__class__ is bool else select(stop, 0.0, acc)
    return v, acc, v_lead - v, lead_acceleration(v_lead, a_lead, lead_accel_max)


def plant_step(
    s: tuple[float, float, float, float],
    dt: float,
    force: float,
    a_lead: float,
    road: ACCParams,
    lead_accel_max: float | None = None,
    mass_scale: float = 1.0,
    friction_scale: float = 1.0,
    road_at: Callable[[tuple[float, float, float, float]], tuple[ACCParams, float | None]] | None = None,
) -> tuple[float, float, float, float]:
    """One RK4 period ``dt`` (s) of the ACC plant (:func:`plant_derivatives`) on the four plant floats
    ``s = (p, v, z, v_lead)``, force and commanded lead acceleration held.

    ``road`` and ``lead_accel_max`` hold over the period, or ``road_at(y) -> (road, lead_accel_max)``
    gives them at every stage state ``y`` (a switching road). The arithmetic is that of
    :func:`shields.integrate.rk4` (one sub-step), operation for operation on Python floats instead of
    4-element arrays (a NumPy call on 4 entries costs ~10x the float arithmetic), so the result is
    bit-identical to ``rk4(lambda t, y: plant_rhs(y, …), s, dt)`` (``tests/safe_envs/test_step_fast.py``).
    """
    p, v, z, w = s
    h = dt
    c = 0.5 * h
    ms, fs, f = mass_scale, friction_scale, plant_derivatives
    if road_at is None:  # one road: plant_derivatives' arithmetic inlined, stage by stage
        return _plain_step(p, v, z, w, h, force, a_lead, road, lead_accel_max, ms, fs)
    else:

        def rhs(y: tuple[float, float, float, float]) -> tuple[Any, Any, Any, Any]:
            road_y, lead_max = road_at(y)
            return f(y[1], y[3], force, a_lead, road_y, lead_max, ms, fs)

        k1 = rhs(s)
        k2 = rhs((p + c * k1[0], v + c * k1[1], z + c * k1[2], w + c * k1[3]))
        k3 = rhs((p + c * k2[0], v + c * k2[1], z + c * k2[2], w + c * k2[3]))
        k4 = rhs((p + h * k3[0], v + h * k3[1], z + h * k3[2], w + h * k3[3]))
    k = h / 6.0
    return (
        p + k * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
        v + k * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]),
        z + k * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2]),
        w + k * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3]),
    )


def _plain_step(
    p: float,
    v: float,
    z: float,
    w: float,
    h: float,
    force: float,
    a_lead: float,
    road: ACCParams,
    lead_accel_max: float | None,
    ms: float,
    fs: float,
) -> tuple[float, float, float, float]:
    """:func:`plant_step` on one road: the four :func:`plant_derivatives` stages written out on floats
    (the same operations in the same order: bit-identical, ``tests/safe_envs/test_step_fast.py``)."""
    m = road.mass * ms
    f0, f1, f2 = road.f0, road.f1, road.f2
    if lead_accel_max is not None:  # lead_acceleration's clip (the same at every stage)
        a_lead = clip_value(a_lead, -lead_accel_max, lead_accel_max)
    brakes = a_lead < 0.0  # a standing lead (v_lead ≤ 0) does not brake further
    c = 0.5 * h
    a1 = (force - fs * (f0 + f1 * v + f2 * v * v)) / m
    a1 = 0.0 if v <= 0.0 and a1 < 0.0 else a1
    l1 = 0.0 if brakes and w <= 0.0 else a_lead
    v2, w2 = v + c * a1, w + c * l1
    a2 = (force - fs * (f0 + f1 * v2 + f2 * v2 * v2)) / m
    a2 = 0.0 if v2 <= 0.0 and a2 < 0.0 else a2
    l2 = 0.0 if brakes and w2 <= 0.0 else a_lead
    v3, w3 = v + c * a2, w + c * l2
    a3 = (force - fs * (f0 + f1 * v3 + f2 * v3 * v3)) / m
    a3 = 0.0 if v3 <= 0.0 and a3 < 0.0 else a3
    l3 = 0.0 if brakes and w3 <= 0.0 else a_lead
    v4, w4 = v + h * a3, w + h * l3
    a4 = (force - fs * (f0 + f1 * v4 + f2 * v4 * v4)) / m
    a4 = 0.0 if v4 <= 0.0 and a4 < 0.0 else a4
    l4 = 0.0 if brakes and w4 <= 0.0 else a_lead
    k = h / 6.0
    return (
        p + k * (v + 2 * v2 + 2 * v3 + v4),
        v + k * (a1 + 2 * a2 + 2 * a3 + a4),
        z + k * ((w - v) + 2 * (w2 - v2) + 2 * (w3 - v3) + (w4 - v4)),
        w + k * (l1 + 2 * l2 + 2 * l3 + l4),
    )


def plant_rhs(
    s: np.ndarray,
    force: float | np.ndarray,
    a_lead: float | np.ndarray,
    road: ACCParams,
    lead_accel_max: float | None = None,
    mass_scale: float = 1.0,
    friction_scale: float = 1.0,
) -> np.ndarray:
    """``ṡ`` of the ACC plant at ``s = [p, v, z, v_lead]`` under a wheel force held over the period.

    ``v̇ = (force − friction_scale · F_r(v)) / (mass_scale · m)``, ``F_r = f0 + f1 v + f2 v²`` with the
    constants of ``road``; ``ż = v_lead − v``; ``v̇_lead = a_lead`` (:func:`lead_acceleration`); the
    values of :func:`plant_derivatives`.

    Args:
        s: plant state (m, m/s, m, m/s), shape ``(4,)``, or ``(4, N)`` for ``N`` cars on the same road
            (one column each).
        force: wheel force, N (already saturated to what the road transmits); a float or ``(N,)``.
        a_lead: commanded lead acceleration, m/s²; a float or ``(N,)``.
        road: constants of the surface under the ego at ``s[0]`` (mass, resistance).
        lead_accel_max: if given, ``a_lead`` is clipped to ``±lead_accel_max`` (m/s²; the friction
            limit of the lead's surface), else used as it is.
        mass_scale, friction_scale: plant mass and resistance relative to ``road`` (model mismatch).

    Returns:
        ``ṡ`` in the shape of ``s``; a column equals the single-state call on that column exactly.

    Brakes and drag hold a stopped car, they do not reverse it: at ``v ≤ 0`` a negative ego
    acceleration and at ``v_lead ≤ 0`` a negative lead acceleration are set to 0.
    """
    _, v, _, v_lead = s
    return np.array(
        plant_derivatives(v, v_lead, force, a_lead, road, lead_accel_max, mass_scale, friction_scale)
    )
