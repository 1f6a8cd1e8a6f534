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
from typing import Any

import numpy as np

from shields import Barrier, ControlAffineModel, SafetyModel
from shields import symbolic as sym

__all__ = [
    "ACTION_ROUNDING",
    "GRAVITY",
    "QP_TOLERANCE",
    "SAMPLED_DATA_MARGIN",
    "TILT_MAX_DEG",
    "TRIALS",
    "U_MAX",
    "advance_plant",
    "detour_velocity",
    "hold_drop_bound",
    "hold_margin",
    "quad_safety_model",
    "random_pair",
    "signed_distance_superellipse",
]

GRAVITY = 9.81  # m/s^2
TILT_MAX_DEG = 30.0  # Q §III.1: desired roll and pitch capped at 30°
U_MAX = GRAVITY * math.tan(math.radians(TILT_MAX_DEG))
"""The largest horizontal acceleration the tilt cap allows, ``g tan 30° ≈ 5.66 m/s²`` per axis."""

SAMPLED_DATA_MARGIN = 0.1
"""The former constant sampled-data margin ``μ`` of ``ideal`` mode (1/s², *measured*, 0.2.0; still accepted
as ``sampled_data_margin=0.1``). ``ideal`` mode now uses the derived per-state margin of
:func:`hold_margin` instead: the constant was chosen on adversary runs, proved nothing, and left the vehicle
at rest at ``h = μ/K0 ≈ 0.033`` on a flat face of the superellipse (a CBF-QP equilibrium).
"""

QP_TOLERANCE = 1e-6
"""Added to the derived margin (1/s², the units of ``ψ``): covers the QP solver's tolerance on a row
(rows hold to about 1e-8 in the shield's own checks), so that a solution on the row's boundary still
satisfies the inequality of :func:`hold_margin`'s proof."""

ACTION_ROUNDING = 2.0**-23
"""The float32 action the shield hands to the env differs from the QP's solution by at most this times
``u_max`` per axis (m/s²; half a float32 ulp is ``≤ 2^-25`` on ``[-1, 1]`` and ``≤ 2^-22`` on
``[-u_max, u_max]`` m/s²), which moves ``ψ0`` by at most ``ACTION_ROUNDING · u_max · ‖∇h‖₁``: the
derived model adds that too."""


