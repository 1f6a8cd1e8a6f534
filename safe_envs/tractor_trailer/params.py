"""The parameters of :class:`~safe_envs.tractor_trailer.env.TractorTrailerEnv`, one frozen dataclass."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from safe_envs.core import ParamsMixin, check_bool, check_choice, check_nonnegative, check_positive
from safe_envs.tractor_trailer.geometry import OBSTACLE_RADIUS
from safe_envs.tractor_trailer.kinematics import STEERING_MODES
from safe_envs.tractor_trailer.safety_model import K1_CASCADE, K1_SSTTR_ECBF, K2_CASCADE

__all__ = ["MAX_OBSTACLES", "TractorTrailerParams"]

MAX_OBSTACLES = 16  # obstacles of a procedural course, at most


def _gains(name: str, value: Any) -> tuple[float, ...] | None:
    if value is None:
        return None
    if not isinstance(value, tuple | list | np.ndarray):
        raise TypeError(f"{name} must be a sequence of gains (1/s) or None, got {value!r}")
    return tuple(check_positive(f"{name}[{i}]", k) for i, k in enumerate(value))


@dataclass(frozen=True)
class TractorTrailerParams(ParamsMixin):
    """Model, shield and episode parameters of :class:`TractorTrailerEnv` (validated on construction).

    Attributes:
        steering: ``"multi"`` (MSTTR), ``"single"`` (SSTTR of T §4.6.1, inputs ``[a, tan δ1]``, the
            default single-steering model) or ``"single_rate"`` (SSTTR with ``δ1`` a state, inputs
            ``[a, ω1]``); see :mod:`safe_envs.tractor_trailer.kinematics`.
        shielded_bodies: ``"both"`` or ``"tractor"``; ``None``: both (multi), tractor (single).
        barrier_form: ``"hocbf"`` (cascade, T eq. 4.34) or ``"ecbf"``; ``None``: hocbf (multi), ecbf
            (single).
        tractor_gains: class-K gains of the tractor barriers (1/s); ``None``: ``K1 = [1, 2, 2]``
            (multi, T §4.6) or ``K1' = [1, 2]`` (single, T §4.6.1).
        trailer_gains: same for the trailer; ``None``: ``K2 = [4, 4]`` (T §4.6).
        n_obstacles: obstacles of a procedural course, ``1 … 16`` (the turn has 2, the clutter 8).
        obstacle_radius: obstacle disc radius for collisions, m.
        terminate_on_collision: end the episode on collision.
        collision_penalty: reward penalty on a collision step (≥ 0).
        extra_time_s: time limit after the course's goal time, s.
        duration_s: episode length in seconds; ``None``: goal time + ``extra_time_s``.
        steering_stops: clip ``δ1, δ2`` at ``±0.784 rad`` in the plant (T Table 4.1).
        normalize_action: actions in ``[-1, 1]`` (fractions of the bounds), else physical units.
    """

    steering: str = "multi"
    shielded_bodies: str | None = None
    barrier_form: str | None = None
    tractor_gains: tuple[float, ...] | None = None
    trailer_gains: tuple[float, ...] | None = None
    n_obstacles: int = 8
    obstacle_radius: float = OBSTACLE_RADIUS
    terminate_on_collision: bool = True
    collision_penalty: float = 10.0
    extra_time_s: float = 15.0
    duration_s: float | None = None
    steering_stops: bool = True
    normalize_action: bool = True

    def __post_init__(self) -> None:
        check_choice("steering", self.steering, STEERING_MODES)
        check_choice("shielded_bodies", self.shielded_bodies, (None, "both", "tractor"))
        check_choice("barrier_form", self.barrier_form, (None, "hocbf", "ecbf"))
        object.__setattr__(self, "tractor_gains", _gains("tractor_gains", self.tractor_gains))
        object.__setattr__(self, "trailer_gains", _gains("trailer_gains", self.trailer_gains))
        n = self.n_obstacles
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 1 <= n <= MAX_OBSTACLES:
            raise ValueError(f"n_obstacles must be an int in [1, {MAX_OBSTACLES}], got {n!r}")
        object.__setattr__(self, "n_obstacles", int(n))
        for name in ("obstacle_radius", "extra_time_s"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        object.__setattr__(
            self, "collision_penalty", check_nonnegative("collision_penalty", self.collision_penalty)
        )
        if self.duration_s is not None:
            object.__setattr__(self, "duration_s", check_positive("duration_s", self.duration_s))
        for name in ("terminate_on_collision", "steering_stops", "normalize_action"):
            object.__setattr__(self, name, check_bool(name, getattr(self, name)))

    @property
    def bodies(self) -> str:
        """The shielded bodies, defaults resolved."""
        return self.shielded_bodies or ("both" if self.steering == "multi" else "tractor")

    @property
    def form(self) -> str:
        """The barrier form, defaults resolved."""
        return self.barrier_form or ("hocbf" if self.steering == "multi" else "ecbf")

    @property
    def gains(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Tractor and trailer gains, defaults resolved."""
        tractor = self.tractor_gains
        if tractor is None:
            tractor = K1_CASCADE if self.steering == "multi" else K1_SSTTR_ECBF
        return tractor, K2_CASCADE if self.trailer_gains is None else self.trailer_gains
