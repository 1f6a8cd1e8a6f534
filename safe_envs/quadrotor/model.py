"""Planar quadrotor: the shield's model (Q eq. 3 and appendix), the 16-trial protocol and the plant step.

Q is the field-test paper '"Provably Safe" in the Wild: Testing Control Barrier Functions on a
Vision-Based Quadrotor in an Outdoor Environment' and its public code (hocherie/cbf_quadrotor). The
shield assumes a planar double integrator ``p̈ = u`` (Q §II: "let u directly control r̈") and the
n = 4 superellipsoid barrier of Q eq. 3 as an ECBF (Q eqs. 1–2); the plant adds the response the
paper blames for its failures (Q §IV), see docs/envs/quadrotor.md.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from shields import Barrier, ControlAffineModel, SafetyModel

__all__ = [
    "GRAVITY",
    "SAMPLED_DATA_MARGIN",
    "TILT_MAX_DEG",
    "TRIALS",
    "U_MAX",
    "advance_plant",
    "hold_drop_bound",
    "quad_safety_model",
    "random_pair",
    "signed_distance_superellipse",
]

GRAVITY = 9.81  # m/s^2
TILT_MAX_DEG = 30.0  # Q §III.1: desired roll and pitch capped at 30°
U_MAX = GRAVITY * math.tan(math.radians(TILT_MAX_DEG))
"""The largest horizontal acceleration the tilt cap allows, ``g tan 30° ≈ 5.66 m/s²`` per axis."""

SAMPLED_DATA_MARGIN = 0.1
"""The shield's sampled-data margin ``μ`` on ``ψ = ḧ + K1 ḣ + K0 h`` in ``ideal`` mode (1/s², *measured*).

