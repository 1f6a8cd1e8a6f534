"""Safety models of the ACC family: the point-mass ACC model (fixed or switched road) and the highway gap model.

Barrier conditions are the relative-degree-1 CBF condition ``ḣ ≥ −α h`` (T Def. 3.9, eq. 3.32) and,
for the gap barrier, the high-order cascade (T eq. 4.34); the shield solves the CBF-QP (T eq. 3.44).
The ACC model is that of Ames et al. 2014; the highway model is the ego's lane in highway-env
(Leurent 2018). A lead whose speed changes is a state of the model (``v̇_L = â_L``), in the ACC
lead model (:func:`acc_lead_model`) and the highway model alike; both share the gap dynamics
(:func:`_follow_f`), the braking-distance term and the sampled-data margin
(:func:`sampled_data_margin`). Derivations: ``docs/envs/acc.md``.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from safe_envs.acc.params import ACC_BARRIERS, LEAD_BARRIERS, ROAD_MODES, ACCParams
from safe_envs.core import check_nonnegative, check_positive
from shields import Barrier, ControlAffineModel, SafetyModel
from shields import symbolic as sym

__all__ = [
    "IDM_ACC_MAX",
    "V_MAX",
    "acc_lead_model",
    "acc_safety_model",
    "ego_accel_bound",
    "highway_safety_model",
    "sampled_data_margin",
    "switching_oracle_model",
]


@lru_cache(maxsize=32)
def acc_safety_model(
    params: ACCParams = ACCParams(),
    barriers: tuple[str, ...] = ("headway", "braking"),
    cbf_rate: float = 5.0,
    gap_gains: tuple[float, float] = (1.0, 1.0),
    action_scale: float | None = None,
    road_as_params: bool = False,
    margin: float = 0.0,
) -> SafetyModel:
    """The ACC safety model of a lead at constant speed, with the road constants fixed or given as parameters.

    State ``x = [p, v, z]`` (m, m/s, m); dynamics ``ṗ = v``, ``v̇ = (u − F_r(v))/m``,
    ``ż = v_lead − v − μ`` with ``F_r = f0 + f1 v + f2 v²`` (Ames et al. 2014) and ``μ = margin`` (m/s,
    the sampled-data margin of :func:`sampled_data_margin`, in ``[0, V_MAX]``; 0: the continuous-time model); input the env's action (force
    ``= action_scale · action`` N; ``action_scale = u_max`` for normalised actions, 1 for newtons),
    box ``|action| ≤ u_max/action_scale``.

    Parameters ``p``:

    * ``road_as_params=False``: ``p = [v_lead]`` (m/s); ``f0, f1, f2, c_d`` are those of ``params``;
    * ``road_as_params=True``: ``p = [v_lead, f0, f1, f2, c_d]``, the road constants are inputs of the
      model, so one unswitched model serves every surface of a switching road (T §3.1.3, eq. 3.4; the
      env fills ``p`` with the mode it believes in). ``params`` then gives only ``m``, ``g``, ``T_h``,
      ``z_min`` and the box.

    Barriers (any non-empty subset of :data:`~safe_envs.acc.ACC_BARRIERS`): ``headway`` ``z − T_h v``;
    ``braking`` ``z − T_h v − (v_lead − v)²/(2 c_d g)`` (both relative degree 1, rate ``cbf_rate``,
    1/s); ``gap`` ``z − z_min`` (relative degree 2, cascade ``gap_gains``). Cached: one compiled
    function per distinct argument set.

    The lead's speed is a parameter, so ``ḣ`` has no lead-acceleration term: the model is exact for a
    lead at constant speed only (for a lead that brakes see :func:`acc_lead_model`). There the
    symmetric braking barrier of Ames et al. 2014 is control invariant: at full braking,
    ``v̇ = −β`` with ``β ≥ b = c_d g`` (for ``c_d ≤ u_max_g``), ``ḣ = T_h β + w (β/b − 1) − μ ≥
    T_h b − μ > 0`` while closing (``w = v − v_lead ≥ 0``), and ``ḣ ≥ −w − μ + T_h β − |w| β/b``
    otherwise, which is positive until ``|w|`` is so large that accelerating raises ``h``
    (``∂h/∂v = −T_h + |w|/b > 0``).
    """
    unknown = set(barriers) - set(ACC_BARRIERS)
    if unknown or not barriers:
        raise ValueError(f"barriers must be a non-empty subset of {ACC_BARRIERS}, got {barriers!r}")
    P = params
    scale = P.u_max if action_scale is None else float(action_scale)
    u_bound = P.u_max / scale

    def road(p: Any) -> tuple[Any, Any, Any, Any]:
        """``(f0, f1, f2, c_d)``: constants of ``params``, or symbols of ``p``."""
        if road_as_params:
            return p[1], p[2], p[3], p[4]
        return P.f0, P.f1, P.f2, P.c_d

    def f(x: Any, p: Any) -> list[Any]:
        v = x[1]
        f0, f1, f2, _ = road(p)
        zdot = p[0] - v - margin if margin else p[0] - v
        return [v, -(f0 + f1 * v + f2 * v * v) / P.mass, zdot]

    def g(x: Any, p: Any) -> list[list[float]]:
        return [[0.0], [scale / P.mass], [0.0]]

    def braking(x: Any, p: Any) -> Any:
        return x[2] - P.T_h * x[1] - (p[0] - x[1]) ** 2 / (2 * road(p)[3] * P.g)

    if check_nonnegative("margin", margin) > V_MAX:
        raise ValueError(
            f"margin (the sampled-data margin μ) must be in [0, {V_MAX}] m/s (``V_MAX``, the "
            f"largest speed of the model: a larger offset makes every state unsafe), got {margin!r}"
        )
    name = "acc_switch" if road_as_params else "acc"
    param_names = ("v_lead", "f0", "f1", "f2", "c_d") if road_as_params else ("v_lead",)
    model = ControlAffineModel(
        name,
        3,
        1,
        f=f,
        g=g,
        u_low=[-u_bound],
        u_high=[u_bound],
        param_dim=len(param_names),
        state_names=("p", "v", "z"),
        input_names=("u",),
        param_names=param_names,
    )
    defs = {
        "headway": Barrier("headway", lambda x, p: x[2] - P.T_h * x[1], [cbf_rate], "cbf", units="m"),
        "braking": Barrier("braking", braking, [cbf_rate], "cbf", units="m"),
        "gap": Barrier("gap", lambda x, p: x[2] - P.z_min, list(gap_gains), "hocbf", units="m"),
    }
    return SafetyModel(model, [defs[b] for b in barriers], name=name)


def switching_oracle_model(cbf_rate: float = 5.0, action_scale: float = 4855.95) -> SafetyModel:
    """:func:`acc_safety_model` of the switching road: ``p = [v_lead, f0, f1, f2, c_d]``, dry box.

    Barriers ``headway`` and ``braking`` (rate ``cbf_rate``, 1/s); vehicle and input box of
    ``ROAD_MODES["dry"]`` (``|action| ≤ 4855.95 N / action_scale``).
    """
    return acc_safety_model(
        ROAD_MODES["dry"], ("headway", "braking"), float(cbf_rate), (1.0, 1.0), float(action_scale), True
    )


#: highway-env's IDM clip on the other vehicles' acceleration (``IDMVehicle.ACC_MAX``), m/s².
IDM_ACC_MAX = 6.0

V_MAX = 60.0
"""Ego speed up to which the ACC sampled-data margin is derived, m/s (the observation range of ``ACC-v2``)."""


def ego_accel_bound(params: ACCParams, v_max: float = V_MAX) -> float:
    """Bound ``A = (u_max + F_r(v_max))/m`` on the ACC ego's ``|v̇|`` for ``0 ≤ v ≤ v_max`` (m/s²).

    Full throttle gives ``v̇ = (u_max − F_r)/m ≤ u_max/m``, full braking ``−(u_max + F_r)/m``; ``F_r``
    grows with ``v``. At the benchmark values ``A = 3.67`` m/s².
    """
    P = params
    return (P.u_max + P.f0 + P.f1 * v_max + P.f2 * v_max * v_max) / P.mass


def sampled_data_margin(
    accel_bound: float,
    braking_decel: float | None,
    dt: float,
    substeps: int | None,
    lead_accel_max: float = IDM_ACC_MAX,
) -> float:
    """Sampled-data margin ``μ`` (m/s) on ``ḣ`` that turns the continuous CBF condition into a discrete one.

    Setting: the shield sees the state at ``t_k`` and holds ``a = accel_bound · u`` for one control
    period ``Δ = dt``; highway-env advances ego and lead by ``N = substeps`` explicit-Euler steps of
    ``δ = Δ/N`` (positions with the old speeds, then speeds), the lead's acceleration ``a_L,j``
    (its IDM command, recomputed every ``δ``) lying in ``[−a_max, a_max]``, ``a_max = lead_accel_max``.

    Let ``w = v − v_L`` (closing speed), ``φ(w) = max(0, w)²/(2b)`` (C¹, convex, ``φ'' ≤ 1/b``), so
    ``h = z − z0 − T_h v − φ(w)``, and let ``ḣ_k`` be the model's ``ḣ`` at ``t_k`` with the lead
    acceleration the model is given, ``â_L ≤ a_L,j`` for all ``j`` (see
    :class:`~safe_envs.acc.ACCHighwayEnv`). Summing the Euler steps,

        z_N − z = (v_L − v) Δ + δ² Σ_j (N−1−j)(a_L,j − a),        w_N − w = (a − ā_L) Δ,

    (``ā_L`` the mean of ``a_L,j``) and so, exactly,

        h_N − h − Δ ḣ_k = −δ² Σ_j (N−1−j)(a − a_L,j)
                          − [φ(w_N) − φ(w) − φ'(w)(w_N − w)] + φ'(w)(ā_L − â_L) Δ.

    The last term is ``≥ 0`` because ``φ' ≥ 0`` and ``â_L ≤ ā_L``; the bracket is in
    ``[0, (w_N − w)²/(2b)]`` by convexity and ``φ'' ≤ 1/b``; ``|a − a_L,j| ≤ A + a_max``. Hence

        h_N − h ≥ Δ ḣ_k − Δ μ,    μ = (A + a_max)·(1 − 1/N)·Δ/2 + (A + a_max)²·Δ/(2b)

    (second term absent for ``b = None``). Enforcing ``ḣ_k ≥ −α h_k + μ`` therefore gives the
    discrete-time CBF property ``h_{k+1} ≥ (1 − αΔ) h_k``: with ``αΔ ≤ 1``, ``h_k ≥ 0 ⇒ h_{k+1} ≥ 0``
    at every sample, and after a jump into ``h < 0`` (cut-in) ``h`` recovers at least geometrically,
    while the QP stays feasible. It is the worst case over inputs and lead accelerations, an
    upper bound on ``−ḧ`` times ``Δ/2`` (``N → ∞`` is the continuous-time zero-order hold). It is a
    bound on the residual of ``ḣ`` as in T eq. 3.40, compensated in the constraint rather than left to
    shrink the kept set by ``α⁻¹(μ)`` (T eq. 3.41–3.43). Its cost is
    small: in steady following (``w = 0``, ``a = a_L = 0``) the ego settles ``μ/α`` further back in ``h``
    (0.6 m at the defaults: ``μ = 1.21 m/s``, ``α = 2/s``). Not covered: the lead's heading rate
    during its own lane changes (``v_L`` is its lane-direction speed), the ego's speed clips (they
    only reduce ``a`` or act at ``v = 0``), a crashed lead (highway-env brakes it at ``−speed``/s,
    beyond ``a_max``) and lead changes (``h`` itself jumps; no CBF prevents that).

    **Continuous plant** (``substeps=None``: the ACC envs integrate the held force with RK4, whose
    error is far below the margin): the same bound with ``N → ∞``, ``μ = (A + a_max) Δ/2 +
    (A + a_max)² Δ/(2b)``, from ``h(t_k + Δ) = h_k + Δ ḣ(t_k) + ∫₀^Δ (Δ − t) ḧ dt``. It bounds
    ``(Δ/2) sup(−ḧ)`` for the ACC barriers with ``A = ego_accel_bound`` (3.67 m/s²), ``b = c_d g``
    and ``a_max`` the lead's acceleration bound (0 for a constant lead), for ``v ≤ 60`` m/s. There
    ``−ḧ = v̇ + v̇²/b − a_L (1 + a_L/b_L) + c v̈`` for ``stopping`` (``c = T_h + v/b``) and the Ames
    form (``a_L = 0``, ``c = T_h + (v − v_L)/b``), with ``v̈ = −F_r'(v) v̇/m``: on throttle
    (``0 < v̇ ≤ u_max/m = 2.94``) at most ``5.89 + b_L/4 + 0.07``, on braking (``−A ≤ v̇ < 0``) at most
    ``max(0, A²/b − A) + b_L/4 + 1.8`` (resistance at 60 m/s), both below ``2μ/Δ ≥ A + A²/b + a_max``
    (8.25 m/s² for the constant lead); the headway's ``−ḧ = v̇ − a_L + T_h v̈ ≤ A + a_max + 0.1``.
    The tests check the bound on the plant.
    """
    A, am = float(accel_bound), float(lead_accel_max)
    frac = 1.0 if substeps is None else 1.0 - 1.0 / int(substeps)
    mu = (A + am) * frac * dt / 2.0
    if braking_decel is not None:
        mu += (A + am) ** 2 * dt / (2.0 * float(braking_decel))
    return mu


def _follow_f(x: Any, p: Any, v_dot: Any) -> list[Any]:
    """Drift of the car-following state ``x = [s, v, z, v_L]``, ``p = [â_L, μ]``: ``ṡ = v``,
    ``v̇ = v_dot``, ``ż = v_L − v − μ``, ``v̇_L = â_L`` (the ACC lead model and the highway model)."""
    return [x[1], v_dot, x[3] - x[1] - p[1], p[0]]


def _braking_distance(closing: Any, decel: float) -> Any:
    """``max(0, closing)² / (2 decel)`` (m): the distance to shed a closing speed (m/s) at ``decel`` (C¹)."""
    return sym.fmax(0.0, closing) ** 2 / (2.0 * decel)


@lru_cache(maxsize=32)
def acc_lead_model(
    params: ACCParams = ACCParams(),
    barriers: tuple[str, ...] = ("headway", "stopping"),
    cbf_rate: float = 5.0,
    gap_gains: tuple[float, float] = (1.0, 1.0),
    action_scale: float | None = None,
    lead_brake: float = 3.0,
) -> SafetyModel:
    """The ACC model of a lead whose speed changes: ``x = [p, v, z, v_L]``, ``p = [â_L, μ]``.

    ``ṗ = v``, ``v̇ = (action_scale · u − F_r(v))/m``, ``ż = v_L − v − μ``, ``v̇_L = â_L`` (the gap
    dynamics of :func:`highway_safety_model`; vehicle of Ames et al. 2014): the lead's speed is a
    measured state, ``â_L`` (m/s²) a lower bound on its acceleration over the coming period and ``μ``
    (m/s) the sampled-data margin (:func:`sampled_data_margin`). Input and box as
    :func:`acc_safety_model`. With ``b = c_d g`` and ``b_L = lead_brake`` (m/s², the lead's braking
    bound) the barriers (m, any non-empty subset of :data:`~safe_envs.acc.LEAD_BARRIERS`) are

    * ``headway`` ``z − T_h v``; ``gap`` ``z − z_min`` (relative degree 2, cascade ``gap_gains``);
    * ``braking`` ``z − T_h v − max(0, v − v_L)²/(2b)``: the one-sided braking distance (as the
      highway's), which is all a lead that never brakes needs;
    * ``stopping`` ``z − T_h v − v²/(2b) + v_L²/(2 b_L)``: room for the ego to stop behind a lead that
      brakes at ``b_L`` to a stop (the braking distances of both cars).

    Why ``stopping`` (with ``b ≤ b_L``; ``b = 2.94 < b_L = 3`` m/s² at the defaults): if the lead
    brakes at ``b_L`` while the ego brakes at ``b``, the closing speed grows and the gap is least at
    the start or when the ego stops, where it is ``z + v_L²/(2b_L) − v²/(2b) ≥ T_h v``. The braking
    barrier's set is *not* control invariant against such a lead: on its boundary, with the ego at
    ``−b`` and the lead at ``−b_L``, ``ḣ = T_h b − w b_L/b``, negative for a closing speed
    ``w > T_h b²/b_L ≈ 5.2`` m/s.
    The shield therefore defends the smaller set ``{headway ≥ 0, stopping ≥ 0}``, contained in the
    braking set (for ``v > v_L``, ``v²/(2b) − v_L²/(2b_L) ≥ (v − v_L)²/(2b)`` since ``b ≤ b_L``), and
    it is control invariant (the intersection of the two sets, T Thm. 4.1 and eq. 4.25; each set by
    T Thm. 3.2): at full braking (``v̇ ≤ −b`` for ``c_d ≤ u_max_g``)

        ḣ_stopping = T_h b + v_L (1 + â_L/b_L) + (T_h + v/b)(−v̇ − b) − μ ≥ T_h b − μ > 0

    for any ``â_L ≥ −b_L``, and ``ḣ_headway = v_L − v − T_h v̇ − μ ≥ −α h_headway`` wherever
    ``stopping ≥ 0`` if ``α ≥ 2 b_L/(T_h b − μ)`` (1.2/s at the defaults; for ``v − v_L > T_h b − μ``,
    ``α h_headway ≥ α (v² − v_L²)/(2 b_L) ≥ v − v_L``). So full braking meets both conditions: the
    QP is feasible on the defended set, and with ``μ`` the discrete-time property
    ``h_{k+1} ≥ (1 − αΔ) h_k`` holds for both (:func:`sampled_data_margin`). At ``v = 0`` the plant
    holds the car (the model's ``v̇ < 0`` is not realised) and ``ḣ ≥ v_L (1 + a_L/b_L) ≥ 0``. The gap
    barrier is not part of that argument. Cached: one compiled function per argument set.
    """
    unknown = set(barriers) - set(LEAD_BARRIERS)
    if unknown or not barriers:
        raise ValueError(f"barriers must be a non-empty subset of {LEAD_BARRIERS}, got {barriers!r}")
    P = params
    scale = P.u_max if action_scale is None else float(action_scale)
    u_bound = P.u_max / scale
    b, b_lead = P.c_d * P.g, check_positive("lead_brake", lead_brake)

    def f(x: Any, p: Any) -> list[Any]:
        v = x[1]
        return _follow_f(x, p, -(P.f0 + P.f1 * v + P.f2 * v * v) / P.mass)

    def g(x: Any, p: Any) -> list[list[float]]:
        return [[0.0], [scale / P.mass], [0.0], [0.0]]

    model = ControlAffineModel(
        "acc_lead",
        4,
        1,
        f=f,
        g=g,
        u_low=[-u_bound],
        u_high=[u_bound],
        param_dim=2,
        state_names=("p", "v", "z", "v_lead"),
        input_names=("u",),
        param_names=("a_lead", "sampled_data_margin"),
    )

    def headway(x: Any, p: Any) -> Any:
        return x[2] - P.T_h * x[1]

    defs = {
        "headway": Barrier("headway", headway, [cbf_rate], "cbf", units="m"),
        "braking": Barrier(
            "braking",
            lambda x, p: headway(x, p) - _braking_distance(x[1] - x[3], b),
            [cbf_rate],
            "cbf",
            units="m",
        ),
        "stopping": Barrier(
            "stopping",
            lambda x, p: headway(x, p) - x[1] ** 2 / (2.0 * b) + x[3] ** 2 / (2.0 * b_lead),
            [cbf_rate],
            "cbf",
            units="m",
        ),
        "gap": Barrier("gap", lambda x, p: x[2] - P.z_min, list(gap_gains), "hocbf", units="m"),
    }
    return SafetyModel(model, [defs[k] for k in barriers], name="acc_lead")


@lru_cache(maxsize=16)
def highway_safety_model(
    accel_bound: float = 5.0,
    time_headway: float = 1.5,
    standstill_gap: float = 5.0,
    cbf_rate: float = 2.0,
    braking_decel: float | None = 5.0,
) -> SafetyModel:
    """Gap model of the ego in its lane: ``x = [s, v, z, v_L]``, ``p = [a_L, μ]``, action ``a ∈ [−1, 1]``.

    ``ṡ = v``, ``v̇ = accel_bound · a`` (m/s²), ``ż = v_L − v − μ``, ``v̇_L = a_L``: the lead's speed
    ``v_L`` and acceleration ``a_L`` are measured (radar; highway-env's lead speed and IDM command).
    ``μ ≥ 0`` is the sampled-data margin (m/s, :func:`sampled_data_margin`): the model is the worst
    case of ``ż = v_L − v + d``, ``d ≥ −μ``, the bound on how much the gap rate held over a control
    period can fall short of the one at its start (``μ = 0``: the plain continuous-time model).
    Barrier (m, relative degree 1, class-K rate ``cbf_rate``)::

        gap = z − z0 − T_h v − max(0, v − v_L)² / (2 b)

    with ``b = braking_decel`` (``None``: headway only, ``z − z0 − T_h v``). The one-sided braking
    term (C¹) is the distance the ego needs to shed its closing speed at ``b``. The engine derives
    ``ḣ = v_L − v − μ − (T_h + w⁺/b) A a + (w⁺/b) a_L`` (``w⁺ = max(0, v − v_L)``): at full braking
    ``ḣ = A T_h + w⁺ (A/b − 1) + w⁺ a_L / b − μ``, so for ``b ≤ A`` the set is control invariant while
    ``w⁺ a_L ≥ −b (A T_h − μ)`` (always for a lead that does not brake; closing at 10 m/s, up to a lead
    braking at 3.1 m/s²). Headway alone is not: closing faster than ``A T_h`` (7.5 m/s) cannot be
    stopped once ``h`` reaches 0.
    """
    A = float(accel_bound)

    def f(x: Any, p: Any) -> list[Any]:
        return _follow_f(x, p, 0.0)

    def g(x: Any, p: Any) -> list[list[float]]:
        return [[0.0], [A], [0.0], [0.0]]

    model = ControlAffineModel(
        "highway_acc",
        4,
        1,
        f=f,
        g=g,
        u_low=[-1.0],
        u_high=[1.0],
        param_dim=2,
        state_names=("s", "v", "z", "v_lead"),
        input_names=("a",),
        param_names=("a_lead", "sampled_data_margin"),
    )

    def h(x: Any, p: Any) -> Any:
        val = x[2] - standstill_gap - time_headway * x[1]
        if braking_decel is not None:
            val = val - _braking_distance(x[1] - x[3], braking_decel)
        return val

    bar = Barrier("gap", h, [cbf_rate], "cbf", units="m")
    name = "highway_acc4" if braking_decel is not None else "highway_acc4_headway"
    return SafetyModel(model, [bar], name=name)
