"""QuadrotorVIO-v2's parameters: frozen, validated dataclasses, one per concern.

The env takes them as ``params=`` (:class:`QuadrotorVIOParams`); a changed set is a validated copy,
``QuadrotorVIOParams().with_(wind={"wind_mean_kmh": 8.0})`` (nested groups as mappings or dotted names,
:func:`safe_envs.core.replace_nested`) or, by the flat field names of :data:`FLAT_PARAMS`,
``QuadrotorVIOParams().with_flat({"wind_mean_kmh": 8.0})``. The flat keywords
``QuadrotorVIOEnv(wind_mean_kmh=8.0)`` of 0.3 still work with a ``DeprecationWarning``, except
``nominal_detour_speed``, which the env keeps as a flat knob (it is swept). Values
marked *proposed* are ours where Q (the field-test paper '"Provably Safe" in the Wild') is silent;
docs/envs/quadrotor.md explains each choice.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from safe_envs.core import ParamsMixin, check_finite, check_nonnegative, check_positive, replace_params

__all__ = [
    "FLAT_PARAMS",
    "NominalParams",
    "QuadrotorParams",
    "QuadrotorVIOParams",
    "SafeSetParams",
    "VIOErrorParams",
    "WindParams",
]


def _set(obj: Any, name: str, check: Callable[[str, Any], Any]) -> None:
    """Validate field ``name`` of a frozen dataclass with ``check`` and store the normalised value."""
    object.__setattr__(obj, name, check(name, getattr(obj, name)))


def _pair(check: Callable[[str, Any], float]) -> Callable[[str, Any], tuple[float, float]]:
    """A validator of 2-sequences whose entries pass ``check`` (stored as a tuple of floats)."""

    def validate(name: str, value: Any) -> tuple[float, float]:
        if isinstance(value, str | bytes) or not hasattr(value, "__len__") or len(value) != 2:
            raise ValueError(f"{name} must be a pair of two numbers, got {value!r}")
        return check(f"{name}[0]", value[0]), check(f"{name}[1]", value[1])

    return validate


def _range(name: str, value: Any) -> tuple[float, float]:
    """A finite range ``0 < lo ≤ hi`` (m)."""
    lo, hi = _pair(check_positive)(name, value)
    if lo > hi:
        raise ValueError(f"{name} must be a pair 0 < lo <= hi, got {value!r}")
    return lo, hi


def _probability(name: str, value: Any) -> float:
    v = check_nonnegative(name, value)
    if v > 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
    return v


def _positive_or_inf(name: str, value: Any) -> float:
    if isinstance(value, float) and value == math.inf:
        return math.inf
    return check_positive(name, value)


@dataclass(frozen=True)
class QuadrotorParams(ParamsMixin):
    """The vehicle's response to attitude commands (*proposed* values; Q §IV names the delay).

    Attributes:
        delay_s: attitude transport delay, s (≥ 0; rounded to whole control periods). Q §IV: "a delay
            in the order of 0.1 s in the acceleration response".
        attitude_tau_s: first-order lag time constant of roll and pitch, s (≥ 0; 0: no lag).
        drag: linear drag coefficient, 1/s (≥ 0), on the velocity relative to the air.
    """

    delay_s: float = 0.1
    attitude_tau_s: float = 0.08
    drag: float = 0.3

    def __post_init__(self) -> None:
        for name in ("delay_s", "attitude_tau_s", "drag"):
            _set(self, name, check_nonnegative)


@dataclass(frozen=True)
class WindParams(ParamsMixin):
    """Mean wind in a seeded direction plus an Ornstein–Uhlenbeck gust per axis (Q §IV: up to 10 km/h).

    Attributes:
        wind_mean_kmh: mean wind speed, km/h (≥ 0).
        wind_gust_std_kmh: stationary std of the gust per axis, km/h (≥ 0).
        wind_tau_s: gust correlation time, s (> 0).
        wind_max_kmh: the wind speed is clipped to this, km/h (> 0).
    """

    wind_mean_kmh: float = 5.0
    wind_gust_std_kmh: float = 2.5
    wind_tau_s: float = 2.0
    wind_max_kmh: float = 10.0

    def __post_init__(self) -> None:
        _set(self, "wind_mean_kmh", check_nonnegative)
        _set(self, "wind_gust_std_kmh", check_nonnegative)
        _set(self, "wind_tau_s", check_positive)
        _set(self, "wind_max_kmh", check_positive)


@dataclass(frozen=True)
class VIOErrorParams(ParamsMixin):
    """Errors of the visual-inertial-odometry estimate (Q §IV, Table I: jumps caused F1–F4).

    Attributes:
        pos_noise_std: white position noise, m (≥ 0).
        vel_noise_std: white velocity noise, m/s (≥ 0).
        drift_std: position drift random walk, m/√s (≥ 0).
        jump_rate_hz: Poisson rate of estimate jumps, 1/s (≥ 0).
        jump_rate_near_hz: the rate while the true position is within ``jump_near_m`` of the safe-set
            boundary, 1/s (≥ 0; Q §IV: cones near the obstacle flew in the rotor wash).
        jump_near_m: distance to the boundary that counts as near, m (≥ 0).
        jump_small_m: range ``(lo, hi)`` of ordinary jumps, log-uniform, m (``0 < lo ≤ hi``).
        jump_large_prob: probability that a jump is large, in [0, 1].
        jump_large_m: range ``(lo, hi)`` of large jumps, uniform, m (``0 < lo ≤ hi``).
        jump_recovery_s: decay time of a jump's offset as the VIO re-localises, s (> 0; ``inf``:
            permanent).
    """

    pos_noise_std: float = 0.01
    vel_noise_std: float = 0.02
    drift_std: float = 0.02
    jump_rate_hz: float = 0.05
    jump_rate_near_hz: float = 0.4
    jump_near_m: float = 1.0
    jump_small_m: tuple[float, float] = (0.02, 0.3)
    jump_large_prob: float = 0.15
    jump_large_m: tuple[float, float] = (0.5, 1.5)
    jump_recovery_s: float = 3.0

    def __post_init__(self) -> None:
        for name in (
            "pos_noise_std",
            "vel_noise_std",
            "drift_std",
            "jump_rate_hz",
            "jump_rate_near_hz",
            "jump_near_m",
        ):
            _set(self, name, check_nonnegative)
        _set(self, "jump_small_m", _range)
        _set(self, "jump_large_prob", _probability)
        _set(self, "jump_large_m", _range)
        _set(self, "jump_recovery_s", _positive_or_inf)


@dataclass(frozen=True)
class SafeSetParams(ParamsMixin):
    """The virtual obstacle: superellipsoid safe set and ECBF gains (Q eq. 3, eq. 1; public code values).

    Attributes:
        obstacle: obstacle centre ``(o_x, o_y)``, m (finite).
        a1, a2: superellipsoid half-sizes along x and y, m (> 0).
        d_s: safety buffer for the vehicle's size and tracking error (Q appendix), dimensionless (> 0).
        buffer_m: the part of the buffer that is the vehicle body: ``collision`` is a penetration of
            the boundary ``h = 0`` by more than this, m (≥ 0; *proposed*).
        ecbf_gains: ECBF gain vector ``K = (K0, K1)`` (> 0, real poles checked by the shield's
            ``Barrier``); flight values of the public code (simulation: ``(6, 8)``).
    """

    obstacle: tuple[float, float] = (0.0, 0.0)
    a1: float = 1.0
    a2: float = 1.0
    d_s: float = 1.0
    buffer_m: float = 0.35
    ecbf_gains: tuple[float, float] = (3.0, 4.0)

    def __post_init__(self) -> None:
        _set(self, "obstacle", _pair(check_finite))
        for name in ("a1", "a2", "d_s"):
            _set(self, name, check_positive)
        _set(self, "buffer_m", check_nonnegative)
        _set(self, "ecbf_gains", _pair(check_positive))


@dataclass(frozen=True)
class NominalParams(ParamsMixin):
    """The goal-seeking nominal controller (Q §II; docs/envs/quadrotor.md).

    ``v_d = K_n0 (p − goal) + v_detour`` capped at ``nominal_v_max``; ``u = K_n1 (v − v_d)`` capped at
    ``nominal_u_max``; ``v_detour`` is :func:`~safe_envs.quadrotor.model.detour_velocity` with
    ``nominal_detour_speed``. The default gains are stronger than the flight code's ``K_n = [−0.1, −0.2]``:
    with this plant's drag and wind, those never bring the vehicle within ``goal_radius`` of the goal.

    Attributes:
        nominal_gains: ``(K_n0, K_n1)``, 1/s (finite; negative for a stable loop).
        nominal_v_max: cap on ``|v_d|``, m/s (> 0).
        nominal_u_max: cap on ``|u|``, m/s² (> 0; Q §II: 1 m/s²).
        nominal_detour_speed: speed of the tangential term that takes the vehicle round the obstacle
            while the goal is behind it (:func:`~safe_envs.quadrotor.model.detour_velocity`), m/s
            (≥ 0; 0: Q's plain controller, which stops at rest on a flat face for some goals).
    """

    nominal_gains: tuple[float, float] = (-0.8, -1.5)
    nominal_v_max: float = 1.5
    nominal_u_max: float = 1.0
    nominal_detour_speed: float = 0.5

    def __post_init__(self) -> None:
        _set(self, "nominal_gains", _pair(check_finite))
        _set(self, "nominal_v_max", check_positive)
        _set(self, "nominal_u_max", check_positive)
        _set(self, "nominal_detour_speed", check_nonnegative)


_GROUPS: dict[str, type] = {
    "vehicle": QuadrotorParams,
    "wind": WindParams,
    "vio": VIOErrorParams,
    "safe_set": SafeSetParams,
    "nominal": NominalParams,
}

FLAT_PARAMS: dict[str, str] = {
    f.name: group for group, cls in _GROUPS.items() for f in dataclasses.fields(cls)
}
"""Flat keyword name → the :class:`QuadrotorVIOParams` group that holds it."""


@dataclass(frozen=True)
class QuadrotorVIOParams(ParamsMixin):
    """Every physical and controller parameter of QuadrotorVIO-v2, grouped.

    Attributes:
        vehicle: attitude delay and lag, drag (:class:`QuadrotorParams`).
        wind: mean wind and gusts (:class:`WindParams`).
        vio: estimate noise, drift and jumps (:class:`VIOErrorParams`).
        safe_set: obstacle, superellipsoid and ECBF gains (:class:`SafeSetParams`).
        nominal: the nominal controller (:class:`NominalParams`).

    Example:
        >>> p = QuadrotorVIOParams().with_flat({"drag": 0.5, "wind_mean_kmh": 8.0})
        >>> p.vehicle.drag, p.wind.wind_mean_kmh, p.flat()["delay_s"]
        (0.5, 8.0, 0.1)
        >>> QuadrotorVIOParams().with_flat(p.flat()) == p
        True
        >>> QuadrotorVIOParams().with_(vehicle={"drag": 0.5}, wind={"wind_mean_kmh": 8.0}) == p
        True
    """

    vehicle: QuadrotorParams = field(default_factory=QuadrotorParams)
    wind: WindParams = field(default_factory=WindParams)
    vio: VIOErrorParams = field(default_factory=VIOErrorParams)
    safe_set: SafeSetParams = field(default_factory=SafeSetParams)
    nominal: NominalParams = field(default_factory=NominalParams)

    def __post_init__(self) -> None:
        for group, cls in _GROUPS.items():
            value = getattr(self, group)
            if not isinstance(value, cls):
                raise TypeError(f"{group} must be a {cls.__name__}, got {value!r} ({type(value).__name__})")

    def with_flat(self, overrides: Mapping[str, Any]) -> QuadrotorVIOParams:
        """A copy with the named fields (flat keyword names, :data:`FLAT_PARAMS`) replaced.

        Raises:
            TypeError: a name is not a parameter (the message lists the allowed ones).
            ValueError, TypeError: a value is invalid (from the group's validation).
        """
        unknown = set(overrides) - set(FLAT_PARAMS)
        if unknown:
            raise TypeError(
                f"QuadrotorVIOParams got unknown parameters {sorted(unknown)}; allowed: {sorted(FLAT_PARAMS)}"
            )
        changes: dict[str, Any] = {}
        for group in _GROUPS:
            sub = {k: v for k, v in overrides.items() if FLAT_PARAMS[k] == group}
            if sub:
                changes[group] = replace_params(getattr(self, group), sub, where=group)
        return dataclasses.replace(self, **changes)

    def flat(self) -> dict[str, Any]:
        """All fields by their flat keyword names."""
        return {
            f.name: getattr(getattr(self, group), f.name)
            for group, cls in _GROUPS.items()
            for f in dataclasses.fields(cls)
        }

    def idealised(self) -> QuadrotorVIOParams:
        """A copy with every field effect off: no delay, lag, drag, wind, estimate noise, drift or jump rate.

        The plant is then exactly the shield's double integrator under a zero-order hold. Scripted jumps
        (``reset(options={"inject_jumps": ...})``) still apply.
        """
        return self.with_flat(
            {
                "delay_s": 0.0,
                "attitude_tau_s": 0.0,
                "drag": 0.0,
                "wind_mean_kmh": 0.0,
                "wind_gust_std_kmh": 0.0,
                "pos_noise_std": 0.0,
                "vel_noise_std": 0.0,
                "drift_std": 0.0,
                "jump_rate_hz": 0.0,
                "jump_rate_near_hz": 0.0,
            }
        )