def hold_margin(
    x,
    o,
    a1: float,
    a2: float,
    d_s: float,
    gains: tuple[float, float],
    u_max: float,
    hold_s: float,
    ops: Any = None,
) -> Any:
    """Derived per-state sampled-data margin ``μ(x)`` (1/s²): ``ψ(t_k) ≥ μ(x_k)`` keeps ``ψ ≥ 0`` over the hold.

    Works on numbers (numpy, the default ``ops``) and on CasADi expressions (``ops =``
    :mod:`shields.symbolic`): ``x = [p_x, p_y, v_x, v_y]`` (m, m/s), ``o`` the obstacle centre (m).

    **Setting.** The shield's model is exact (``ideal`` mode: true state, no wind, drag, lag or delay): the
    plant is the double integrator ``p̈ = u`` with ``u`` held over ``[t_k, t_k + Δ]``, ``Δ = hold_s``, and
    ``|u_i| ≤ u_max`` per axis. ``ψ = ḧ + K1 ḣ + K0 h`` (Q eq. 1) with the superellipsoid
    ``h = Σ_i ξ_i⁴ − d_s``, ``ξ_i = Δ_i/a_i`` (Q eq. 3; ``Δ = p − o``), ``ν_i = v_i/a_i``, ``ω_i = u_i/a_i``.

    **Why ψ ≥ 0 on the whole hold suffices** (ECBF, Q eqs. 1–2; Nguyen & Sreenath 2016; Ames et al. 2019):
    the gains factor as ``s² + K1 s + K0 = (s + λ1)(s + λ2)`` with real ``λ1, λ2 > 0`` (checked by the
    shield's ``Barrier``). With ``h1 = ḣ + λ1 h``, ``ψ = ḣ1 + λ2 h1``; ``ψ ≥ 0`` on an interval gives
    ``h1(t) ≥ e^{−λ2 (t−t_k)} h1(t_k)`` and then ``h(t) ≥ e^{−λ1 (t−t_k)} h(t_k)`` (comparison lemma), so
    the set ``C = {h ≥ 0, h1 ≥ 0}`` is invariant *in continuous time*: at the next sample and at every
    instant in between, the plant's sub-steps included.

    **The bound.** Over the hold ``ψ(t_k + τ) = ψ0 + τ ψ̇0 + ∫_0^τ (τ − s) ψ̈ ds`` (Taylor with integral
    remainder), where, per axis (``h_i = ξ_i⁴``, ``ω`` constant):

    * ``ψ0 = e0 + ∇h·u``, ``e0 = vᵀ∇²h v + K1 ḣ + K0 h`` — the ECBF row itself;
    * ``ψ̇0 = d0 + cᵀu``, ``d0 = Σ 24 ξ ν³ + K1 vᵀ∇²h v + K0 ḣ``, ``c_i = 36 ξ_i² ν_i / a_i + K1 ∂h/∂p_i``
      (``h⃛_i = 24 ξν³ + 36 ξ²νω``) — affine in ``u``, computed exactly;
    * ``ψ̈ = h⁗ + K1 h⃛ + K0 ḧ ≥ −M`` on the reachable set of one hold, with ``h⁗_i = 24ν⁴ + 144 ξν²ω +
      36 ξ²ω² ≥ −min(144 ξ̄ν̄²ω̄, 120 ν̄⁴)`` (the second form: ``36(ξω + 2ν²)² − 120ν⁴``),
      ``|h⃛_i| ≤ 24 ξ̄ν̄³ + 36 ξ̄²ν̄ω̄``, ``ḧ_i ≥ −4 ξ̄³ω̄``; ``ξ̄_i = |ξ_i| + |ν_i| Δ + ω̄_i Δ²/2``,
      ``ν̄_i = |ν_i| + ω̄_i Δ``, ``ω̄_i = u_max/a_i`` bound ``|ξ|, |ν|, |ω|`` over the hold for every input
      in the box.

    So ``ψ ≥ L(τ) = ψ0 + τ ψ̇0 − τ² M/2``, concave in ``τ``: ``L ≥ 0`` on ``[0, Δ]`` iff ``L(0) = ψ0 ≥ 0``
    and ``L(Δ) ≥ 0``. To make one linear row of it, split ``c = β ∇h + c'`` for any ``β`` with
    ``1 + βΔ > 0``: then ``cᵀu = β (ψ0 − e0) + c'ᵀu`` and ``c'ᵀu ≥ −u_max ‖c'‖₁`` on the box, so
    ``L(Δ) ≥ (1 + βΔ) ψ0 + Δ (d0 − β e0 − u_max ‖c'‖₁) − Δ² M/2``. Hence

        ``ψ0 ≥ μ(x) = max(0, [Δ² M/2 − Δ (d0 − β e0 − u_max ‖c'‖₁)] / (1 + βΔ))``

    implies ``L ≥ 0`` on the hold for **every** ``u`` in the box that satisfies the row. ``β`` is the
    projection ``cᵀ∇h / |∇h|²`` (so ``c' ⟂ ∇h`` and only the tangential part of ``c`` is taken at its
    worst over the box), floored at ``−1/(2Δ)`` to keep ``1 + βΔ ≥ 1/2``; any ``β`` is valid, this one is
    the tightest of the family in the direction the row controls. At rest near a face ``μ ≈ Δ² M/2 ≈
    0.03`` (``Δ = 0.02`` s, defaults); ``μ`` grows with the speed towards the obstacle (tests compare it
    against sampled trajectories).

    Assumptions (the proof holds only under them): exact model and true state (``ideal=True``), the
    start in ``C`` (at rest with ``h > 0``: ``h1 = λ1 h > 0``), and every step's QP solved with the row
    satisfied (status ``optimal``); a ``relaxed`` step carries no guarantee. The shield's model adds
    the QP's tolerance (:data:`QP_TOLERANCE`) and the float32 rounding of the action
    (:data:`ACTION_ROUNDING`).

    Returns ``μ(x)`` without :data:`QP_TOLERANCE` (a number or an expression).
    """
    if ops is None:
        abs_, max_, min_ = np.abs, np.maximum, np.minimum
    else:
        abs_, max_, min_ = ops.fabs, ops.fmax, ops.fmin
    k0, k1 = float(gains[0]), float(gains[1])
    dt = float(hold_s)
    e0: Any = -k0 * float(d_s)
    d0: Any = 0.0
    M: Any = 0.0
    grads, cs = [], []
    for i, a in enumerate((float(a1), float(a2))):
        xi = (x[i] - o[i]) / a
        nu = x[2 + i] / a
        om = float(u_max) / a
        hdot_i = 4 * xi**3 * nu
        vhv_i = 12 * xi**2 * nu**2  # v_i² ∂²h/∂p_i²
        e0 = e0 + vhv_i + k1 * hdot_i + k0 * xi**4
        d0 = d0 + 24 * xi * nu**3 + k1 * vhv_i + k0 * hdot_i
        grad = 4 * xi**3 / a  # ∂h/∂p_i
        grads.append(grad)
        cs.append(36 * xi**2 * nu / a + k1 * grad)
        xb = abs_(xi) + abs_(nu) * dt + 0.5 * om * dt * dt
        nb = abs_(nu) + om * dt
        M = M + min_(144 * xb * nb**2 * om, 120 * nb**4)
        M = M + k1 * (24 * xb * nb**3 + 36 * xb**2 * nb * om) + 4 * k0 * xb**3 * om
    g2 = grads[0] ** 2 + grads[1] ** 2
    beta = max_((cs[0] * grads[0] + cs[1] * grads[1]) / max_(g2, 1e-300), -0.5 / dt)
    l1 = abs_(cs[0] - beta * grads[0]) + abs_(cs[1] - beta * grads[1])
    num = 0.5 * dt * dt * M - dt * (d0 - beta * e0 - float(u_max) * l1)
    return max_(num / (1.0 + beta * dt), 0.0)


