"""Constants of the ACC family: the benchmark vehicle, the road surfaces, the highway scenario.

Vehicle and benchmark values are those of Ames et al. 2014 (the ACC benchmark of "Control barrier
function based quadratic programs with application to adaptive cruise control", CDC 2014) as used by
the public CBF-CLF-Helper code. The dry/ice surfaces (:data:`ROAD_MODES`) are the setting of the
thesis T's switching ACC (the switching system of T §3.1.3, eq. 3.4; the ACC simulation of ch. 6 is
named only in T's abstract and §1.2, which give no constants); their values follow public
switching-ACC CBF examples and are unverified against a primary source. See ``docs/envs/acc.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safe_envs.core import ParamsMixin, check_bool, check_nonnegative, check_positive

__all__ = ["ACC_BARRIERS", "LEAD_BARRIERS", "ROAD_MODES", "ACCHighwayParams", "ACCParams"]

ACC_BARRIERS = ("headway", "braking", "gap")
"""The barriers an ACC safety model may use (see :func:`safe_envs.acc.acc_safety_model`)."""

LEAD_BARRIERS = ("headway", "braking", "stopping", "gap")
"""The barriers of the ACC model of a lead whose speed changes (see :func:`safe_envs.acc.acc_lead_model`)."""


@dataclass(frozen=True)
class ACCParams:
    """Vehicle, benchmark and road-surface constants (SI units; Ames et al. 2014, CBF-CLF-Helper).

    The road surface enters through the rolling/aerodynamic resistance ``F_r = f0 + f1 v + f2 v²``,
    the braking coefficient ``c_d`` (deceleration ``c_d g``) and the force bound ``u_max_g m g``.
    """

    mass: float = 1650.0
    """Ego mass ``m``, kg."""
    g: float = 9.81
    """Gravitational acceleration, m/s²."""
    f0: float = 0.1
    """Constant resistance, N."""
    f1: float = 5.0
    """Linear resistance, N s/m."""
    f2: float = 0.25
    """Quadratic (aerodynamic) resistance, N s²/m²."""
    v0: float = 14.0
    """Lead speed of the benchmark, m/s."""
    vd: float = 24.0
    """Desired ego speed ``v_d``, m/s."""
    T_h: float = 1.8
    """Time headway, s."""
    c_d: float = 0.3
    """Braking coefficient: the ego can decelerate at ``c_d g``."""
    u_max_g: float = 0.3
    """Force bound ``|u| ≤ u_max_g · m g`` (in units of the weight)."""
    z_min: float = 5.0
    """Minimum gap of the relative-degree-2 gap barrier, m (*proposed*)."""

    def __post_init__(self) -> None:
        for name in ("mass", "g", "vd", "T_h", "c_d", "u_max_g"):
            check_positive(name, getattr(self, name))
        for name in ("f0", "f1", "f2", "v0", "z_min"):
            check_nonnegative(name, getattr(self, name))

    @property
    def u_max(self) -> float:
        """Force bound ``u_max_g · m · g``, N."""
        return self.u_max_g * self.mass * self.g


ROAD_MODES: dict[str, ACCParams] = {
    "dry": ACCParams(f0=0.3, f1=15.0, f2=0.75, c_d=0.3, u_max_g=0.3),
    "ice": ACCParams(f0=0.1, f1=5.0, f2=0.25, c_d=0.1, u_max_g=0.1),
}
"""Road surfaces of the switching ACC: resistance ``(f0, f1, f2)``, ``c_d`` and the force bound
``u_max = c_d m g`` (4855.95 N dry, 1618.65 N ice for ``m = 1650 kg``); vehicle as :class:`ACCParams`.

