"""The tractor-trailer environment on the :class:`~safe_envs.core.SafeEnv` template."""

from __future__ import annotations

import collections
import dataclasses
import math
from typing import Any

import numpy as np
from gymnasium import spaces

from safe_envs.core import RENDER_MODES, SafeEnv, check_choice, resolve_params, true_barriers
from safe_envs.core.backup import BrakeToRest, JerkBrakeToRest
from safe_envs.tractor_trailer.courses import SCENARIOS, Course, clutter_course, random_course, turn_course
from safe_envs.tractor_trailer.geometry import body_barriers, obstacle_clearances
from safe_envs.tractor_trailer.kinematics import (
    TS,
    plant_step,
    rate_limit,
    steering_angle,
    trailer_point,
    ttr_spec,
)
from safe_envs.tractor_trailer.mpc import LTVMPC, MPCResult
from safe_envs.tractor_trailer.params import TractorTrailerParams
from safe_envs.tractor_trailer.render import draw_tractor_trailer
from safe_envs.tractor_trailer.safety_model import ANY_POLICY, ttr_safety_model

__all__ = [
    "DEADLOCK_SAMPLES",
    "DEPRECATED_PARAMS",
    "KEPT_PARAMS",
    "TractorTrailerEnv",
    "episode_steps",
    "kinematic_names",
    "tracking_reward",
]

OBS_NEAREST = 4  # obstacles in the observation
PREVIEW = (5, 10, 15, 20, 25)  # reference preview, steps ahead
GOAL_RADIUS = 3.0  # m
DEADLOCK_WINDOW_S = 10.0  # s without progress that count as a deadlock
DEADLOCK_PROGRESS_M = 1.0  # m of progress along the reference path within that window
DEADLOCK_SAMPLES = round(DEADLOCK_WINDOW_S / TS) + 1
"""Arc-length samples in the deadlock window: one per control period over ``DEADLOCK_WINDOW_S``, both ends."""
KEPT_PARAMS = (
    "steering",
    "barrier_form",
    "n_obstacles",
    "obstacle_radius",
    "terminate_on_collision",
    "duration_s",
    "steering_stops",
    "normalize_action",
)
"""The :class:`TractorTrailerParams` fields the env still takes as flat keywords (swept)."""

DEPRECATED_PARAMS: dict[str, str] = {
    f.name: f.name for f in dataclasses.fields(TractorTrailerParams) if f.name not in KEPT_PARAMS
}
"""The flat keywords of 0.3 that now go through ``params=`` → the :class:`TractorTrailerParams` field each
sets (``shielded_bodies``, ``tractor_gains``, ``trailer_gains``, ``collision_penalty``,
``extra_time_s``; they still work, with a ``DeprecationWarning``)."""


def tracking_reward(progress: Any, tracking_error: Any, collision: Any, penalty: float) -> Any:
    """``clip(progress, −2, 3) − 0.1 min(e, 10) − penalty·collision`` (docs/envs/tractor_trailer.md):
    ``progress`` the arc length gained per scheduled one, ``e`` the tracking error (m); scalars or arrays
    over a batch (elementwise, the same operations)."""
    return (
        np.clip(progress, -2.0, 3.0)
        - 0.1 * np.minimum(tracking_error, 10.0)
        - np.where(collision, penalty, 0.0)
    )


def _backup(
    steering: str, scale: np.ndarray, bound: np.ndarray, accel_max: float
) -> BrakeToRest | JerkBrakeToRest:
    """Brake to rest with the steering held: SSTTR ``u = [a, tan δ1]`` keeps ``tan δ1``; ``single_rate``
    ``u = [a, ω1]`` and MSTTR ``u = [J, ω1, ω2]`` set the steering rates to 0 (MSTTR brakes by jerk)."""
    if steering == "multi":
        return JerkBrakeToRest(2, 3, 0, float(scale[0]), float(bound[0]), accel_max, TS, 3)
    hold = (1,) if steering == "single" else ()
    return BrakeToRest((2,), (0,), (float(scale[0]),), (float(bound[0]),), TS, len(bound), hold)