def _make_trials() -> tuple[tuple[tuple[float, float], tuple[float, float]], ...]:
    """The 16-trial protocol (Q §III.2, Fig. 3; geometry *proposed*: Q gives no coordinates).

    Starts on a circle of radius 5 m around the obstacle, every 22.5° (from 10°); the goal lies on the
    opposite side with a lateral offset of ±0.5 m or ±0.8 m, so the straight start→goal path crosses
    the obstacle's safe-set boundary (half-width 1 m, 0.84 m on the diagonals) in every trial. Goals
    almost on the normal of a flat face of the n = 4 superellipse are avoided: there the CBF-QP with Q's
    plain nominal (``nominal_detour_speed=0``; the default detours, :func:`detour_velocity`) has a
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
    hold_s: float | None = None,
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
    ``hold_s`` (s, the control period, or ``None``): add the derived per-state margin
    :func:`hold_margin` over a zero-order hold of that length (plus :data:`QP_TOLERANCE` and the float32
    rounding of the action, :data:`ACTION_ROUNDING`) to ``μ``, carried
    the same way (``w = −μ(x) ∇h / |∇h|²``, exact wherever ``∇h ≠ 0``, i.e. away from the centre).
    Cached: one compiled function per distinct argument set.
    """
    sc = float(action_scale)
    bound = u_max / sc
    mu = float(margin)
    if not (math.isfinite(mu) and mu >= 0.0):
        raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")
    if hold_s is not None and not (isinstance(hold_s, int | float) and math.isfinite(hold_s) and hold_s > 0):
        raise ValueError(f"hold_s must be a finite number > 0 (s) or None, got {hold_s!r}")

    def f(x, p):
        gx = 4.0 * (x[0] - p[0]) ** 3 / a1**4
        gy = 4.0 * (x[1] - p[1]) ** 3 / a2**4
        if hold_s is not None:
            rounding = ACTION_ROUNDING * u_max * (sym.fabs(gx) + sym.fabs(gy))
            mu_x = (
                mu + QP_TOLERANCE + rounding + hold_margin(x, p, a1, a2, d_s, gains, u_max, hold_s, ops=sym)
            )
            n2 = sym.fmax(gx * gx + gy * gy, 1e-300)
            return [x[2], x[3], -mu_x * gx / n2, -mu_x * gy / n2]
        if mu == 0.0:
            return [x[2], x[3], 0.0, 0.0]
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
    that. Provable and loose (about 40 at ``v_max = 1.5`` m/s, ``h_max = 1``, ``Δ = 0.02`` s): the shield
    uses the per-state :func:`hold_margin` instead.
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