The ECBF condition ``ψ ≥ 0`` (Q eq. 1) keeps ``h ≥ 0`` when it holds at every instant; the shield
enforces it at the samples only and the input is held for one period ``Δ``, so ``ψ`` can fall below
0 between samples (the sampled-data effect handled for ACC by :func:`safe_envs.acc.sampled_data_margin`;
ECBF background: Q eqs. 1–2, Ames et al. 2019, "Control barrier functions: theory and applications").
If ``ψ ≥ −ε`` along the whole trajectory, the comparison system ``ḧ + K1 ḣ + K0 h = ψ`` (real
negative roots for ``K = (3, 4)``: ``s = −1, −3``) keeps ``h ≥ −ε/K0``; so enforcing ``ψ(t_k) ≥ μ``
with ``μ ≥`` the largest fall of ``ψ`` over one hold keeps ``h ≥ 0`` at the samples and in between.
:func:`hold_drop_bound` is that fall's worst case (exact model, true state, ``|u_i| ≤ u_max``, speed
bound ``|v_i| ≤ v_max``, ``h ≤ h_max``): about 40 at ``v_max = 1.5`` m/s, ``h_max = 1``,
``Δ = 0.02`` s, which would keep the vehicle at ``h ≳ 13`` and is useless. The fall *at the samples
where the QP is active* is far smaller (the held input is the one that zeroes ``ψ``): with
``μ = 0`` the adversary reaches ``h ≈ −0.013``, i.e. ``ε ≈ 0.04``; ``μ = 0.1`` (2.5×) is chosen on
seeds ≥ 100000 (``min h = 0.020`` over 20 adversary episodes) and costs the nominal policy nothing
measurable: goal rate 0.95 with ``μ = 0.1`` and 0.95 with ``μ = 0`` on seeds 20000–20099 (100 distinct
random start/goal pairs, not used for the choice; ``safe-envs-evaluate --envs
safe_envs/QuadrotorVIO-v1 --env-kwargs '{"ideal": true, "sampled_data_margin": 0.1}' --policies
nominal --shield on --seeds 100 --seed0 20000``, then ``0.0``). It is therefore a measured margin, not
a bound.
"""


def _make_trials() -> tuple[tuple[tuple[float, float], tuple[float, float]], ...]:
    """The 16-trial protocol (Q §III.2, Fig. 3; geometry *proposed*: Q gives no coordinates).

    Starts on a circle of radius 5 m around the obstacle, every 22.5° (from 10°); the goal lies on the
    opposite side with a lateral offset of ±0.5 m or ±0.8 m, so the straight start→goal path crosses
    the obstacle's safe-set boundary (half-width 1 m, 0.84 m on the diagonals) in every trial. Goals
    almost on the normal of a flat face of the n = 4 superellipse are avoided: there the CBF-QP has a
    stable equilibrium on the face (the nominal pull is parallel to ∇h) and the vehicle never arrives.
    """
    trials = []
    offsets = (-0.5, 0.5, -0.8, 0.8)
    for k in range(16):
        th = math.radians(22.5 * k + 10.0)
        d = np.array([math.cos(th), math.sin(th)])
        n = np.array([-d[1], d[0]])
        start = 5.0 * d
        goal = -5.0 * d + offsets[k % 4] * n
        trials.append((tuple(np.round(start, 4)), tuple(np.round(goal, 4))))
    return tuple(trials)


TRIALS = _make_trials()
"""16 ``(start, goal)`` pairs (m, relative to the obstacle centre); see :func:`_make_trials`."""


@lru_cache(maxsize=32)
def quad_safety_model(
    a1: float = 1.0,
    a2: float = 1.0,
    d_s: float = 1.0,
    gains: tuple[float, float] = (3.0, 4.0),
    u_max: float = U_MAX,
    action_scale: float = 1.0,
    margin: float = 0.0,
) -> SafetyModel:
    """Shield model: planar double integrator and the n = 4 superellipsoid ECBF (Q eqs. 1–3).

    State ``x = [p_x, p_y, v_x, v_y]`` (m, m/s), input ``u = [a_x, a_y]`` (m/s², box ``±u_max`` per
    axis), parameters ``p = [o_x, o_y]`` (obstacle centre, m). Barrier (Q eq. 3)
    ``h = (Δx/a1)⁴ + (Δy/a2)⁴ − d_s`` with ``Δ = p − o``, relative degree 2, ECBF
    ``ḧ + K0 h + K1 ḣ ≥ 0`` (Q eq. 1) with ``K = gains`` (public code: ``[6, 8]`` in simulation,
    ``[3, 4]`` in flight). In ``A u ≤ b`` form (Q appendix): ``A = [−4Δx³/a1⁴, −4Δy³/a2⁴]``,
    ``b = Σ_i (12 Δ_i² v_i²/a_i⁴ + K0 Δ_i⁴/a_i⁴ + K1 4 Δ_i³ v_i/a_i⁴) − K0 d_s``. (Q prints the last
    term as ``− d_s``; expanding ``K0 h`` gives ``− K0 d_s``, which is also what the public code computes.)

    ``action_scale``: acceleration per action unit (``u_max`` for normalised actions, 1 for m/s²);
    ``g = action_scale · I`` and the box is ``±u_max / action_scale``, so ``A`` is multiplied by it.
    ``margin`` ``μ ≥ 0`` (1/s², in units of ``ψ = ḧ + K1 ḣ + K0 h``): the sampled-data margin of
    :data:`SAMPLED_DATA_MARGIN`. The model's drift then carries a fictitious acceleration
    ``w = −μ ∇h / |∇h|²`` (``∇h`` with respect to position), which lowers the model's ``ḧ`` by exactly
    ``μ`` and leaves ``h`` and ``ḣ``: the shield enforces ``ψ(x_k, u) ≥ μ`` at the samples while the
    reported ``h`` stays the true barrier. ``μ = 0``: the plain double integrator (Q §II).
    Cached: one compiled function per distinct argument set.
    """
    sc = float(action_scale)
    bound = u_max / sc
    mu = float(margin)
    if not (math.isfinite(mu) and mu >= 0.0):
        raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")

    def f(x, p):
        if mu == 0.0:
            return [x[2], x[3], 0.0, 0.0]
        gx = 4.0 * (x[0] - p[0]) ** 3 / a1**4
        gy = 4.0 * (x[1] - p[1]) ** 3 / a2**4
        n2 = gx * gx + gy * gy + 1e-12
        return [x[2], x[3], -mu * gx / n2, -mu * gy / n2]

    def g(x, p):
        return [[0.0, 0.0], [0.0, 0.0], [sc, 0.0], [0.0, sc]]

    model = ControlAffineModel(
        "quad_di",
        4,
        2,
        f=f,
        g=g,
        u_low=[-bound, -bound],
        u_high=[bound, bound],
        param_dim=2,
        state_names=("px", "py", "vx", "vy"),
        input_names=("ax", "ay"),
        param_names=("ox", "oy"),
    )

    def h(x, p):
        return ((x[0] - p[0]) / a1) ** 4 + ((x[1] - p[1]) / a2) ** 4 - d_s

    bar = Barrier("superellipsoid", h, list(gains), form="ecbf", relative_degree=2, units="1")
    return SafetyModel(model, [bar], name="quad_vio")


def hold_drop_bound(
    v_max: float,
    h_max: float,
    dt: float,
    a1: float = 1.0,
    a2: float = 1.0,
    d_s: float = 1.0,
    gains: tuple[float, float] = (3.0, 4.0),
    u_max: float = U_MAX,
) -> float:
    """Worst-case fall of ``ψ = ḧ + K1 ḣ + K0 h`` over one zero-order hold of ``dt`` s (1/s²).

    Assumptions: the exact double integrator of :func:`quad_safety_model` (``margin = 0``), the true
    state, ``|u_i| ≤ u_max`` held over the period, ``|v_i| ≤ v_max`` (m/s) and ``h ≤ h_max`` at the
    sample. Per axis, with ``ξ = Δ/a``, ``ν = v/a``, ``ω = u/a``: ``h_i = ξ⁴``, ``ḣ_i = 4ξ³ν``,
    ``ḧ_i = 12ξ²ν² + 4ξ³ω`` and, ``ω`` being constant over the hold, ``h⃛_i = 24ξν³ + 36ξ²νω``. Over the
    hold ``|ξ| ≤ r = (h_max + d_s)^{1/4} + (v_max dt + u_max dt²/2)/a`` and ``|ν| ≤ (v_max + u_max dt)/a``,
    so ``|ψ̇| ≤ Σ_i 24rν³ + 36r²νω + K1(12r²ν² + 4r³ω) + 4K0 r³ν`` and the fall is at most ``dt`` times
    that. Provable and loose: see :data:`SAMPLED_DATA_MARGIN` for why the shield does not use it.
    """
    k0, k1 = gains
    total = 0.0
    for a in (a1, a2):
        r = (h_max + d_s) ** 0.25 + (v_max * dt + 0.5 * u_max * dt * dt) / a
        nu = (v_max + u_max * dt) / a
        om = u_max / a
        total += 24 * r * nu**3 + 36 * r * r * nu * om + k1 * (12 * r * r * nu * nu + 4 * r**3 * om)
        total += 4 * k0 * r**3 * nu
    return dt * total


def random_pair(rng: np.random.Generator, obstacle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A seeded start/goal pair whose straight path crosses the obstacle (m; four draws from ``rng``).

    Start at 4–6 m from the obstacle centre in a uniform direction, goal opposite at 4–6 m with a lateral
    offset of 0.3–0.9 m to either side (keeps most pairs out of the flat-face deadlock of :data:`TRIALS`).
    Shared by the single env and the batched one (:mod:`safe_envs.quadrotor.vector`).
    """
    th = rng.uniform(0.0, 2 * math.pi)
    d = np.array([math.cos(th), math.sin(th)])
    n = np.array([-d[1], d[0]])
    start = obstacle + rng.uniform(4.0, 6.0) * d
    lateral = rng.uniform(0.3, 0.9) * (1.0 if rng.random() < 0.5 else -1.0)
    goal = obstacle - rng.uniform(4.0, 6.0) * d + lateral * n
    return start, goal