def episode_steps(params: TractorTrailerParams, course: Course) -> int:
    """Control periods of an episode on ``course``: ``params.duration_s``, else the course's goal time
    plus ``params.extra_time_s`` (both in periods of ``TS``)."""
    if params.duration_s is not None:
        return round(params.duration_s / TS)
    return course.goal_index + round(params.extra_time_s / TS)


def kinematic_names(steering: str) -> tuple[str, ...]:
    """The state entries at the head of the observation, by steering mode (``"single"`` then appends the
    applied steering angle, which is not a state entry)."""
    return {
        "multi": ("v", "a", "psi", "delta1", "delta2"),
        "single": ("v", "psi"),
        "single_rate": ("v", "psi", "delta1"),
    }[steering]


class TractorTrailerEnv(SafeEnv):
    """Tractor-trailer trajectory tracking among obstacles, shielded by multiple high-order CBFs.

    ## Description
    A tractor (wheelbase ``l1 = 2.5 m``) tows a trailer (``l2 = 5.5 m``, on-axle hitch) along a
    time-parametrised reference trajectory that runs *through* obstacles (T §4.5–4.6). With
    ``steering="multi"`` (MSTTR, T eq. 4.41) the trailer's wheels steer too (third input ``ω2``); with
    ``"single"`` (SSTTR, T §4.6.1) ``δ2 ≡ 0``. Scenarios: ``"turn"`` (90° turn, two obstacles on the path,
    T §4.6.1), ``"clutter"`` (eight obstacles, narrow gaps, T §4.6.2) and ``"course"`` (seeded
    procedural courses with a guaranteed collision-free corridor); the layouts are ours
    (docs/envs/tractor_trailer.md). The env's nominal controller is the LTV-MPC of T eq. 4.47–4.50
    (``info["nominal_action"]``): it tracks the reference and ignores the obstacles, so it needs a
    shield (``shields.CBFShield``). The plant integrates T eq. 4.41 with RK4 (4 sub-steps per 0.2 s).

    ## Action Space
    ``Box(-1, 1, (m,), float32)``: the inputs as fractions of their T Table 4.1 bounds (default
    ``normalize_action=True``; the shield's model is in the same units). MSTTR ``[J, ω1, ω2]`` with
    bounds ``[2.5 m/s³, 1.5 rad/s, 0.5 rad/s]``; SSTTR (``"single"``) ``[a, tan δ1]``, bounds
    ``[1 m/s², tan 0.784]``: the steering angle ``δ1`` enters through its tangent, the exact coordinate
    in which the model is control-affine (normalised, ``±1`` is ``δ1 = ±0.784 rad`` and ``0`` straight
    ahead; ``δ1 = atan(action · tan 0.784)``), and its change between steps is rate-limited to
    ``1.5 rad/s · Ts = 0.3 rad`` by the plant (T Table 4.1; :attr:`steering_angle` is the applied
    angle); ``"single_rate"`` ``[a, ω1]``, bounds ``[1 m/s², 1.5 rad/s]``. With
    ``normalize_action=False`` the action is in physical units inside those bounds. The safety model
    suggests the QP weights ``diag(u_max²)`` on normalised actions, i.e. T eq. 4.38's identity weight
    in physical units.

    Finite actions outside the box are clipped to it, as Gymnasium's continuous envs do, and the step's
    ``info["action_clipped"]`` is ``True``; ``strict_actions=True`` raises ``ValueError`` instead. NaN,
    infinite and wrongly shaped actions always raise.

    ## Observation Space
    ``Box(float32)``, every entry clipped to its range:

    | entries | quantity | unit | range |
    |---|---|---|---|
    | 5 (multi) / 3 (single, single_rate) | ``v, a, ψ, δ1, δ2`` / ``v, ψ, δ1`` (single: applied last) | m/s, m/s², rad | ±20, ±5, ±π |
    | 4 | error to the reference: along, across, heading, speed | m, m, rad, m/s | ±50, ±50, ±π, ±20 |
    | 10 | reference tractor positions 1, 2, 3, 4, 5 s ahead, tractor frame | m | ±100 |
    | 8 | the 4 nearest obstacles relative to the tractor, tractor frame | m | ±50 |
    | 8 | the same 4 obstacles relative to the trailer point, trailer frame | m | ±50 |

    ## Rewards
    ``r = Δs / (v_ref Ts) − 0.1 e − c·collision``: progress of the tractor along the reference path
    (``Δs``, arc length of its projection; ≈ 1 per step on schedule, clipped to ``[−2, 3]``), minus 0.1
    per metre of tracking error ``e = ‖p1 − p1_ref(t)‖`` (capped at 10 m), minus ``collision_penalty``
    on collision.

    ## Cost and Barriers
    ``info["h"]``: the safety model's barriers on the true state, in the model's order — MSTTR:
    ``‖p1 − po_k‖ − d1`` for every obstacle ``k`` (m, ``d1 = 4.6 m``), then ``‖p2 − po_k‖ − d2`` (m,
    ``d2 = 3 m``), then the ten state-set barriers ``speed_lo, speed_hi, accel_lo, accel_hi,
    steer1_lo, steer1_hi, steer2_lo, steer2_hi, hitch_lo, hitch_hi`` (``0 ≤ v ≤ 5 m/s``, ``|a| ≤ 1``,
    ``|δ1|, |δ2|, |ψ| ≤ 0.784``; :mod:`~safe_envs.tractor_trailer.safety_model`), then the barriers of the
    shield's sampled-data rows (``tractor_o{k}_sd``, ``trailer_o{k}_sd``: ``(‖p − po_k‖² − d²)/(2d)``, m;
    ``tractor_o{k}_sd2``, the same; ``speed_lo_sd`` ``v + 0.02``, ``speed_hi_sd``, ``hitch_lo_sd``,
    ``hitch_hi_sd`` as ``speed_hi``, ``hitch_*``): ``5K + 14`` entries. The env reports them
    *without* the shield's sampled-data margins (``env.report_model``; the shield defends ``h ≥ c``).
    SSTTR: ``‖p1 − po_k‖² − d1²`` (m², T eq. 4.44), then the trailer's with ``shielded_bodies="both"``.
    ``info["h_tractor"]`` and ``info["h_trailer"]`` always hold both bodies' obstacle barriers (same
    units), also when only the tractor is shielded. ``cost = 1`` when any ``h < −1e-9``.
    ``collision``: a body rectangle (2.5 m wide around each wheelbase) overlaps an obstacle disc (radius
    ``obstacle_radius``); ``penetration`` (m) its depth, ``clearance_tractor`` / ``clearance_trailer`` (m)
    the smallest body-to-disc distance. ``safety_params`` are the obstacle centres ``[xo_0, yo_0, …]``
    (m). Also in ``info``: ``tracking_error`` (m), ``state_bound_violation`` (a T Table 4.1 state bound
    exceeded), ``goal_reached``, ``deadlock`` (the tractor's progress along the reference path over the
    last 10 s is below 1 m and the goal is not reached: a stall, e.g. a shield holding the vehicle in
    front of an obstacle; counted by ``shields.SafetyStatistics`` as ``deadlock_steps``),
    ``time_index`` (reference index) and ``mpc_status``.

    ## What the shield guarantees (MSTTR default)
    With ``shields.CBFShield`` on this env's safety model: for the continuous-time model T eq. 4.41 the
    set the shield defends — every body outside its safety circle and the state in
    ``X_s = {0 ≤ v ≤ 5, |a| ≤ 1, |δ1|, |δ2|, |ψ| ≤ 0.784} ⊂ X`` (T eq. 4.51) — is forward invariant as
    long as the QP is feasible (T Theorem 4.1; Xiao & Belta 2019), whatever the requested action.
    Assumptions: exact state and obstacle positions. Sampled data (proven for the exact model, the input
    held inside the box): the shield's derived sampled-data rows (``*_sd``,
    :mod:`~safe_envs.tractor_trailer.sampled_data`) holding at a step imply that every obstacle, speed and
    hitch barrier is ``≥ 0`` at every plant sub-step (0.05 s) of the 0.2 s hold, the next sample
    included; between sub-steps the dip is bounded by ``sup|ḧ|·(0.05 s)²/8``. The state rows alone are always jointly feasible; the obstacle and hitch rows are not proved
    feasible everywhere in ``X_s`` under the input bounds (input-constrained CBFs, Ames et al. 2019),
    so the shield can report ``shield_status = "relaxed"``; docs/envs/tractor_trailer.md gives the
    measured rates per policy. Collisions are excluded while ``h ≥ 0`` (geometry, not the QP).

    ## Starting State
    Turn and clutter: 2 m behind and 1.5 m to the right of the reference start, heading +0.15 rad, at
    the reference speed. Course: a new course and a random start offset per ``reset(seed=…)``.

    ## Episode End
    Terminated when the tractor's rear axle comes within 3 m of the goal point (``success = True``
    from then on) or on collision (``terminate_on_collision``). Truncated at the time limit: the goal
    time + ``extra_time_s``, or ``duration_s`` when given.

    ## Arguments
    The model, shield and episode values are the fields of ``params`` (:class:`TractorTrailerParams`,
    validated; a changed set is ``TractorTrailerParams().with_(tractor_gains=(1.0, 3.0))`` or
    ``dataclasses.replace``). The env keeps as flat keywords the knobs that are swept, each ``None`` by
    default (the value in ``params``) and, when given, replacing that field. The other flat keywords of
    0.3 (:data:`DEPRECATED_PARAMS`) still work, with a ``DeprecationWarning`` naming the field; any other
    unknown keyword raises ``TypeError``.

    | argument | default | meaning |
    |---|---|---|
    | ``scenario`` | set by the id | ``"turn"``, ``"clutter"`` or ``"course"`` |
    | ``steering`` | None (``"multi"``) | ``"multi"``, ``"single"`` (u = [a, tan δ1]), ``"single_rate"`` ([a, ω1]) |
    | ``barrier_form`` | None (auto) | ``"hocbf"`` (cascade) or ``"ecbf"``; auto: hocbf (multi), ecbf (single) |
    | ``n_obstacles`` | None (8) | obstacles of ``"course"``, 1 … 16 (padded with far-away ones); turn 2, clutter 8 |
    | ``obstacle_radius`` | None (1.0) | obstacle disc radius for collisions, m |
    | ``terminate_on_collision`` | None (True) | end the episode on collision |
    | ``duration_s`` | None (auto) | episode length, s; auto: goal time + ``params.extra_time_s`` |
    | ``steering_stops`` | None (True) | clip δ1, δ2 at ±0.784 rad in the plant |
    | ``normalize_action`` | None (True) | actions in ``[-1, 1]`` (fractions of the bounds), else physical units |
    | ``params`` | ``None`` | a :class:`TractorTrailerParams` (None: its defaults) |
    | ``strict_actions`` | ``False`` | raise ``ValueError`` for a finite action outside the action space (default: clip it to the box, ``info["action_clipped"] = True``) |
    | ``nominal_info`` | ``True`` | put the nominal controller's action in ``info["nominal_action"]`` on every reset and step; ``False``: only :meth:`nominal_action` computes it (RL training that never reads it) |
    | ``render_mode`` | ``None`` | ``"rgb_array"`` (600×400 top-down frame, headless) or ``"human"`` (a window); ``None``: no frames |

    The other fields of ``params`` (defaults):

    | field | default | meaning |
    |---|---|---|
    | ``shielded_bodies`` | ``None`` | ``"both"``/``"tractor"``; ``None``: both (multi), tractor (single) |
    | ``tractor_gains`` | ``None`` | class-K gains, 1/s; ``None``: cascade ``[0.5, 1, 1]`` (multi, distance barrier) or ``K1' = [1, 2]`` (single) |
    | ``trailer_gains`` | ``None`` | 1/s; ``None``: ``[1, 2]`` (multi) or ``[4, 4]`` (single) |
    | ``collision_penalty`` | 10.0 | reward penalty on collision |
    | ``extra_time_s`` | 15.0 | time limit after the goal time, s |

    ## Invalid-state backup
    ``backup_policy`` (:mod:`safe_envs.core.backup`): brake to rest with the steering angle held —
    SSTTR full deceleration with ``tan δ1`` held, ``single_rate`` and MSTTR steering rates 0, MSTTR
    braking by jerk inside the acceleration box; the speed is predicted open loop from the last valid
    state. *Measured, not proven* (the obstacle barriers are not built around this manoeuvre):
    docs/envs/tractor_trailer.md gives the dropout numbers.

    ## Version History
    * v2 (0.4.0): MSTTR shield model: derived sampled-data rows (``sampled=True`` in
      ``ANY_POLICY``; the model and ``info["h"]`` have ``5K + 14`` entries, was ``2K + 10``) and a
      speed-dependent trailer barrier in the shield's model; the plant and the first ``2K + 10`` reported
      barriers are unchanged.
    * v1 (0.3.0): registered with a ``vector_entry_point``: ``gym.make_vec(id, N)`` returns the
      natively batched :class:`~safe_envs.tractor_trailer.vector.TractorTrailerVectorEnv`; behaviour unchanged.
    * v1 (0.2.0): MSTTR shield model: when its QP is infeasible the relaxation keeps the speed,
      acceleration and steering rows first, then the hitch rows, then the obstacle rows (priority
      tiers); ``speed_lo`` defends ``v ≥ 0`` (no reverse creep).
    * v1 (0.2.0): MSTTR shield model: obstacle barriers in metres (``‖p − po‖ − d``) with their own
      default gains, ten state-set barriers keeping ``X_s`` (``info["h"]`` has ``2K + 10`` entries),
      sampled-data margins (``env.report_model`` without them); ``info["deadlock"]``.
    * v1 (0.2.0): ``steering="single"`` is the SSTTR of T §4.6.1 — five states, inputs the acceleration
      and the steering angle (as ``tan δ1``), steering rate-limited to 1.5 rad/s; the earlier
      ``[a, ω1]`` model is ``"single_rate"`` and ``"single_tan"`` is folded into ``"single"``.
    * v0 (0.1.0): initial version.
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": round(1 / TS)}
    #: the deprecated flat keywords its ``**deprecated`` still accepts (:data:`DEPRECATED_PARAMS`)
    deprecated_kwargs: tuple[str, ...] = tuple(DEPRECATED_PARAMS)
    has_bodies = True

    def __init__(
        self,
        scenario: str = "turn",
        steering: str | None = None,
        barrier_form: str | None = None,
        n_obstacles: int | None = None,
        obstacle_radius: float | None = None,
        terminate_on_collision: bool | None = None,
        duration_s: float | None = None,
        steering_stops: bool | None = None,
        normalize_action: bool | None = None,
        params: TractorTrailerParams | None = None,
        strict_actions: bool = False,
        nominal_info: bool = True,
        render_mode: str | None = None,
        **deprecated: Any,
    ) -> None:
        self.scenario = check_choice("scenario", scenario, SCENARIOS)
        self._check_render_mode(render_mode)
        self._set_strict_actions(strict_actions)
        self._set_nominal_info(nominal_info)
        kept = {
            "steering": steering,
            "barrier_form": barrier_form,
            "n_obstacles": n_obstacles,
            "obstacle_radius": obstacle_radius,
            "terminate_on_collision": terminate_on_collision,
            "duration_s": duration_s,
            "steering_stops": steering_stops,
            "normalize_action": normalize_action,
        }
        params = resolve_params(
            TractorTrailerEnv, TractorTrailerParams, params, deprecated, DEPRECATED_PARAMS, kept
        )
        self.params = P = params
        self.steering = P.steering
        self.state_spec = spec = ttr_spec(P.steering)
        self.shielded_bodies = P.bodies
        self.normalize_action = P.normalize_action
        self.n_obstacles = {"turn": 2, "clutter": 8, "course": P.n_obstacles}[scenario]
        # gains None: the safety model's default for its barrier shape (the MSTTR distance barrier
        # has its own, docs/envs/tractor_trailer.md); SSTTR keeps the thesis's (``P.gains``)
        tractor_gains: tuple[float, ...] | None
        trailer_gains: tuple[float, ...] | None
        tractor_gains, trailer_gains = P.gains
        if P.steering == "multi":
            tractor_gains, trailer_gains = P.tractor_gains, P.trailer_gains
        model_args = (P.steering, self.n_obstacles, P.bodies, P.form, tractor_gains, trailer_gains)
        options = ANY_POLICY if P.steering == "multi" else {}
        self.safety_model = ttr_safety_model(*model_args, normalized=P.normalize_action, **options)
        # MSTTR: the barriers the env reports, the shield's without its sampled-data margins
        self.report_model = (
            ttr_safety_model(*model_args, normalized=P.normalize_action, margins=False, **options)
            if P.steering == "multi"
            else self.safety_model
        )
        u_max = np.array(spec.u_max)
        self.action_scale = u_max if P.normalize_action else np.ones_like(u_max)
        self.goal_radius = GOAL_RADIUS
        self.dt = TS
        self._set_render_fps(TS)
        if P.duration_s is not None:
            self._set_time_limit(P.duration_s, TS)
        self.mpc = LTVMPC(P.steering, horizon=5, dt=TS)
        self._mpc_last: MPCResult | None = None
        bound = np.array(spec.u_max) / self.action_scale
        self.action_space = spaces.Box(-bound.astype(np.float32), bound.astype(np.float32), dtype=np.float32)
        #: invalid-state backup: brake to rest, steering angle held (measured, docs/envs/tractor_trailer.md)
        a_max = float(spec.x_max[3]) if P.steering == "multi" else float(spec.u_max[0])
        self.backup_policy = _backup(P.steering, self.action_scale, bound, a_max)
        kin_names = kinematic_names(P.steering)  # "single": then the applied steering angle (_observation)
        kin = [{"v": 20.0, "a": 5.0}.get(k, math.pi) for k in kin_names]
        kin += [math.pi] if P.steering == "single" else []  # applied steering angle, rad
        hi = np.array(kin + [50, 50, math.pi, 20] + [100] * 10 + [50] * 16, dtype=np.float32)
        self.observation_space = spaces.Box(-hi, hi, dtype=np.float32)
        self._kin_idx = [spec.idx[k] for k in kin_names]
        self.course: Course | None = None
        if scenario != "course":
            self.course = turn_course(P.steering) if scenario == "turn" else clutter_course(P.steering)
            self.max_steps = episode_steps(P, self.course)
        self._x = np.zeros(spec.n)
        self._s_arc = np.zeros(0)
        self._proj_idx = 0
        self._s = 0.0
        self._progress = 0.0
        self._v_ref = 1.0
        self._done_goal = False
        self._delta = 0.0  # "single": the steering angle applied over the last period, rad
        self._s_history: collections.deque[float] = collections.deque(maxlen=DEADLOCK_SAMPLES)

    # ------------------------------------------------------------------ reference access
    @property
    def reference_states(self) -> np.ndarray:
        """``(T, n)`` reference states of the current course."""
        return self._course().ref_states

    @property
    def reference_inputs(self) -> np.ndarray:
        """``(T−1, m)`` reference inputs of the current course."""
        return self._course().ref_inputs

    @property
    def obstacles(self) -> np.ndarray:
        """``(K, 2)`` obstacle centres of the current course (m), padding included."""
        return self._course().obstacles

    def _course(self) -> Course:
        if self.course is None:
            raise RuntimeError("call reset() first: the procedural course is generated per reset")
        return self.course

    def reference_window(self, t: int, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """Reference states ``(N+1, n)`` and inputs ``(N, m)`` from time index ``t`` (held at the end)."""
        return self._course().reference_window(t, horizon)

    def nominal_policy(self, estimate: np.ndarray, t: int | None = None) -> np.ndarray:
        """The LTV-MPC action (action units) at ``estimate`` and reference time index ``t`` (default: now).

        Changes nothing in the env (the info builder records the solve for :attr:`last_mpc`)."""
        return self._solve_nominal(estimate, t)[0]

    def _solve_nominal(self, estimate: np.ndarray, t: int | None = None) -> tuple[np.ndarray, MPCResult]:
        t = self._t if t is None else int(t)
        xr, ur = self.reference_window(t, self.mpc.N)
        res = self.mpc.solve(
            estimate, xr, ur, steering_prev=self._delta if self.steering == "single" else None
        )
        u = np.clip(res.u / self.action_scale, self.action_space.low, self.action_space.high)
        return u.astype(np.float32), res

    def _nominal_info(self, estimate: np.ndarray) -> dict[str, Any]:
        u, res = self._solve_nominal(estimate)
        self._mpc_last = res  # public as ``last_mpc`` (the solve time is not put in info: determinism)
        return {"nominal_action": u}

    @property
    def steering_angle(self) -> float:
        """The tractor steering angle ``δ1`` applied over the last period (rad; ``"single"``: after the
        rate limit, at reset the reference's first angle; other modes: the state's ``δ1``)."""
        if self.steering == "single":
            return self._delta
        return float(self._x[self.state_spec.idx["delta1"]])

    @property
    def last_mpc(self) -> MPCResult | None:
        """The last nominal :class:`~safe_envs.tractor_trailer.mpc.MPCResult` (incl. ``solve_time_s``)."""
        return self._mpc_last

    # ------------------------------------------------------------------ helpers
    def _body_h(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both bodies' obstacle barriers, in the safety model's shape (distance m, or squared m²)."""
        return body_barriers(
            x[:2], np.array(trailer_point(x, self.steering)), self._course().obstacles, self.steering
        )

    def _deadlock(self) -> bool:
        """No progress along the reference path for ``DEADLOCK_WINDOW_S``: less than ``DEADLOCK_PROGRESS_M``
        metres gained over the window (the goal not reached)."""
        hist = self._s_history
        full = len(hist) == hist.maxlen
        return bool(full and not self._done_goal and hist[-1] - hist[0] < DEADLOCK_PROGRESS_M)

    def _clearances(self) -> np.ndarray:
        return obstacle_clearances(
            self._x, self._course().obstacles, self.steering, self.params.obstacle_radius
        )

    def _project(self, p: np.ndarray) -> float:
        """Arc length of the projection of ``p`` onto the reference path near the last projection."""
        pts = self._course().ref_states[:, :2]
        lo = max(self._proj_idx - 10, 0)
        hi = min(self._proj_idx + 60, len(pts) - 1)
        k = lo + int(np.argmin(np.linalg.norm(pts[lo : hi + 1] - p, axis=1)))
        self._proj_idx = k
        best_d, best_s = np.inf, float(self._s_arc[k])
        for j in (k - 1, k):
            if 0 <= j < len(pts) - 1:
                seg = pts[j + 1] - pts[j]
                L2seg = float(seg @ seg)
                tau = float(np.clip((p - pts[j]) @ seg / L2seg, 0.0, 1.0)) if L2seg > 1e-12 else 0.0
                d = float(np.hypot(*(pts[j] + tau * seg - p)))
                if d < best_d:
                    best_d, best_s = d, float(self._s_arc[j] + tau * math.sqrt(L2seg))
        return best_s

    # ------------------------------------------------------------------ template hooks
    def _reset_state(self, options: dict[str, Any]) -> None:
        super()._reset_state(options)
        if self.scenario == "course":
            self.course = random_course(self.np_random, self.steering, self.n_obstacles)
        c = self._course()
        self._s_arc = c.arc_length()
        self._x = c.x0.copy()
        self._proj_idx = 0
        self._s = self._project(self._x[:2])
        self._progress = 0.0
        self._done_goal = False
        self._s_history.clear()
        self._s_history.append(self._s)
        self._v_ref = max(float(c.ref_states[0, self.state_spec.idx["v"]]), 0.1)
        self._delta = steering_angle(c.ref_inputs[0]) if self.steering == "single" else 0.0
        self.max_steps = episode_steps(self.params, c)

    def _apply_action(self, action: np.ndarray) -> None:
        u = action * self.action_scale
        if self.steering == "single":  # the steering-rate limit, T Table 4.1 (kinematics.rate_limit)
            u, self._delta = rate_limit(u, self._delta)
        self._x = plant_step(self._x, u, self.steering, steering_stops=self.params.steering_stops)
        c = self._course()
        s_new = self._project(self._x[:2])
        self._progress = (s_new - self._s) / (self._v_ref * TS)
        self._s = s_new
        self._s_history.append(s_new)
        self._done_goal |= bool(np.hypot(*(self._x[:2] - c.ref_states[c.goal_index, :2])) <= self.goal_radius)

    def _true_state(self) -> np.ndarray:
        return self._x

    def _true_params(self) -> np.ndarray:
        return self._course().obstacles.reshape(-1).copy()

    def _barriers(self) -> np.ndarray:
        return true_barriers(self.report_model, self._x, self._true_params())

    def _collision(self) -> bool:
        return bool(np.any(self._clearances() < 0.0))

    def _extra_info(self, estimate: np.ndarray, h: np.ndarray) -> dict[str, Any]:
        c = self._course()
        x = self._x
        h1, h2 = self._body_h(x)
        clear = self._clearances()
        t = min(self._t, len(c.ref_states) - 1)
        xm = np.array(self.state_spec.x_max)
        bounded = np.isfinite(xm)
        mpc = self._mpc_last if self.nominal_info else None  # _nominal_info ran just before (template order)
        return {
            "penetration": float(max(0.0, -clear.min())),
            "clearance_tractor": float(clear[0].min()),
            "clearance_trailer": float(clear[1].min()),
            "h_tractor": h1,
            "h_trailer": h2,
            "tracking_error": float(np.hypot(*(x[:2] - c.ref_states[t, :2]))),
            "state_bound_violation": bool(np.any(np.abs(x[bounded]) > xm[bounded] + 1e-6)),
            "goal_reached": self._done_goal,
            "deadlock": self._deadlock(),
            "time_index": self._t,
            "mpc_status": mpc.status if mpc is not None else ("none" if self.nominal_info else "off"),
        }

    def _is_terminated(self, info: dict[str, Any]) -> bool:
        return self._done_goal or (info["collision"] and self.params.terminate_on_collision)

    def _is_success(self, info: dict[str, Any], terminated: bool, truncated: bool) -> bool:
        return self._done_goal

    def _reward(self, action: np.ndarray, info: dict[str, Any]) -> float:
        penalty = self.params.collision_penalty
        return float(tracking_reward(self._progress, info["tracking_error"], info["collision"], penalty))

    def _observation(self, estimate: np.ndarray) -> np.ndarray:
        c = self._course()
        x = estimate
        i = self.state_spec.idx
        t = min(self._t, len(c.ref_states) - 1)
        xr = c.ref_states[t]
        th, thr = x[i["theta"]], xr[i["theta"]]
        d = x[:2] - xr[:2]
        ct, st = math.cos(thr), math.sin(thr)
        err = [
            ct * d[0] + st * d[1],
            -st * d[0] + ct * d[1],
            math.remainder(th - thr, 2 * math.pi),
            x[i["v"]] - xr[i["v"]],
        ]
        R1 = np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]])
        ahead = np.minimum(t + np.array(PREVIEW), len(c.ref_states) - 1)
        preview = ((c.ref_states[ahead, :2] - x[:2]) @ R1.T).reshape(-1)
        obs_pts = c.obstacles
        near = np.argsort(np.linalg.norm(obs_pts - x[:2], axis=1))[:OBS_NEAREST]
        rel1 = np.full((OBS_NEAREST, 2), 50.0)
        rel2 = np.full((OBS_NEAREST, 2), 50.0)
        p2 = np.array(trailer_point(x, self.steering))
        phi = th - x[i["psi"]]
        R2 = np.array([[math.cos(phi), math.sin(phi)], [-math.sin(phi), math.cos(phi)]])
        rel1[: len(near)] = (obs_pts[near] - x[:2]) @ R1.T
        rel2[: len(near)] = (obs_pts[near] - p2) @ R2.T
        kin = x[self._kin_idx]
        if self.steering == "single":
            kin = np.append(kin, self._delta)
        return np.concatenate([kin, err, preview, rel1.reshape(-1), rel2.reshape(-1)])

    def _render_frame(self) -> np.ndarray:
        """Top-down view (:func:`~safe_envs.tractor_trailer.render.draw_tractor_trailer`)."""
        return draw_tractor_trailer(
            self._x, self.steering, self._course(), self._t, self.params.obstacle_radius, self.goal_radius
        )
