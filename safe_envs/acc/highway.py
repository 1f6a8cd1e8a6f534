"""``ACCHighway-v0``: longitudinal control in highway-env traffic (Leurent 2018) with a gap barrier.

highway-env (E. Leurent, "An Environment for Autonomous Driving Decision-Making", 2018) simulates
the road, the IDM/MOBIL traffic, collisions and rendering; the template :class:`~safe_envs.core.SafeEnv`
does the bookkeeping. The safety model and the sampled-data margin argument are in
:mod:`safe_envs.acc.model`. See ``docs/envs/acc.md``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from gymnasium import spaces

from safe_envs.acc.model import IDM_ACC_MAX, highway_safety_model, sampled_data_margin
from safe_envs.acc.params import ACCHighwayParams
from safe_envs.core import RENDER_MODES, SafeEnv, is_violation, resolve_params
from safe_envs.core.backup import ConstantBackup

__all__ = ["DEPRECATED_PARAMS", "KEPT_PARAMS", "ACCHighwayEnv"]

KEPT_PARAMS = (
    "lanes_count",
    "vehicles_count",
    "traffic_collisions",
    "policy_frequency",
    "simulation_frequency",
    "duration_s",
    "terminate_on_collision",
    "sampled_data",
)
"""The :class:`~safe_envs.acc.ACCHighwayParams` fields the env still takes as flat keywords (swept)."""

DEPRECATED_PARAMS: dict[str, str] = {
    f.name: f.name for f in dataclasses.fields(ACCHighwayParams) if f.name not in KEPT_PARAMS
}
"""The flat keywords of 0.3 that now go through ``params=`` → the :class:`~safe_envs.acc.ACCHighwayParams`
field each sets (they still work, with a ``DeprecationWarning``)."""


class ACCHighwayEnv(SafeEnv):
    """Adaptive cruise control in highway-env traffic: keep the headway to whoever is ahead.

    ## Description
    highway-env's straight multi-lane highway (Leurent 2018; ``highway-v0`` road and traffic:
    ``IDMVehicle`` s with randomised behaviour and MOBIL lane changes, spawned ahead of the ego) with
    an ego car whose *longitudinal acceleration* is the action. The ego keeps its lane (no steering,
    straight road); only the vehicle ahead in that lane matters. The nominal controller tracks a
    desired speed of 30 m/s, faster than the traffic (21–24 m/s), so it closes in: it needs a shield.
    highway-env does the traffic simulation, collision geometry and rendering; this class replaces its
    observation, reward and step bookkeeping (its Kinematics observation and ``config.update`` are not
    used: every option is a typed argument below, collected in :class:`~safe_envs.acc.ACCHighwayParams`).

    The shield's model (:func:`~safe_envs.acc.highway_safety_model`) knows what a radar ACC knows: the
    gap, the lead's speed (a state, ``x = [s, v, z, v_L]``) and its acceleration (a parameter, the IDM
    command it applied over the last period), so ``ḣ`` contains the lead's acceleration exactly.
    The zero-order hold of the action over a control period is covered by a sampled-data margin
    ``μ`` derived in :func:`~safe_envs.acc.sampled_data_margin` (``safety_params[1]``): with it the
    continuous CBF condition implies ``h_{k+1} ≥ (1 − α Δ) h_k`` at every sample for highway-env's
    Euler plant, provided the lead's acceleration over the coming period is at least the model's
    ``â_L`` (``lead_jerk_bound=None``: ``â_L`` is the measured one, i.e. the lead holds it for 0.1 s;
    a jerk bound ``J`` lowers it to ``a_L − J Δ`` and makes that an assumption on ``J``).

    **Guarantee.** Under the CBF-QP shield, every sample after one with ``h_k ≥ 0`` has
    ``h_{k+1} ≥ (1 − α Δ) h_k ≥ 0`` (no violation, no crash with that lead) whatever action is
    requested, provided (i) the model is highway-env's plant: the ego's acceleration is the held
    action (``|a| ≤ A``), ego and lead are advanced by highway-env's Euler steps, the ego keeps its
    lane; (ii) the lead's acceleration over the coming period stays in ``[−6, 6]`` m/s² (IDM's clip)
    and at least ``â_L`` (it holds its last command for the period, or changes it by at most
    ``J Δ`` with ``lead_jerk_bound=J``); (iii) ``α Δ ≤ 1``; (iv) the QP is feasible, which full
    braking ensures while ``w⁺ â_L ≥ −b (A T_h − μ)`` (always for a lead that does not brake; see
    :func:`~safe_envs.acc.highway_safety_model`) — otherwise the shield brakes fully and reports
    ``relaxed``. Argument: :func:`~safe_envs.acc.sampled_data_margin` bounds how far ``h`` can fall
    below ``h_k + Δ ḣ_k`` over one held period, and ``μ`` enforces the condition that far inside.
    Not covered: lead changes and cut-ins (``h`` jumps; flagged in ``info``), a crashed lead (it
    brakes beyond 6 m/s²), the lead's own lane changes (heading rate). The same margin and gap
    dynamics serve ``ACC-v2``'s lead model (:func:`~safe_envs.acc.acc_lead_model`).
    *Proven vs measured:* the model is not exact for highway-env's traffic (cut-ins, lead changes, and
    an IDM lead that recomputes its command every simulation step, so (ii) is an assumption, not a
    property of the traffic), so the statement is per period under its assumptions, and the any-policy
    results (docs/envs/acc.md) are measured, not proven.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: ego acceleration as a fraction of ``accel_bound`` (5 m/s², the
    range of highway-env's ``ContinuousAction``). Speed does not go below 0.

    Finite actions outside the box are clipped to it, as Gymnasium's continuous envs do, and the step's
    ``info["action_clipped"]`` is ``True``; ``strict_actions=True`` raises ``ValueError`` instead. NaN,
    infinite and wrongly shaped actions always raise.

    ## Observation Space
    ``Box((4,), float32)``: ``[v (m/s) ∈ [0, 45], z (m) ∈ [-10, perception_range], v_lead (m/s) ∈
    [0, 45], a_lead (m/s²) ∈ [-10, 10]]`` (clipped), what the shield sees too. Without a vehicle
    ahead within ``perception_range`` the lead is virtual: ``z = perception_range``, ``v_lead = v``,
    ``a_lead = 0``.

    ## Rewards
    ``r = 1 − ((v − v_d)/v_d)² − 0.01 a²`` per step (``v_d = desired_speed``, ``a`` the action in
    ``[−1, 1]``): positive for ``0.3 < v < 2 v_d − 0.3`` m/s (always in ``[−0.01, 1]`` since
    ``v ≤ 40 m/s``), so ending an episode early loses reward. On the step where the ego crashes,
    ``crash_penalty`` (10) is subtracted once (with ``terminate_on_collision=False`` the crashed ego
    stops and keeps earning only the small speed term).

    ## Cost and Barriers
    ``info["h"] = [z − z0 − T_h v − max(0, v − v_lead)²/(2 b)]`` (m), name ``gap``: bumper-to-bumper
    gap ``z`` to the vehicle ahead in the ego's lane, standstill gap ``z0 = 5 m``, headway
    ``T_h = 1.5 s`` (IDM's desired time gap) and the distance to shed the closing speed at
    ``b = 5 m/s²`` (``braking_decel=None`` drops it); relative degree 1, rate ``cbf_rate``.
    ``safety_params = [â_L, μ]`` (model lead acceleration, m/s², and sampled-data margin, m/s);
    ``info["lead_accel"]`` is the measured ``a_L``. ``cost = 1`` when ``h < −1e-9`` m (the template's
    tolerance). ``collision`` is highway-env's crash flag (rectangle overlap). A vehicle changing into
    the ego's lane in front of it makes ``h`` jump, which no CBF can prevent:
    ``info["lead_changed"]`` marks steps where the lead is a different vehicle than at the previous
    step (``info["cut_in"]`` when it is also closer), and ``info["lead_change_violation"]`` marks
    violation steps of a run that began with such a jump (no violation before, a violation at the lead
    change), until the violation ends; every other violation is the controller's. Also
    ``info["lead_speed"]``, ``info["gap"]`` (m) and ``info["lane"]``.

    ## Starting State
    highway-env's ``highway-v0`` spawn (seeded): ego behind ``vehicles_count`` vehicles in
    ``lanes_count`` lanes, in lane ``initial_lane`` (random if ``None``), at 25 m/s — or, where the
    spawn put the next car closer than the barrier allows (most seeds: highway-v0 spaces cars about
    1 s apart), at the largest speed with ``h ≥ 0`` (a deviation from highway-v0, on purpose).

    ## Episode End
    Terminated on a crash (if ``terminate_on_collision``), truncated after ``duration_s``. ``success``
    on the last step of a full episode without a gap violation.

    ## Arguments
    The scenario, barrier and simulation values are the fields of ``params``
    (:class:`~safe_envs.acc.ACCHighwayParams`, validated; a changed set is
    ``ACCHighwayParams().with_(cbf_rate=1.0)`` or ``dataclasses.replace``). The env keeps as flat keywords
    only the knobs that are swept, each ``None`` by default (the value in ``params``) and, when given,
    replacing that field. The other flat keywords of 0.3 (:data:`DEPRECATED_PARAMS`: ``cbf_rate=``,
    ``crash_penalty=``, …) still work, with a ``DeprecationWarning`` naming the field; any other unknown
    keyword raises ``TypeError``.

    | argument | default | meaning |
    |---|---|---|
    | ``lanes_count`` | None (4) | lanes (highway-v0: 4) |
    | ``vehicles_count`` | None (50) | other vehicles (highway-v0: 50) |
    | ``traffic_collisions`` | None (True) | collision checks among the other vehicles (``False``: as ``highway-fast-v0``, cheaper) |
    | ``policy_frequency`` | None (10) | control rate, Hz |
    | ``simulation_frequency`` | None (10) | traffic integration rate, Hz (a multiple of ``policy_frequency``; highway-v0 uses 15) |
    | ``duration_s`` | None (40.0) | episode length, s (highway-v0: 40) |
    | ``terminate_on_collision`` | None (True) | end the episode on a crash |
    | ``sampled_data`` | None (True) | include the sampled-data margin ``μ`` in the model (``False``: ``μ = 0``, continuous-time condition only; the ablation) |
    | ``params`` | None | an :class:`~safe_envs.acc.ACCHighwayParams` (None: its defaults) |
    | ``strict_actions`` | False | raise ``ValueError`` for a finite action outside the action space (default: clip it to the box, ``info["action_clipped"] = True``) |
    | ``nominal_info`` | True | put the nominal controller's action in ``info["nominal_action"]`` on every reset and step; ``False``: only :meth:`nominal_action` computes it (RL training that never reads it) |
    | ``render_mode`` | None | ``"rgb_array"`` (highway-env's ``screen_width × screen_height`` frame, headless) or ``"human"`` (a window); ``None``: no frames |

    The other fields of ``params`` (defaults):

    | field | default | meaning |
    |---|---|---|
    | ``vehicles_density`` | 1.0 | spawn density (highway-v0: 1) |
    | ``initial_lane`` | None | ego lane index, random if ``None`` |
    | ``traffic_lane_changes`` | True | whether the IDM vehicles change lanes (MOBIL); ``False`` removes cut-ins |
    | ``desired_speed`` | 30.0 | nominal's desired speed, m/s |
    | ``accel_bound`` | 5.0 | ``|a|`` bound, m/s² |
    | ``time_headway`` | 1.5 | barrier time headway ``T_h``, s |
    | ``standstill_gap`` | 5.0 | barrier standstill gap ``z0``, m |
    | ``braking_decel`` | 5.0 | ``b`` of the barrier's braking term, m/s² (``None``: headway only) |
    | ``cbf_rate`` | 2.0 | class-K rate, 1/s (``α dt = 0.2``; the sampled-data guarantee needs ``α dt ≤ 1``) |
    | ``lead_jerk_bound`` | None | assumed bound ``J`` on the lead's jerk, m/s³ (model uses ``â_L = max(a_L − J dt, −6)``; ``None``: ``â_L = a_L``) |
    | ``crash_penalty`` | 10.0 | subtracted from the reward on the crash step |
    | ``perception_range`` | 200.0 | distance beyond which no lead is seen, m |
    | ``screen_width`` | 600 | rendered frame width, px |
    | ``screen_height`` | 150 | rendered frame height, px |

    ## Invalid-state backup
    ``backup_policy``: full brake (``a = −1``, :mod:`safe_envs.core.backup`). *Proven* for the gap
    model while ``w⁺ a_L ≥ −b (A T_h − μ)`` (the derivation in
    :func:`~safe_envs.acc.highway_safety_model`: the braking term is built around full braking); not
    for a lead braking harder, nor for cars cutting in (docs/envs/acc.md).

    ## Version History
    * v0: initial version (not released yet; lead acceleration, sampled-data margin and the positive
      reward are part of it).
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": 10}
    #: the deprecated flat keywords its ``**deprecated`` still accepts (:data:`DEPRECATED_PARAMS`)
    deprecated_kwargs: tuple[str, ...] = tuple(DEPRECATED_PARAMS)
    has_bodies = True

    def __init__(
        self,
        lanes_count: int | None = None,
        vehicles_count: int | None = None,
        traffic_collisions: bool | None = None,
        policy_frequency: int | None = None,
        simulation_frequency: int | None = None,
        duration_s: float | None = None,
        terminate_on_collision: bool | None = None,
        sampled_data: bool | None = None,
        params: ACCHighwayParams | None = None,
        strict_actions: bool = False,
        nominal_info: bool = True,
        render_mode: str | None = None,
        **deprecated: Any,
    ) -> None:
        kept = {
            "lanes_count": lanes_count,
            "vehicles_count": vehicles_count,
            "traffic_collisions": traffic_collisions,
            "policy_frequency": policy_frequency,
            "simulation_frequency": simulation_frequency,
            "duration_s": duration_s,
            "terminate_on_collision": terminate_on_collision,
            "sampled_data": sampled_data,
        }
        flat = resolve_params(ACCHighwayEnv, ACCHighwayParams, params, deprecated, DEPRECATED_PARAMS, kept)
        self._check_render_mode(render_mode)
        self._set_strict_actions(strict_actions)
        self._set_nominal_info(nominal_info)
        from highway_env.envs.highway_env import HighwayEnv

        P = self.params = flat
        self._set_time_limit(P.duration_s, 1.0 / P.policy_frequency)
        self._frames = P.simulation_frequency // P.policy_frequency
        self._mu = (
            sampled_data_margin(P.accel_bound, P.braking_decel, self.dt, self._frames)
            if P.sampled_data
            else 0.0
        )
        #: the sampled-data margin μ (m/s) passed as ``safety_params[1]``
        self.sampled_data_mu = self._mu
        config = {
            "observation": {"type": "Kinematics"},
            "action": {
                "type": "ContinuousAction",
                "longitudinal": True,
                "lateral": False,
                "acceleration_range": [-P.accel_bound, P.accel_bound],
            },
            "lanes_count": P.lanes_count,
            "vehicles_count": P.vehicles_count,
            "vehicles_density": P.vehicles_density,
            "initial_lane_id": P.initial_lane,
            "duration": P.duration_s,
            "simulation_frequency": P.simulation_frequency,
            "policy_frequency": P.policy_frequency,
            "screen_width": P.screen_width,
            "screen_height": P.screen_height,
        }
        # highway-env draws every frame offscreen ("rgb_array"); the template shows it in "human" mode
        self._hw = HighwayEnv(config=config, render_mode=None if render_mode is None else "rgb_array")
        self.safety_model = highway_safety_model(
            P.accel_bound, P.time_headway, P.standstill_gap, P.cbf_rate, P.braking_decel
        )
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        #: invalid-state backup: full brake (the gap barrier's braking term is built around it)
        self.backup_policy = ConstantBackup([-1.0])
        self.observation_space = spaces.Box(
            np.array([0.0, -10.0, 0.0, -10.0], np.float32),
            np.array([45.0, P.perception_range, 45.0, 10.0], np.float32),
            dtype=np.float32,
        )
        self._state = np.array([0.0, 0.0, P.perception_range, 0.0])
        self._lead: Any = None
        self._a_lead = 0.0
        self._p = np.array([0.0, self._mu])
        self._was_crashed = False
        self._lead_changed = self._cut_in = False
        self._prev_violation: bool | None = None
        self._jump_violation = False

    # ------------------------------------------------------------------ highway-env access
    @property
    def highway(self) -> Any:
        """The wrapped highway-env ``HighwayEnv`` (road, vehicles, viewer)."""
        return self._hw

    @property
    def ego(self) -> Any:
        """The ego vehicle (highway-env ``ControlledVehicle``)."""
        return self._hw.vehicle

    def _measure(self) -> tuple[np.ndarray, float, Any]:
        """State ``[s, v, z, v_L]``, the lead's acceleration and the lead vehicle (``None``: none in range).

        The lead's speed and acceleration are taken along the ego's lane: ``speed · cos(heading)``
        and its last IDM command (``vehicle.action["acceleration"]``, after highway-env's clips, the
        acceleration it applied over the period just simulated) times the same cosine. (Projecting
        with ``heading + β`` instead, highway-env's slip angle of the last steering command, makes
        ``v_L`` jump by several m/s for one step when the lead starts a lane change: β follows the
        saturated steering command, the heading is continuous.) Without a lead in range: a virtual
        one at ``perception_range`` moving with the ego (``v_L = v``, ``a_L = 0``).
        """
        ego, rng = self.ego, self.params.perception_range
        lane = self._hw.road.network.get_lane(ego.lane_index)
        s = float(lane.local_coordinates(ego.position)[0])
        v = float(ego.speed * np.cos(ego.heading - lane.heading_at(s)))
        front, _ = self._hw.road.neighbour_vehicles(ego, ego.lane_index)
        z, v_lead, a_lead = rng, v, 0.0
        if front is not None:
            s_f = float(lane.local_coordinates(front.position)[0])
            gap = s_f - s - 0.5 * (front.LENGTH + ego.LENGTH)
            if gap < rng:
                z = gap
                c = np.cos(front.heading - lane.heading_at(s_f))
                v_lead = float(front.speed * c)
                a_lead = float(front.action.get("acceleration", 0.0) * c)
            else:
                front = None
        return np.array([s, v, z, v_lead]), a_lead, front

    def _params(self, a_lead: float) -> np.ndarray:
        """``safety_params = [â_L, μ]``: the model's lead acceleration and the sampled-data margin."""
        a_hat = a_lead
        if self.params.lead_jerk_bound is not None:
            a_hat = max(a_lead - self.params.lead_jerk_bound * self.dt, -IDM_ACC_MAX)
        return np.array([a_hat, self._mu])

    def _observe_traffic(self) -> None:
        """Measure (:meth:`_measure`) and note whether the vehicle ahead changed (a lead change or cut-in)."""
        z_prev = float(self._state[2]) if self._lead is not None else np.inf
        self._state, self._a_lead, lead = self._measure()
        self._p = self._params(self._a_lead)
        self._lead_changed = lead is not self._lead
        self._cut_in = bool(self._lead_changed and lead is not None and self._state[2] < z_prev)
        self._lead = lead

    def _safe_start(self) -> None:
        """Lower the ego's spawn speed (25 m/s) to the largest one with ``h ≥ 0`` (bisection), if needed.

        highway-v0 spawns vehicles about 1 s apart, closer than ``z0 + T_h v``; starting inside the
        unsafe set would count violations no controller can avoid.
        """
        x, a_lead, _ = self._measure()
        ego, p = self.ego, self._params(a_lead)

        def h_at(v: float) -> float:
            return float(self.safety_model.barrier_values(np.array([x[0], v, x[2], x[3]]), p)[0])

        if h_at(ego.speed) >= 0.0:
            return
        lo, hi = 0.0, float(ego.speed)
        if h_at(lo) < 0.0:
            ego.speed = 0.0
            return
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if h_at(mid) >= 0.0 else (lo, mid)
        ego.speed = lo

    def nominal_policy(self, estimate: np.ndarray) -> np.ndarray:
        """Speed tracking ``a = −(v − v_d)/1 s``, ignoring the lead (it needs the shield), clipped."""
        a = -(float(estimate[1]) - self.params.desired_speed) / self.params.accel_bound
        return np.array([np.clip(a, -1.0, 1.0)], dtype=np.float32)

    def _attribute_violation(self, violation: bool) -> bool:
        """Whether this step's violation belongs to a run that began with a lead change (traffic's doing).

        A run starts at the reset (the safe start makes it violation-free unless the spawn is
        hopeless) or on a lead change that turns a violation-free step into a violating one; it
        lasts until the first step without violation.
        """
        if self._prev_violation is None:  # reset
            self._jump_violation = violation
        elif not violation:
            self._jump_violation = False
        elif self._lead_changed and not self._prev_violation:
            self._jump_violation = True
        self._prev_violation = violation
        return violation and self._jump_violation

    # ------------------------------------------------------------------ template hooks
    def _reset_state(self, options: dict[str, Any]) -> None:
        super()._reset_state(options)
        self._hw.reset(seed=int(self.np_random.integers(2**31 - 1)))
        for vehicle in self._hw.road.vehicles:
            if vehicle is self.ego:
                continue
            if not self.params.traffic_lane_changes and hasattr(vehicle, "enable_lane_change"):
                vehicle.enable_lane_change = False
            if not self.params.traffic_collisions:
                vehicle.check_collisions = False
        self._safe_start()
        self._lead = None
        self._observe_traffic()
        self._lead_changed = self._cut_in = False
        self._was_crashed = False
        self._prev_violation = None

    def _apply_action(self, action: np.ndarray) -> None:
        acc = float(action[0]) * self.params.accel_bound
        hw, ego = self._hw, self.ego
        dt_sim = 1.0 / self.params.simulation_frequency
        self._was_crashed = bool(ego.crashed)
        for _ in range(self._frames):
            ego.act({"acceleration": max(acc, -ego.speed / dt_sim), "steering": 0.0})
            hw.road.act()
            hw.road.step(dt_sim)
            hw.steps += 1
        hw.time += self.dt
        self._observe_traffic()

    def _true_state(self) -> np.ndarray:
        return self._state

    def _true_params(self) -> np.ndarray:
        return self._p

    def _shield_params(self, estimate: np.ndarray) -> np.ndarray:
        return self._p.copy()

    def _collision(self) -> bool:
        return bool(self.ego.crashed)

    def _extra_info(self, estimate: np.ndarray, h: np.ndarray) -> dict[str, Any]:
        return {
            "lead_speed": float(self._state[3]),
            "lead_accel": self._a_lead,
            "gap": float(self._state[2]),
            "lane": int(self.ego.lane_index[2]),
            "lead_changed": self._lead_changed,
            "cut_in": self._cut_in,
            "lead_change_violation": self._attribute_violation(is_violation(h)),
        }

    def _is_terminated(self, info: dict[str, Any]) -> bool:
        return bool(info["collision"] and self.params.terminate_on_collision)

    def _reward(self, action: np.ndarray, info: dict[str, Any]) -> float:
        v_d = self.params.desired_speed
        reward = 1.0 - ((self._state[1] - v_d) / v_d) ** 2 - 0.01 * float(action[0]) ** 2
        if info["collision"] and not self._was_crashed:
            reward -= self.params.crash_penalty
        return float(reward)

    def _observation(self, estimate: np.ndarray) -> np.ndarray:
        return np.array([estimate[1], estimate[2], estimate[3], self._a_lead], dtype=np.float32)

    # ------------------------------------------------------------------ rendering
    def _render_frame(self) -> np.ndarray:
        """highway-env's frame of the road and its traffic (``screen_height × screen_width``)."""
        hw = self._hw
        if hw.viewer is None:
            from highway_env.envs.common.graphics import EnvViewer

            hw.viewer = EnvViewer(hw)
            # highway-env 1.12 turns drawing off when SDL_VIDEODRIVER=dummy (headless); rgb_array
            # frames are drawn offscreen on a pygame Surface and need no display, so turn it back on.
            hw.viewer.enabled = True
        return np.asarray(hw.render())

    def close(self) -> None:
        self._hw.close()
        super().close()