def detour_velocity(
    p: np.ndarray,
    goal: np.ndarray,
    centre: np.ndarray,
    a1: float,
    a2: float,
    d_s: float,
    speed: float,
    h_near: float = 1.0,
) -> np.ndarray:
    """Tangential velocity (m/s) that takes the nominal controller round the obstacle when the goal is behind it.

    The CBF-QP with a goal-seeking nominal controller has equilibria on the boundary where the nominal
    pull is anti-parallel to ``∇h`` (Reis, Aguiar & Tabuada 2021, "Control barrier function-based
    quadratic programs introduce undesirable asymptotically stable equilibria"); on the flat faces of
    the ``n = 4`` superellipse they are stable and the vehicle stops at rest there. This term breaks the
    tie in the *nominal* controller (the shield is unchanged): ``v = speed · w_near · w_block · s · t̂``
    with ``t̂ = ∇h/|∇h|`` turned by +90°, ``w_near = clip((h_near − h)/h_near, 0, 1)`` (only close to the
    boundary; ``h`` of Q eq. 3), ``w_block = clip(−n̂ · ê, 0, 1)`` (``ê`` the unit vector to the goal:
    only while the goal lies behind the boundary's tangent), and the sense ``s = sign((p − o) × (goal − o))``
    (+1 on the line): the side of the obstacle the vehicle is already on, which keeps its sign as the
    vehicle moves that way, so the term does not chatter.

    Works on one position ``(2,)`` or a batch ``(N, 2)`` (``goal`` alike; ``centre`` ``(2,)``).
    """
    p, goal = np.asarray(p, dtype=float), np.asarray(goal, dtype=float)
    a = np.array([a1, a2], dtype=float)
    r = p - centre
    grad = 4.0 * r**3 / a**4
    gn = np.sqrt(np.sum(grad * grad, axis=-1, keepdims=True))
    n = grad / np.maximum(gn, 1e-300)
    t = np.stack([-n[..., 1], n[..., 0]], axis=-1)
    e = goal - p
    en = np.sqrt(np.sum(e * e, axis=-1, keepdims=True))
    e_hat = e / np.maximum(en, 1e-300)
    h = np.sum((r / a) ** 4, axis=-1) - d_s
    w_near = np.clip((h_near - h) / h_near, 0.0, 1.0)
    w_block = np.clip(-np.sum(n * e_hat, axis=-1), 0.0, 1.0)
    q = goal - centre
    side = np.where(r[..., 0] * q[..., 1] - r[..., 1] * q[..., 0] >= 0.0, 1.0, -1.0)
    return (speed * w_near * w_block * side)[..., None] * t


def random_pair(rng: np.random.Generator, obstacle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A seeded start/goal pair whose straight path crosses the obstacle (m; four draws from ``rng``).

    Start at 4–6 m from the obstacle centre in a uniform direction, goal opposite at 4–6 m with a lateral
    offset of 0.3–0.9 m to either side (keeps most pairs out of the flat-face deadlock of :data:`TRIALS`, which the plain nominal meets).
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