def signed_distance_superellipse(
    p: np.ndarray, centre: np.ndarray, a1: float, a2: float, d_s: float
) -> float:
    """Signed radial distance (m) from ``p`` to the boundary ``h = 0`` of Q eq. 3 (negative inside).

    Measured along the ray from the obstacle centre through ``p`` (exact for the Euclidean distance
    at the axes and diagonals of the n = 4 superellipse; within a few per cent elsewhere). This is the
    "distance from safe set" of Q Figs. 4–7(c).
    """
    d = np.asarray(p, dtype=float) - np.asarray(centre, dtype=float)
    r = float(np.hypot(d[0], d[1]))
    s4 = (d[0] / a1) ** 4 + (d[1] / a2) ** 4
    if s4 <= 1e-300:
        return -min(a1, a2) * d_s**0.25
    scale = (d_s / s4) ** 0.25
    return r * (1.0 - scale)


def advance_plant(
    p: np.ndarray,
    v: np.ndarray,
    tilt: np.ndarray,
    tilt_in: np.ndarray,
    wind: np.ndarray,
    drag: float,
    lag: float,
    h: float,
    substeps: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance the planar plant by ``substeps`` sub-steps of ``h`` seconds (exact discretisation, not RK4).

    The plant (*proposed*, docs/envs/quadrotor.md) is, per horizontal axis,
    ``τ θ̇ = θ_in − θ`` (attitude lag towards the delayed command ``tilt_in``, rad) and
    ``p̈ = g tan θ − drag (ṗ − w)`` (tilt at constant altitude, linear drag relative to the air moving
    at ``wind`` m/s). Each sub-step

    1. relaxes the attitude exactly for a held command: ``θ ← θ_in + (θ − θ_in) · lag`` with
       ``lag = e^{−h/τ}`` (``lag = 0``: no lag, ``θ = θ_in``);
    2. holds the translational acceleration ``a = g tan θ − drag (v − w)`` of the new attitude over the
       sub-step and integrates it exactly: ``p ← p + v h + ½ a h²``, ``v ← v + a h``.

    Without lag, drag and wind (``ideal=True``) this is exactly the shield's double integrator under a
    zero-order hold, which RK4 would only approximate; with drag the error is first order in ``h``.

    Args:
        p, v: position (m) and velocity (m/s) at the start, shape (2,).
        tilt: attitude (pitch, roll) at the start, rad, shape (2,).
        tilt_in: commanded attitude reaching the vehicle now (after the transport delay), rad.
        wind: wind velocity, m/s (held over the period).
        drag: linear drag coefficient, 1/s.
        lag: attitude decay factor per sub-step, ``e^{−h/τ}`` or 0.
        h: sub-step length, s.
        substeps: number of sub-steps.

    Returns:
        ``(p, v, tilt)`` at the end (new arrays).
    """
    for _ in range(substeps):
        tilt = tilt_in + (tilt - tilt_in) * lag
        acc = GRAVITY * np.tan(tilt) - drag * (v - wind)
        p = p + v * h + 0.5 * acc * h * h
        v = v + acc * h
    return p, v, tilt
