"""The shield's model of the tractor-trailer: kinematics, obstacle barriers and the state set it defends.

The control-affine model is :func:`~safe_envs.tractor_trailer.kinematics.ttr_rhs` (T eq. 4.41) read as
``ẋ = f(x) + g(x) u``. Every Lie derivative and relative degree is derived by the :mod:`shields`
engine from the one definition of ``f``, ``g`` and each ``h``, never declared.

**Obstacle barriers** (one per body and obstacle ``k``; tractor rear axle ``p1``, trailer point ``p2``
of T eq. 4.42). ``shape="squared"`` is T eq. 4.44, ``h = ‖p_i − po_k‖² − d_i²`` (m²);
``shape="distance"`` (the MSTTR env's default) is ``h = ‖p_i − po_k‖ − d_i`` (m), the same safe set. Why the
default differs from the thesis: the cascade (T eq. 4.34) of the squared form carries terms such as
``2 (p − po)·p⃛`` that grow with the distance, so 40 m from an obstacle the constraint of a turning,
accelerating vehicle can demand inputs far outside the box although the obstacle is harmless; the
distance form has derivatives bounded by speed and curvature alone (``|ḣ| ≤ |v|``) while ``c₀ h`` grows
with the distance, so far from every obstacle its row is slack. Relative degrees: MSTTR tractor 3
(inputs ``J, ω1``), trailer 2 (input ``ω2``), the decoupled structure of T §4.5.2 (Remark 4.4); the
rows are T eq. 4.45–4.46, stacked into the QP of T eq. 4.38–4.40. The distance form has its own
default cascade coefficients, ``K1_DISTANCE = (0.5, 1, 1)`` (the thesis's ``(1, 2, 2)`` reacts too late
for the distance form: at 4 m/s straight at an obstacle its QP became infeasible 7 m out) and
``K2_DISTANCE = (1, 2)`` (the trailer row sees only ``ω2``; with T's ``(4, 4)`` it was infeasible on its
own 0.8 m from the safety circle under the adversarial policy in the clutter).

**The state set** (MSTTR, ``state_set=True``; the env's default, :data:`ANY_POLICY`). T assumes the state stays in the compact
set ``X`` of T eq. 4.51 (Table 4.1); a shield that must keep *any* policy safe has to keep it there, so
the shield also defends the smaller set

    X_s = {0 ≤ v ≤ V_MAX, |a| ≤ 1, |δ1|, |δ2| ≤ 0.784, |ψ| ≤ 0.784} ⊂ X,   V_MAX = 5 m/s

with ten barriers (:func:`state_set_barriers`), each keeping one bound with the inputs of the box
``|J| ≤ 2.5, |ω1| ≤ 1.5, |ω2| ≤ 0.5`` (T eq. 4.52):

* ``accel_lo/hi = 1 ± a``, ``steer{1,2}_lo/hi = 0.784 ± δ`` — relative degree 1, linear in the state
  with a constant input row (``ȧ = J``, ``δ̇ = ω``), coefficient ``α = 4 /s``: with ``α Ts ≤ 1`` the
  condition holds exactly under the 0.2 s zero-order hold, and ``J = 0`` (``ω = 0``) always satisfies it;
* ``speed_lo = v``, ``speed_hi = V_MAX − v`` — relative degree 2 in ``J`` (``v̈ = J``), cascade
  ``(1, 2)``: the set ``{a ≤ V_MAX − v}`` / ``{a ≥ −v}`` of T eq. 4.35 is reachable with ``|J| ≤ 2.5``
  (the worst case, ``a = ±1`` on its boundary, needs ``|J| ≤ k¹ = 1``), and the ``J`` rows of the four
  speed and acceleration barriers are intervals that always intersect (``speed_lo``'s lower bound
  ``−3a − 2v`` and ``speed_hi``'s upper bound ``−3a + 2(V_MAX − v)`` differ by ``2 V_MAX``);
* ``hitch_lo/hi = 0.784 ± ψ`` — relative degree 2 in ``ω1, ω2`` (``ψ̇ = v w(ψ, δ1, δ2)`` of
  T eq. 4.41), cascade ``(2, 4)``. Its rows are feasible with the steering box except near standstill
  with the tractor accelerating hard in a tight turn (the ``a w`` term of ``ψ̈``); not proved.

Reverse driving is excluded (``v ≥ 0`` is part of ``X_s``): the scenarios and the LTV-MPC drive
forwards, and the hitch dynamics ``ψ̇ = … − v sin ψ / l2`` are stable only for ``v ≥ 0`` (reversing a
trailer jackknifes). ``V_MAX = 5 m/s`` (not T's 20 m/s) because with ``|a| ≤ 1`` and rate-limited
steering the obstacle rows are not feasible at speed: at 6–12 m/s the adversarial and max-input
policies drove the tractor into states 20–35 m from an obstacle whose rows no input could satisfy.
The courses' reference speeds are 2.5–4 m/s.

**QP weights.** With the thesis's weighting (identity in physical units, T eq. 4.38) the shield met an
obstacle by braking — the cheapest input for the tractor row ``n·e J`` — until the speed, and with it
the steering authority (``∝ v²``), was gone: the rig stopped in front of the obstacle (6 of 10
development courses reached the goal, the rest deadlocked). The MSTTR env uses ``qp_weights="steer"``
weighs the jerk 16 times more, so the shield steers around (10 of 10); ``"thesis"`` stays available.

**Sampled data (derived, proven).** The rows above are continuous-time conditions applied with a 0.2 s
zero-order hold; their constant margins ``MARGIN_*`` (the shield defends ``h ≥ c``, the env reports ``h``)
do not cover the hold for every input of the box (a search attacker drove the 0.2.0 shield 0.017 m into
an obstacle circle, every row holding). With ``sampled=True`` (in :data:`ANY_POLICY`) the model appends,
for every obstacle, speed and hitch barrier, a ``form="sampled"`` row (:class:`shields.Barrier`,
:func:`sampled_barriers`): with ``u`` held from ``x₀``, Taylor's theorem with the Lagrange remainder gives

    h(x(t)) ≥ Σ_{i<r} tⁱ/i! L_fⁱh(x₀) + tʳ/r! (L_fʳh(x₀) + L_g L_fʳ⁻¹h(x₀) u) − tʳ⁺¹/(r+1)! M(x₀),

``M(x₀) ≥ sup |h⁽ʳ⁺¹⁾|`` over every trajectory of one hold from ``x₀`` and every ``u`` in the box,
computed per state in closed form (:mod:`safe_envs.tractor_trailer.sampled_data`: the reachable box of
one hold, Leibniz and Bell-polynomial bounds on the heading and body-point derivatives). The row
enforces this bound ``≥ 0`` at the plant's sub-step times ``0.05, 0.1, 0.15, 0.2 s``. **Proven**, for
the exact model T eq. 4.41, the true state, the input held inside the box and the steering rows holding
(so the steering stops are not met inside the hold): a sampled row holding at ``x_k`` implies its barrier
``≥ 0`` at every plant sub-step of the period, ``x_{k+1}`` included. Between sub-steps the barrier can
dip by at most ``sup|ḧ| τ²/8`` (``τ = 0.05 s``). Obstacle rows use the squared distance
``(‖p − po‖² − d²)/(2d)`` (the same set; no ``1/‖p − po‖`` in its derivatives), the speed rows are
exact (``v⃛ = 0``). **Not proven**: that the rows stay feasible (measured: docs/envs/tractor_trailer.md).
The continuous-time rows stay (they look ahead, the sampled rows see one hold), and so do their
constant margins, which now affect feasibility only; a look-ahead row per tractor barrier (the same bound
0.3 s ahead, lowest tier; :func:`sampled_barriers`) keeps the one-hold rows feasible at low speed. ``speed_lo`` defends ``v ≥ 0`` (a vehicle brought
to rest converges to ``v = 0`` asymptotically), the env reports ``v + 0.02 ≥ 0``. At ``v → 0`` the
hitch rows lose their input; the QP filter treats such a vanished row (``‖A_i‖ < 1e-12``) with
``b ≥ −1e-9`` as holding (:mod:`shields.qp`), so no reverse creep is needed.

**Backup set for the trailer rows.** The trailer barrier sees only ``ω2`` at its relative degree 2;
under the ``max`` and ``adversary`` policies in the clutter it was infeasible on its own (accelerating
at ``a = 1`` towards an obstacle, ``|ω2| ≤ 0.5`` rad/s), 4.1 % and 3.6 % of the steps relaxed. With
``sampled=True`` the shield's trailer barrier is ``‖p2 − po‖ − d2 − c v²`` (``c =
TRAILER_SPEED_MARGIN``, 0.1 s²/m, tuned on development seeds): ``d²(c v²)/dt² = 2c(a² + vJ)``, so the
jerk enters its row at relative degree 2 and the QP can brake where steering cannot. Its set lies in
the trailer's safe set; the proven part above uses the true barrier and does not depend on ``c``.

**Priorities when the QP is infeasible** (:attr:`shields.Barrier.priority`, the relaxation of
:mod:`shields.relaxation`). Three tiers, kept in this order: (2) the eight rows ``speed_*``, ``accel_*``,
``steer*`` (``PRIORITY_BOX``), (1) ``hitch_lo/hi`` (``PRIORITY_HITCH``), (0) the obstacle rows. The
eight box rows are always jointly feasible (above), so the top tier costs the obstacle rows nothing
where a solution of all the rows exists: the tiers only matter where none does, and there the obstacle
rows get their least violation *inside* ``X_s``. Giving up ``X_s`` to buy obstacle clearance would be
a bad trade: the obstacle rows are feasible only in ``X_s`` (above ``V_MAX`` they were not, the
``V_MAX`` paragraph), so a state pushed out of it to spare one step's obstacle violation meets
infeasible rows on the next steps; with one tier a single infeasible obstacle or hitch row spread its
violation into ``speed_hi`` (a violated episode, docs/envs/tractor_trailer.md). The hitch rows sit
between: they are part of ``X_s`` (no jackknife) but not proved feasible, so their violation may not
spill into the box rows, nor the obstacles' into them.

**What is guaranteed.** For the continuous-time model: ``X_s`` is forward invariant whenever the QP is
feasible (T Theorem 4.1, Xiao & Belta 2019 for HOCBFs; Nguyen & Sreenath 2016 for the ECBF form), and
the state rows alone are always jointly feasible. What is **not** proved: that the obstacle and hitch
rows are feasible together with them everywhere in ``X_s`` — an input-constrained HOCBF is feasible
only where the cascade's sets ``M^j`` (T eq. 4.35) can be kept with bounded inputs (Ames et al. 2019,
§ on input constraints). When the QP is infeasible the shield relaxes the rows and says so
(``shield_status = "relaxed"``); docs/envs/tractor_trailer.md reports how often, per policy.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from typing import Any, Literal

import casadi as ca

from safe_envs.tractor_trailer.kinematics import STEERING_STOP, trailer_point, ttr_rhs, ttr_spec
from safe_envs.tractor_trailer.sampled_data import HOLD, SAMPLE_TIMES, hitch_remainder, obstacle_remainder
from shields import Barrier, ControlAffineModel, SafetyModel
from shields import symbolic as s

__all__ = [
    "ALPHA_BOX",
    "ANY_POLICY",
    "D1",
    "D2",
    "HITCH_GAINS",
    "JERK_WEIGHT",
    "K1_CASCADE",
    "K1_DISTANCE",
    "K1_SSTTR_ECBF",
    "K2_CASCADE",
    "K2_DISTANCE",
    "MARGIN_HITCH",
    "MARGIN_OBSTACLE",
    "MARGIN_SPEED",
    "PRIORITY_BOX",
    "PRIORITY_HITCH",
    "PRIORITY_LOOKAHEAD",
    "QP_WEIGHTS",
    "SHAPES",
    "SPEED_GAINS",
    "TRAILER_SPEED_MARGIN",
    "V_MAX",
    "sampled_barriers",
    "state_set_barriers",
    "ttr_safety_model",
]

D1 = 4.6  # tractor safety distance, m (T §4.6)
D2 = 3.0  # trailer safety distance, m (T §4.6)
K1_CASCADE = (1.0, 2.0, 2.0)  # tractor K1 (T §4.6), read as the coefficients of the cascade T eq. 4.34
K2_CASCADE = (4.0, 4.0)  # trailer K2 (T §4.6), same reading
K1_SSTTR_ECBF = (1.0, 2.0)  # SSTTR tractor ECBF gain vector K1' (T §4.6.1)
K1_DISTANCE = (0.5, 1.0, 1.0)  # MSTTR tractor cascade on the distance barrier (ours, module docstring)
K2_DISTANCE = (1.0, 2.0)  # MSTTR trailer cascade on the distance barrier (ours, module docstring)
SHAPES = ("squared", "distance")

V_MAX = 5.0  # speed bound the shield defends, m/s (< 20 of T Table 4.1; module docstring)
ALPHA_BOX = 4.0  # class-K coefficient of the box barriers on a, δ1, δ2, 1/s (α·Ts ≤ 1: exact under ZOH)
SPEED_GAINS = (1.0, 2.0)  # cascade coefficients of the speed barriers (T eq. 4.34), 1/s
HITCH_GAINS = (2.0, 4.0)  # cascade coefficients of the hitch-angle barriers, 1/s
MARGIN_OBSTACLE = (
    0.05  # margin of the continuous-time distance rows, m (feasibility buffer; the guarantee: *_sd rows)
)
MARGIN_SPEED = 0.02  # margin of the continuous-time speed_hi row and the report tolerance of speed_lo, m/s
MARGIN_HITCH = 0.02  # margin of the continuous-time hitch rows, rad (feasibility buffer)
TRAILER_SPEED_MARGIN = 0.1  # trailer barrier's speed term c in ‖p2 − po‖ − d2 − c v², s²/m (module docstring)
PRIORITY_BOX = 2  # relaxation tier of the speed, acceleration and steering rows (module docstring)
PRIORITY_HITCH = 1  # relaxation tier of the hitch rows; the obstacle rows have tier 0
PRIORITY_LOOKAHEAD = -1  # relaxation tier of the tractor's two-period look-ahead rows (sampled_barriers)
QP_WEIGHTS = ("thesis", "steer")
#: The options of the MSTTR env's default shield model (the any-policy shield of the module docstring).
ANY_POLICY: dict[str, Any] = {"shape": "distance", "state_set": True, "qp_weights": "steer", "sampled": True}
JERK_WEIGHT = 16.0  # "steer" QP weights: the jerk counts 16 times more than in T eq. 4.38 (physical units)


def state_set_barriers(v_max: float = V_MAX, margins: bool = True) -> list[Barrier]:
    """The ten barriers that keep the MSTTR state in ``X_s`` (module docstring).

    Order: ``speed_lo, speed_hi`` (m/s, relative degree 2 in ``J``), ``accel_lo, accel_hi`` (m/s²,
    relative degree 1), ``steer1_lo, steer1_hi, steer2_lo, steer2_hi`` (rad, relative degree 1),
    ``hitch_lo, hitch_hi`` (rad, relative degree 2 in ``ω1, ω2``). State ``[x1, y1, v, a, θ, ψ, δ1, δ2]``.

    Args:
        v_max: the speed bound, m/s.
        margins: the shield's barriers (sampled-data margins subtracted) or, ``False``, the ones the
            env reports.
    """
    stop = STEERING_STOP
    cv, cpsi, lo = (MARGIN_SPEED, MARGIN_HITCH, 0.0) if margins else (0.0, 0.0, MARGIN_SPEED)
    speed, box, hitch = list(SPEED_GAINS), [ALPHA_BOX], list(HITCH_GAINS)
    defs: list[tuple[str, Callable[[Any, Any], Any], list[float], str]] = [
        ("speed_lo", lambda x, p: x[2] + lo, speed, "m/s"),
        ("speed_hi", lambda x, p: v_max - cv - x[2], speed, "m/s"),
        ("accel_lo", lambda x, p: 1.0 + x[3], box, "m/s^2"),
        ("accel_hi", lambda x, p: 1.0 - x[3], box, "m/s^2"),
        ("steer1_lo", lambda x, p: stop + x[6], box, "rad"),
        ("steer1_hi", lambda x, p: stop - x[6], box, "rad"),
        ("steer2_lo", lambda x, p: stop + x[7], box, "rad"),
        ("steer2_hi", lambda x, p: stop - x[7], box, "rad"),
        ("hitch_lo", lambda x, p: stop - cpsi + x[5], hitch, "rad"),
        ("hitch_hi", lambda x, p: stop - cpsi - x[5], hitch, "rad"),
    ]
    return [
        Barrier(name, h, k, "hocbf", relative_degree=len(k), units=u, priority=prio)
        for (name, h, k, u), prio in zip(defs, [PRIORITY_BOX] * 8 + [PRIORITY_HITCH] * 2, strict=True)
    ]


def sampled_barriers(
    n_obstacles: int, bodies: str = "both", d1: float = D1, d2: float = D2, margins: bool = True
) -> list[Barrier]:
    """The derived sampled-data rows of the MSTTR model (``form="sampled"``, module docstring).

    Order: ``tractor_o{k}_sd`` (``(‖p1 − po_k‖² − d1²) / (2 d1)``, m, relative degree 3; the squared
    distance scaled to metres at the circle), ``trailer_o{k}_sd`` (``(‖p2 − po_k‖² − d2²) / (2 d2)``,
    relative degree 2; ``bodies="both"``), ``tractor_o{k}_sd2`` (look-ahead, below), ``speed_lo_sd`` (``v``),
    ``speed_hi_sd`` (``V_MAX − v``), ``hitch_lo_sd``, ``hitch_hi_sd`` (``0.784 ± ψ``). Each enforces the
    Taylor lower bound of its barrier at the plant's sub-step times
    :data:`~safe_envs.tractor_trailer.sampled_data.SAMPLE_TIMES` with the remainder bound of
    :mod:`safe_envs.tractor_trailer.sampled_data` (the speed rows are exact, ``v⃛ = 0``). Priorities:
    those of the barrier each row protects. ``margins=False`` (the env's report model): the same barriers,
    ``speed_lo_sd`` reported as ``v + 0.02`` like ``speed_lo``; the rows are the shield's only. ``tractor_o{k}_sd2`` is the same bound at ``t = 0.3 s``, as if
    the input were held for 1.5 periods (remainder over that longer hold), in the tier
    ``PRIORITY_LOOKAHEAD = −1`` below the obstacles': a look-ahead that keeps the one-hold rows feasible
    at the next step (with the one-hold rows alone a search attacker reached states at 0.3–0.6 m/s from
    which no input kept the tractor's row), not part of the guarantee.
    """
    stop = STEERING_STOP
    lo = 0.0 if margins else MARGIN_SPEED  # the env reports speed_lo_sd with speed_lo's tolerance

    def squared(point: Callable[[Any], tuple[Any, Any]], k: int, d: float) -> Callable[[Any, Any], Any]:
        def h(x: Any, p: Any) -> Any:
            px, py = point(x)
            return ((px - p[2 * k]) ** 2 + (py - p[2 * k + 1]) ** 2 - d * d) / (2 * d)

        return h

    def remainder(
        point: Callable[[Any], tuple[Any, Any]], k: int, body: str, d: float, hold: float = HOLD
    ) -> Callable[[Any, Any], Any]:
        def m(x: Any, p: Any) -> Any:
            px, py = point(x)
            q = s.sqrt((px - p[2 * k]) ** 2 + (py - p[2 * k + 1]) ** 2)
            return obstacle_remainder(x, q, body, s, hold) / (2 * d)

        return m

    def tractor(x: Any) -> tuple[Any, Any]:
        return x[0], x[1]

    def trailer(x: Any) -> tuple[Any, Any]:
        return trailer_point(x, "multi", s)

    times = list(SAMPLE_TIMES)
    bodies_list = [("tractor", tractor, d1)] + ([("trailer", trailer, d2)] if bodies == "both" else [])
    bars = [
        Barrier(
            f"{body}_o{k}_sd",
            squared(pt, k, d),
            times,
            "sampled",
            units="m",
            remainder=remainder(pt, k, body, d),
        )
        for body, pt, d in bodies_list
        for k in range(n_obstacles)
    ]
    # look-ahead rows (tractor): the same bound with the input held for two periods, at 0.3 and 0.4 s, in a
    # tier below the obstacles' (dropped first when infeasible); not part of the guarantee (module docstring)
    ahead = [HOLD * 1.5]
    bars += [
        Barrier(
            f"tractor_o{k}_sd2",
            squared(tractor, k, d1),
            ahead,
            "sampled",
            units="m",
            priority=PRIORITY_LOOKAHEAD,
            remainder=remainder(tractor, k, "tractor", d1, 1.5 * HOLD),
        )
        for k in range(n_obstacles)
    ]
    psi_m: Callable[[Any, Any], Any] = lambda x, p: hitch_remainder(x, s)  # noqa: E731
    bars += [
        Barrier("speed_lo_sd", lambda x, p: x[2] + lo, times, "sampled", units="m/s", priority=PRIORITY_BOX),
        Barrier(
            "speed_hi_sd", lambda x, p: V_MAX - x[2], times, "sampled", units="m/s", priority=PRIORITY_BOX
        ),
        Barrier(
            "hitch_lo_sd",
            lambda x, p: stop + x[5],
            times,
            "sampled",
            units="rad",
            priority=PRIORITY_HITCH,
            remainder=psi_m,
        ),
        Barrier(
            "hitch_hi_sd",
            lambda x, p: stop - x[5],
            times,
            "sampled",
            units="rad",
            priority=PRIORITY_HITCH,
            remainder=psi_m,
        ),
    ]
    return bars


def _weights(qp_weights: str, scale: list[float], normalized: bool) -> list[float] | None:
    """Diagonal QP weights in the model's input units (``None``: identity), module docstring."""
    physical = [JERK_WEIGHT, 1.0, 1.0] if qp_weights == "steer" else [1.0] * len(scale)
    if normalized:
        return [w * v * v for w, v in zip(physical, scale, strict=True)]
    return None if qp_weights == "thesis" else physical


@lru_cache(maxsize=32)
def ttr_safety_model(
    steering: str = "multi",
    n_obstacles: int = 2,
    bodies: str = "both",
    form: str = "hocbf",
    tractor_gains: tuple[float, ...] | None = None,
    trailer_gains: tuple[float, ...] | None = None,
    d1: float = D1,
    d2: float = D2,
    normalized: bool = False,
    shape: str | None = None,
    state_set: bool | None = None,
    margins: bool = True,
    qp_weights: str | None = None,
    sampled: bool = False,
) -> SafetyModel:
    """The shield's :class:`~shields.SafetyModel` for the tractor-trailer (T eq. 4.41, 4.44–4.46).

    Barriers, in this order: ``tractor_o{k}`` for ``k = 0 … K−1`` and, if ``bodies == "both"``,
    ``trailer_o{k}``; then, with ``state_set``, the ten barriers of :func:`state_set_barriers`.
    Relative degree (derived, not declared): MSTTR tractor 3 (inputs ``J, ω1``), trailer 2 (input
    ``ω2``); SSTTR tractor 2 and trailer 2 (input ``a``). ``form`` applies to both bodies:
    ``"hocbf"`` reads the gains as cascade coefficients (T eq. 4.34; T's ``K1 = [1, 2, 2]`` read as an
    ECBF gain vector would give complex poles, see docs/envs/tractor_trailer.md), ``"ecbf"`` as gain
    vectors on ``[h, ḣ, …]`` (T eq. 4.45–4.46 as written).

    Args:
        steering: one of :data:`~safe_envs.tractor_trailer.kinematics.STEERING_MODES`.
        n_obstacles: number of obstacles ``K`` (≥ 1); parameters ``p = [xo_0, yo_0, …]`` (m).
        bodies: ``"both"`` (tractor and trailer barriers) or ``"tractor"``.
        form: ``"hocbf"`` or ``"ecbf"``.
        tractor_gains, trailer_gains: class-K gains (1/s), one per derivative order; ``None``: the
            default of the shape (distance: ``K1_DISTANCE``, ``K2_DISTANCE``; squared: ``K1_CASCADE``
            (multi) or ``K1_SSTTR_ECBF`` (single), ``K2_CASCADE``).
        d1, d2: safety distances of tractor and trailer, m.
        normalized: the input is the env's normalised action ``u / u_max`` in ``[-1, 1]`` (``g`` scaled
            by ``u_max``), and the model suggests the QP weights ``diag(u_max²)``, i.e. the thesis's
            identity weight in physical units (T eq. 4.38).
        shape: obstacle barrier ``"distance"`` (``‖p − po‖ − d``, m) or ``"squared"`` (T eq. 4.44,
            m²); ``None``: squared.
        state_set: add the state-set barriers (multi only); ``None``: off.
        margins: the shield's barriers, with the sampled-data margins ``MARGIN_*`` (distance shape
            and state set only); ``False``: the same barriers without them, which the env reports.
        qp_weights: the QP weights the model suggests (``CBFShield(weights=None)`` uses them):
            ``"thesis"`` — identity in physical units (T eq. 4.38); ``"steer"`` — the jerk weighted
            ``JERK_WEIGHT = 16`` times more (MSTTR only), so the shield steers around an obstacle
            rather than braking in front of it; ``None``: thesis.
        sampled: append the derived sampled-data rows (:func:`sampled_barriers`; distance shape,
            state set and ``margins=True`` only): ``tractor_o{k}_sd``, ``trailer_o{k}_sd``,
            ``speed_lo_sd, speed_hi_sd, hitch_lo_sd, hitch_hi_sd``, each holding at the sample ⇒ its
            barrier ``≥ 0`` at every plant sub-step of the hold (module docstring), and
            ``tractor_o{k}_sd2`` (look-ahead). The report model (``margins=False``) has them too (the
            true values of the same barriers), so ``info["h"]`` has ``5K + 14`` entries in this order.

    The defaults are the thesis's model (T eq. 4.44–4.46 and 4.38); the MSTTR env's shield is
    ``ttr_safety_model("multi", K, normalized=True, **ANY_POLICY)``.

    Cached: one compiled function per argument set.
    """
    spec = ttr_spec(steering)
    if not isinstance(n_obstacles, int) or n_obstacles < 1:
        raise ValueError(f"n_obstacles must be a positive int, got {n_obstacles!r}")
    if bodies not in ("both", "tractor"):
        raise ValueError(f"bodies must be 'both' or 'tractor', got {bodies!r}")
    if form not in ("hocbf", "ecbf"):
        raise ValueError(f"form must be 'hocbf' or 'ecbf', got {form!r}")
    multi = steering == "multi"
    shape = shape if shape is not None else "squared"
    if shape not in SHAPES:
        raise ValueError(f"shape must be one of {SHAPES} or None, got {shape!r}")
    state_set = False if state_set is None else state_set
    qp_weights = qp_weights if qp_weights is not None else "thesis"
    if qp_weights not in QP_WEIGHTS or (qp_weights == "steer" and not multi):
        raise ValueError(
            f"qp_weights must be one of {QP_WEIGHTS} ('steer' only for multi) or None, got {qp_weights!r}"
        )
    if tractor_gains is None:
        tractor_gains = K1_DISTANCE if shape == "distance" else (K1_CASCADE if multi else K1_SSTTR_ECBF)
    if trailer_gains is None:
        trailer_gains = K2_DISTANCE if shape == "distance" else K2_CASCADE
    if not isinstance(state_set, bool) or (state_set and not multi):
        raise ValueError(f"state_set must be a bool (True only with steering='multi'), got {state_set!r}")
    kind: Literal["hocbf", "ecbf"] = "hocbf" if form == "hocbf" else "ecbf"
    n, m = spec.n, spec.m
    scale = list(spec.u_max)
    bound = [1.0] * m if normalized else scale

    def f(x: Any, p: Any) -> list[Any]:
        return ttr_rhs(x, [0.0] * m, steering, s)

    def g(x: Any, p: Any) -> Any:  # the model is affine in u: g = ∂F/∂u, free of u
        # scale inside the rhs (not ``G @ diag(scale)`` after): equal entries then stay one expression,
        # so the SSTTR trailer barrier's first derivative cancels symbolically (relative degree 2)
        u = ca.SX.sym("u", m)
        us = u * ca.DM(scale) if normalized else u
        G = ca.jacobian(ca.vertcat(*ttr_rhs(x, us, steering, s)), u)
        return ca.substitute(G, u, ca.SX.zeros(m))

    model = ControlAffineModel(
        f"ttr_{steering}",
        n,
        m,
        f=f,
        g=g,
        u_low=[-b for b in bound],
        u_high=bound,
        param_dim=2 * n_obstacles,
        state_names=spec.state_names,
        input_names=spec.input_names,
        param_names=tuple(f"{c}o_{k}" for k in range(n_obstacles) for c in "xy"),
        # the thesis QP (T eq. 4.38) weighs inputs equally in physical units: with normalised actions
        # u = s·a that is W = diag(s²) in action units; "steer" weighs the jerk JERK_WEIGHT times more
        input_weights=_weights(qp_weights, scale, normalized),
    )

    c_obs = MARGIN_OBSTACLE if margins else 0.0

    c_speed = TRAILER_SPEED_MARGIN if (margins and sampled and multi) else 0.0

    def position_barrier(
        point: Callable[[Any], tuple[Any, Any]], k: int, d: float, speed: float = 0.0
    ) -> Callable[[Any, Any], Any]:
        def h(x: Any, p: Any) -> Any:
            px, py = point(x)
            sq = (px - p[2 * k]) ** 2 + (py - p[2 * k + 1]) ** 2
            if shape == "squared":
                return sq - d**2
            return s.sqrt(sq) - (d + c_obs) - (speed * x[2] * x[2] if speed else 0.0)

        return h

    def tractor(x: Any) -> tuple[Any, Any]:
        return x[0], x[1]

    def trailer(x: Any) -> tuple[Any, Any]:
        return trailer_point(x, steering, s)

    units = "m^2" if shape == "squared" else "m"
    bars = [
        Barrier(f"tractor_o{k}", position_barrier(tractor, k, d1), list(tractor_gains), kind, units=units)
        for k in range(n_obstacles)
    ]
    if bodies == "both":
        bars += [
            Barrier(
                f"trailer_o{k}",
                position_barrier(trailer, k, d2, c_speed),
                list(trailer_gains),
                kind,
                units=units,
            )
            for k in range(n_obstacles)
        ]
    if state_set:
        bars += state_set_barriers(margins=margins)
    if not isinstance(sampled, bool) or (sampled and not (state_set and shape == "distance")):
        raise ValueError(
            f"sampled must be a bool (True only with state_set=True and shape='distance'), got {sampled!r}"
        )
    if sampled:
        bars += sampled_barriers(n_obstacles, bodies, d1, d2, margins)
    tag = f"ttr_{steering}_{bodies}_{form}_n{n_obstacles}" + ("_norm" if normalized else "")
    if multi:
        tag += f"_{shape[:4]}" + ("_x" if state_set else "") + ("" if margins else "_true")
        tag += "_sd" if sampled else ""
    return SafetyModel(model, bars, name=tag)
