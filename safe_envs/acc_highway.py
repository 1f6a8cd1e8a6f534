"""Highway ACC: longitudinal control in highway-env traffic with a gap barrier (SPEC §4.2, last paragraph)."""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from gymnasium import spaces

from safe_envs.core import SafeEnv, check_action
from shields import Barrier, ControlAffineModel, SafetyModel
from shields import symbolic as sym

__all__ = ["ACCHighwayEnv", "highway_safety_model"]


@lru_cache(maxsize=16)
def highway_safety_model(
    accel_bound: float = 5.0,
    time_headway: float = 1.5,
    standstill_gap: float = 5.0,
    cbf_rate: float = 2.0,
    braking_decel: float | None = 5.0,
) -> SafetyModel:
    """Gap model of the ego in its lane: ``x = [s, v, z]``, ``p = [v_lead]``, action ``a ∈ [−1, 1]``.

    ``ṡ = v``, ``v̇ = accel_bound · a`` (m/s²), ``ż = v_lead − v`` (lead at constant speed, the shield's
    assumption; the IDM lead's own acceleration is unknown to it). Barrier (m, relative degree 1,
    class-K rate ``cbf_rate``)::

        gap = z − z0 − T_h v − max(0, v − v_lead)² / (2 b)

    with ``b = braking_decel`` (``None``: headway only, ``z − z0 − T_h v``). The one-sided braking
    term (C¹) is the distance the ego needs to shed its closing speed at ``b``; it makes the set
    control invariant under ``|v̇| ≤ accel_bound`` for a constant-speed lead when ``b ≤ accel_bound``
    (``ḣ = accel_bound·T_h + Δv (accel_bound/b − 1) ≥ 0`` at full braking). Headway alone is not:
    closing faster than ``accel_bound · T_h`` (7.5 m/s) cannot be stopped once ``h`` reaches 0.
    """
    A = float(accel_bound)

    def f(x, p):
        return [x[1], 0.0, p[0] - x[1]]

    def g(x, p):
        return [[0.0], [A], [0.0]]

    model = ControlAffineModel(
        "highway_acc",
        3,
        1,
        f=f,
        g=g,
        u_low=[-1.0],
        u_high=[1.0],
        param_dim=1,
        state_names=("s", "v", "z"),
        input_names=("a",),
        param_names=("v_lead",),
    )

    def h(x, p):
        val = x[2] - standstill_gap - time_headway * x[1]
        if braking_decel is not None:
            val = val - sym.fmax(0.0, x[1] - p[0]) ** 2 / (2.0 * braking_decel)
        return val

    bar = Barrier("gap", h, [cbf_rate], "cbf", units="m")
    name = "highway_acc" if braking_decel is not None else "highway_acc_headway"
    return SafetyModel(model, [bar], name=name)