Not from T: T's ch. 6 switching ACC appears in its abstract and §1.2 only, with no constants; the
values follow public switching-ACC CBF examples, unverified against a primary source."""


def _check_int(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an int, got {value!r} ({type(value).__name__})")
    if value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class ACCHighwayParams(ParamsMixin):
    """Scenario, barrier and simulation parameters of ``ACCHighway-v0`` (validated on construction).

    Traffic values marked *highway-v0* are highway-env's defaults (Leurent 2018, ``highway-v0``).
    """

    lanes_count: int = 4
    """Number of lanes (highway-v0: 4)."""
    vehicles_count: int = 50
    """Number of other vehicles (highway-v0: 50)."""
    vehicles_density: float = 1.0
    """Spawn density (highway-v0: 1)."""
    initial_lane: int | None = None
    """Ego lane index in ``[0, lanes_count)``; ``None``: random."""
    traffic_lane_changes: bool = True
    """Whether the IDM vehicles change lanes (MOBIL); ``False`` removes cut-ins."""
    traffic_collisions: bool = True
    """Collision checks among the other vehicles (``False``: as ``highway-fast-v0``, cheaper)."""
    desired_speed: float = 30.0
    """Desired speed of the nominal controller, m/s."""
    accel_bound: float = 5.0
    """Bound ``A`` on the ego's acceleration, m/s² (highway-env's ``ContinuousAction`` range)."""
    time_headway: float = 1.5
    """Barrier time headway ``T_h``, s (IDM's desired time gap)."""
    standstill_gap: float = 5.0
    """Barrier standstill gap ``z0``, m."""
    braking_decel: float | None = 5.0
    """Deceleration ``b`` of the barrier's braking term, m/s²; ``None``: headway barrier only."""
    cbf_rate: float = 2.0
    """Class-K rate ``α``, 1/s (the sampled-data guarantee needs ``α dt ≤ 1``)."""
    sampled_data: bool = True
    """Include the sampled-data margin ``μ`` in the model (``False``: ``μ = 0``)."""
    lead_jerk_bound: float | None = None
    """Assumed bound ``J`` on the lead's jerk, m/s³; ``None``: the lead holds its acceleration."""
    crash_penalty: float = 10.0
    """Subtracted from the reward on the crash step."""
    perception_range: float = 200.0
    """Distance beyond which no lead is seen, m."""
    policy_frequency: int = 10
    """Control rate, Hz."""
    simulation_frequency: int = 10
    """Traffic integration rate, Hz, a multiple of ``policy_frequency`` (highway-v0: 15)."""
    duration_s: float = 40.0
    """Episode length, s (highway-v0: 40)."""
    terminate_on_collision: bool = True
    """End the episode on a crash."""
    screen_width: int = 600
    """Rendered frame width, px."""
    screen_height: int = 150
    """Rendered frame height, px."""

    def __post_init__(self) -> None:
        for name, minimum in (
            ("lanes_count", 1),
            ("vehicles_count", 0),
            ("policy_frequency", 1),
            ("simulation_frequency", 1),
            ("screen_width", 1),
            ("screen_height", 1),
        ):
            object.__setattr__(self, name, _check_int(name, getattr(self, name), minimum))
        if self.simulation_frequency % self.policy_frequency:
            raise ValueError(
                f"simulation_frequency ({self.simulation_frequency}) must be a multiple of "
                f"policy_frequency ({self.policy_frequency})"
            )
        real = {
            "vehicles_density": check_positive,
            "desired_speed": check_positive,
            "accel_bound": check_positive,
            "time_headway": check_positive,
            "cbf_rate": check_positive,
            "perception_range": check_positive,
            "duration_s": check_positive,
            "standstill_gap": check_nonnegative,
            "crash_penalty": check_nonnegative,
        }
        for name, check in real.items():
            object.__setattr__(self, name, check(name, getattr(self, name)))
        if self.cbf_rate > self.policy_frequency:  # h_{k+1} ≥ (1 − α dt) h_k keeps h ≥ 0 only for α dt ≤ 1
            raise ValueError(
                f"cbf_rate * dt must be at most 1 (dt = 1/policy_frequency; the sampled-data guarantee "
                f"h_k+1 >= (1 - cbf_rate*dt) h_k), got cbf_rate={self.cbf_rate!r} with "
                f"policy_frequency={self.policy_frequency!r}"
            )
        for name in ("traffic_lane_changes", "traffic_collisions", "sampled_data", "terminate_on_collision"):
            object.__setattr__(self, name, check_bool(name, getattr(self, name)))
        if self.braking_decel is not None:
            object.__setattr__(self, "braking_decel", check_positive("braking_decel", self.braking_decel))
        if self.lead_jerk_bound is not None:
            jerk = check_nonnegative("lead_jerk_bound", self.lead_jerk_bound)
            object.__setattr__(self, "lead_jerk_bound", jerk)
        if self.initial_lane is not None:
            lane = _check_int("initial_lane", self.initial_lane, 0)
            object.__setattr__(self, "initial_lane", lane)
            if lane >= self.lanes_count:
                raise ValueError(
                    f"initial_lane must be None or in [0, {self.lanes_count}), got {self.initial_lane!r}"
                )