class ACCHighwayEnv(SafeEnv):
    """Adaptive cruise control in highway-env traffic: keep the headway to whoever is ahead.

    ## Description
    highway-env's straight multi-lane highway (``highway-v0`` road and traffic: ``IDMVehicle`` s with
    randomised behaviour and MOBIL lane changes, spawned ahead of the ego) with an ego car whose
    *longitudinal acceleration* is the action. The ego keeps its lane (no steering, straight road);
    only the vehicle ahead in that lane matters. The nominal controller tracks a desired speed of
    30 m/s, faster than the traffic (21–24 m/s), so it closes in: it needs a shield. highway-env does
    the traffic simulation, collision geometry and rendering; this class replaces its observation,
    reward and step bookkeeping (its Kinematics observation and ``config.update`` are not used: every
    option is a typed argument below).

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: ego acceleration as a fraction of ``accel_bound`` (5 m/s², the
    range of highway-env's ``ContinuousAction``). Speed does not go below 0.

    ## Observation Space
    ``Box((3,), float32)``: ``[v (m/s) ∈ [0, 45], z (m) ∈ [-10, perception_range], v_lead (m/s) ∈
    [0, 45]]`` (clipped). Without a vehicle ahead within ``perception_range`` the lead is virtual:
    ``z = perception_range``, ``v_lead = v``.

    ## Rewards
    ``r = −((v − v_d)/v_d)² − 0.01 a²``, ``v_d = desired_speed``; ``−1`` extra on a crash.

    ## Cost and Barriers
    ``info["h"] = [z − z0 − T_h v − max(0, v − v_lead)²/(2 b)]`` (m), name ``gap``: bumper-to-bumper
    gap ``z`` to the vehicle ahead in the ego's lane, standstill gap ``z0 = 5 m``, headway
    ``T_h = 1.5 s`` (IDM's desired time gap) and the distance to shed the closing speed at
    ``b = 5 m/s²`` (see :func:`highway_safety_model`; ``braking_decel=None`` drops it); relative
    degree 1, rate ``cbf_rate``. ``safety_params = [v_lead]``. ``cost = 1`` when ``h < 0``.
    ``collision`` is highway-env's crash flag (rectangle overlap). A vehicle changing into the ego's
    lane in front of it makes ``h`` jump: ``info["lead_changed"]`` marks steps where the lead is a
    different vehicle than at the previous step (``info["cut_in"]`` when it also got closer).

    ## Starting State
    highway-env's ``highway-v0`` spawn (seeded): ego behind ``vehicles_count`` vehicles in
    ``lanes_count`` lanes, in lane ``initial_lane`` (random if ``None``), at 25 m/s — or, where the
    spawn put the next car closer than the barrier allows (most seeds: highway-v0 spaces cars about
    1 s apart), at the largest speed with ``h ≥ 0`` (a deviation from highway-v0, on purpose).

    ## Episode End
    Terminated on a crash (if ``terminate_on_collision``), truncated after ``duration_s``. ``success``
    on the last step of a full episode without a gap violation.

    ## Arguments
    | argument | default | meaning |
    |---|---|---|
    | ``lanes_count`` | 4 | lanes (highway-v0: 4) |
    | ``vehicles_count`` | 50 | other vehicles (highway-v0: 50) |
    | ``vehicles_density`` | 1.0 | spawn density (highway-v0: 1) |
    | ``initial_lane`` | None | ego lane index, random if ``None`` |
    | ``traffic_lane_changes`` | True | whether the IDM vehicles change lanes (MOBIL); ``False`` removes cut-ins |
    | ``traffic_collisions`` | True | collision checks among the other vehicles (``False``: as ``highway-fast-v0``, cheaper) |
    | ``desired_speed`` | 30.0 | nominal's desired speed, m/s |
    | ``accel_bound`` | 5.0 | ``|a|`` bound, m/s² |
    | ``time_headway``, ``standstill_gap`` | 1.5, 5.0 | barrier ``T_h`` (s) and ``z0`` (m) |
    | ``braking_decel`` | 5.0 | ``b`` of the barrier's braking term, m/s² (``None``: headway only) |
    | ``cbf_rate`` | 2.0 | class-K rate, 1/s (``α dt = 0.2``) |
    | ``perception_range`` | 200.0 | distance beyond which no lead is seen, m |
    | ``policy_frequency`` | 10 | control rate, Hz |
    | ``simulation_frequency`` | 10 | traffic integration rate, Hz (a multiple of ``policy_frequency``; highway-v0 uses 15) |
    | ``duration_s`` | 40.0 | episode length, s (highway-v0: 40) |
    | ``terminate_on_collision`` | True | end the episode on a crash |
    | ``render_mode`` | None | ``"rgb_array"`` (works headless; set ``SDL_VIDEODRIVER=dummy``) |
    | ``screen_width``, ``screen_height`` | 600, 150 | rendered frame size, px |

    ## Version History
    * v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        lanes_count: int = 4,
        vehicles_count: int = 50,
        vehicles_density: float = 1.0,
        initial_lane: int | None = None,
        traffic_lane_changes: bool = True,
        traffic_collisions: bool = True,
        desired_speed: float = 30.0,
        accel_bound: float = 5.0,
        time_headway: float = 1.5,
        standstill_gap: float = 5.0,
        braking_decel: float | None = 5.0,
        cbf_rate: float = 2.0,
        perception_range: float = 200.0,
        policy_frequency: int = 10,
        simulation_frequency: int = 10,
        duration_s: float = 40.0,
        terminate_on_collision: bool = True,
        render_mode: str | None = None,
        screen_width: int = 600,
        screen_height: int = 150,
    ) -> None:
        for name, val in (
            ("lanes_count", lanes_count),
            ("vehicles_count", vehicles_count),
            ("policy_frequency", policy_frequency),
            ("simulation_frequency", simulation_frequency),
            ("screen_width", screen_width),
            ("screen_height", screen_height),
        ):
            if (
                not isinstance(val, int | np.integer)
                or isinstance(val, bool)
                or val < (0 if name == "vehicles_count" else 1)
            ):
                raise ValueError(f"{name} must be a positive int, got {val!r}")
        if simulation_frequency % policy_frequency:
            raise ValueError(
                f"simulation_frequency ({simulation_frequency}) must be a multiple of policy_frequency "
                f"({policy_frequency})"
            )
        for name, val in (
            ("vehicles_density", vehicles_density),
            ("desired_speed", desired_speed),
            ("accel_bound", accel_bound),
            ("time_headway", time_headway),
            ("cbf_rate", cbf_rate),
            ("perception_range", perception_range),
            ("duration_s", duration_s),
        ):
            if not np.isfinite(val) or val <= 0:
                raise ValueError(f"{name} must be a positive number, got {val!r}")
        if braking_decel is not None and (not np.isfinite(braking_decel) or braking_decel <= 0):
            raise ValueError(f"braking_decel must be None or a positive number, got {braking_decel!r}")
        if not np.isfinite(standstill_gap) or standstill_gap < 0:
            raise ValueError(f"standstill_gap must be a finite number >= 0, got {standstill_gap!r}")
        if initial_lane is not None and not 0 <= initial_lane < lanes_count:
            raise ValueError(f"initial_lane must be None or in [0, {lanes_count}), got {initial_lane!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        from highway_env.envs.highway_env import HighwayEnv

        self.render_mode = render_mode
        self.lanes_count, self.vehicles_count = int(lanes_count), int(vehicles_count)
        self.traffic_lane_changes = bool(traffic_lane_changes)
        self.traffic_collisions = bool(traffic_collisions)
        self.desired_speed, self.accel_bound = float(desired_speed), float(accel_bound)
        self.time_headway, self.standstill_gap = float(time_headway), float(standstill_gap)
        self.perception_range = float(perception_range)
        self.policy_frequency, self.simulation_frequency = int(policy_frequency), int(simulation_frequency)
        self.dt = 1.0 / self.policy_frequency
        self.max_steps = round(duration_s * self.policy_frequency)
        self.terminate_on_collision = bool(terminate_on_collision)
        self.metadata = {**self.metadata, "render_fps": self.policy_frequency}
        config = {
            "observation": {"type": "Kinematics"},
            "action": {
                "type": "ContinuousAction",
                "longitudinal": True,
                "lateral": False,
                "acceleration_range": [-self.accel_bound, self.accel_bound],
            },
            "lanes_count": self.lanes_count,
            "vehicles_count": self.vehicles_count,
            "vehicles_density": float(vehicles_density),
            "initial_lane_id": initial_lane,
            "duration": float(duration_s),
            "simulation_frequency": self.simulation_frequency,
            "policy_frequency": self.policy_frequency,
            "screen_width": int(screen_width),
            "screen_height": int(screen_height),
        }
        self._hw = HighwayEnv(config=config, render_mode=render_mode)
        self.safety_model = highway_safety_model(
            self.accel_bound,
            self.time_headway,
            self.standstill_gap,
            float(cbf_rate),
            None if braking_decel is None else float(braking_decel),
        )
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = spaces.Box(
            np.array([0.0, -10.0, 0.0], np.float32),
            np.array([45.0, self.perception_range, 45.0], np.float32),
            dtype=np.float32,
        )
        self._lead = None
        self._z = self.perception_range
        self._v_lead = 0.0

    # ------------------------------------------------------------------ highway-env access
    @property
    def highway(self):
        """The wrapped highway-env ``HighwayEnv`` (road, vehicles, viewer)."""
        return self._hw

    @property
    def ego(self):
        return self._hw.vehicle

    def _measure(self) -> tuple[np.ndarray, Any]:
        """State ``[s, v, z]``, lead speed and the lead vehicle (``None`` if none in range)."""
        ego = self.ego
        lane = self._hw.road.network.get_lane(ego.lane_index)
        s = float(lane.local_coordinates(ego.position)[0])
        v = float(ego.speed * np.cos(ego.heading - lane.heading_at(s)))
        front, _ = self._hw.road.neighbour_vehicles(ego, ego.lane_index)
        z, v_lead = self.perception_range, v
        if front is not None:
            s_f = float(lane.local_coordinates(front.position)[0])
            gap = s_f - s - 0.5 * (front.LENGTH + ego.LENGTH)
            if gap < self.perception_range:
                z = gap
                v_lead = float(front.speed * np.cos(front.heading - lane.heading_at(s_f)))
            else:
                front = None
        return np.array([s, v, z]), v_lead, front

    def _safe_start(self) -> None:
        """Lower the ego's spawn speed (25 m/s) to the largest one with ``h ≥ 0`` (bisection), if needed.

        highway-v0 spawns vehicles about 1 s apart, closer than ``z0 + T_h v``; starting inside the
        unsafe set would count violations no controller can avoid.
        """
        x, v_lead, _ = self._measure()
        ego = self.ego

        def h_at(v: float) -> float:
            return float(self.safety_model.barrier_values(np.array([x[0], v, x[2]]), np.array([v_lead]))[0])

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

    def nominal_policy(self, state: np.ndarray) -> np.ndarray:
        """Speed tracking ``a = −(v − v_d)/1 s``, ignoring the lead (it needs the shield), clipped."""
        a = -(float(state[1]) - self.desired_speed) / self.accel_bound
        return np.array([np.clip(a, -1.0, 1.0)], dtype=np.float32)

    def _info(self, state: np.ndarray, success: bool, lead_changed: bool, cut_in: bool) -> dict[str, Any]:
        params = np.array([self._v_lead])
        h = self.safety_model.barrier_values(state, params)
        return self._safety_info(
            h,
            success,
            state_estimate=state.copy(),
            safety_params=params,
            nominal_action=self.nominal_policy(state),
            collision=bool(self.ego.crashed),
            lead_speed=self._v_lead,
            gap=float(state[2]),
            lane=int(self.ego.lane_index[2]),
            lead_changed=lead_changed,
            cut_in=cut_in,
        )

    def _obs(self, state: np.ndarray) -> np.ndarray:
        obs = np.array([state[1], state[2], self._v_lead], dtype=np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"ACCHighway-v0 reset takes no options, got {sorted(options)}")
        hw_seed = int(self.np_random.integers(2**31 - 1))
        self._hw.reset(seed=hw_seed)
        for vehicle in self._hw.road.vehicles:
            if vehicle is self.ego:
                continue
            if not self.traffic_lane_changes and hasattr(vehicle, "enable_lane_change"):
                vehicle.enable_lane_change = False
            if not self.traffic_collisions:
                vehicle.check_collisions = False
        self._safe_start()
        self._t = 0
        self._violated = False
        state, self._v_lead, self._lead = self._measure()
        self._z = float(state[2])
        info = self._info(state, False, False, False)
        self._violated |= info["violation"]
        return self._obs(state), info

    def step(self, action: Any):
        a = check_action(self.action_space, action)
        acc = float(a[0]) * self.accel_bound
        hw, ego = self._hw, self.ego
        frames = self.simulation_frequency // self.policy_frequency
        dt_sim = 1.0 / self.simulation_frequency
        z_prev = self._z if self._lead is not None else np.inf
        for _ in range(frames):
            ego.act({"acceleration": max(acc, -ego.speed / dt_sim), "steering": 0.0})
            hw.road.act()
            hw.road.step(dt_sim)
            hw.steps += 1
        hw.time += self.dt
        self._t += 1
        state, self._v_lead, lead = self._measure()
        lead_changed = lead is not self._lead
        cut_in = bool(lead_changed and lead is not None and state[2] < z_prev)
        self._lead, self._z = lead, float(state[2])
        crashed = bool(ego.crashed)
        terminated = crashed and self.terminate_on_collision
        truncated = self._t >= self.max_steps and not terminated
        h = self.safety_model.barrier_values(state, np.array([self._v_lead]))
        self._violated |= bool(np.any(h < 0))
        info = self._info(state, truncated and not self._violated, lead_changed, cut_in)
        reward = -(((state[1] - self.desired_speed) / self.desired_speed) ** 2) - 0.01 * float(a[0]) ** 2
        reward -= float(crashed)
        return self._obs(state), float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            raise ValueError("ACCHighway-v0 was made without render_mode; pass render_mode='rgb_array'")
        hw = self._hw
        if hw.viewer is None:
            from highway_env.envs.common.graphics import EnvViewer

            hw.viewer = EnvViewer(hw)
            # highway-env 1.12 turns drawing off when SDL_VIDEODRIVER=dummy (headless); rgb_array
            # frames are drawn offscreen on a pygame Surface and need no display, so turn it back on.
            hw.viewer.enabled = True
        return hw.render()

    def close(self) -> None:
        self._hw.close()
