"""ACC's state as an explicit value, and its random and history hooks as functions of (state, rng, params).

:class:`ACCState` holds the state of a batch of ``B`` ACC ego/lead pairs in arrays (a single env is the
batch of one, :attr:`safe_envs.acc.ACCEnv.state`), as gymnax's ``EnvState`` or Gymnasium's ``FuncEnv``
state: the true plant state, the lead's last acceleration and its seeded manoeuvres. What draws from a
sub-env's generator or reads its history is a function here, called by the single env
(:class:`~safe_envs.acc.env.ACCEnv`) and by the batched one (:class:`~safe_envs.acc.vector.ACCVectorEnv`)
alike, in the same order per sub-env:

* :func:`sample_start` — the start ``[p, v, z]`` (fixed, or rejection-sampled from the generator);
* :func:`draw_lead_events` — the random lead's manoeuvres, drawn once at reset (*lazy profile*: the
  events ``[start, end)`` and their accelerations are kept, not the per-period profile, so the constant
  lead holds nothing and the random one a few hundred bytes; :func:`lead_command` reads the commanded
  acceleration of a period from them);
* :func:`noisy_estimate` — the state estimate with Gaussian noise on ``[p, v, z]``;
* :func:`lead_accel_lower_bound` — ``â_L``, the lower bound on the lead's acceleration over the coming
  period, from its last acceleration.

The physics (:mod:`safe_envs.acc.plant`) is already a function of the plant state.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from safe_envs.acc.plant import LEAD_ACCEL_RANGE

__all__ = [
    "BENCHMARK_START",
    "NO_EVENT",
    "START_RANGES",
    "ACCState",
    "LeadEvents",
    "draw_lead_events",
    "lead_accel_lower_bound",
    "lead_acceleration_profile",
    "lead_command",
    "max_lead_events",
    "noisy_estimate",
    "sample_start",
]

BENCHMARK_START = (0.0, 20.0, 100.0)
"""The benchmark's start ``[p, v, z]`` (m, m/s, m; Ames et al. 2014)."""

START_RANGES = ((15.0, 25.0), (60.0, 120.0))
"""The uniform ranges of the random start's speed ``v`` (m/s) and gap ``z`` (m)."""

MAX_START_DRAWS = 1000
"""The most rejection-sampling draws of a random start."""

NO_EVENT = np.iinfo(np.int32).max
"""``start = end`` of the padding after a sub-env's last lead event (a period no episode reaches)."""

_FIRST_EVENT = (50, 200)  # periods: the first event starts in [50, 200)
_LENGTH = (25, 150)  # periods an event lasts
_GAP = (50, 250)  # periods between events


class LeadEvents(NamedTuple):
    """The random lead's manoeuvres of ``B`` sub-envs, ``K`` slots each (rows padded with :data:`NO_EVENT`).

    Event ``k`` of sub-env ``b`` commands ``accel[b, k]`` (m/s²) over the periods ``start[b, k] ≤ t <
    end[b, k]``; events are sorted and disjoint; ``current[b]`` is the index of the event in progress
    or the next one (it only moves forward, by :func:`lead_command`). Between events the command is 0.
    """

    start: np.ndarray
    """``(B, K)`` int32: first period of each event."""
    end: np.ndarray
    """``(B, K)`` int32: first period after each event."""
    accel: np.ndarray
    """``(B, K)`` float64: commanded acceleration of each event, m/s²."""
    current: np.ndarray
    """``(B,)`` int32: each sub-env's event in progress or next."""


class ACCState(NamedTuple):
    """The state of ``B`` ACC ego/lead pairs (the single env: ``B = 1``); arrays over the batch.

    The period count ``t`` is the template's (:attr:`safe_envs.core.SafeEnv.step_index` counts calls;
    the period of the episode is kept by the template), so it is not repeated here.
    """

    x: np.ndarray
    """``(B, 3)``: ``[p, v, z]`` — ego position (m), ego speed (m/s), gap to the lead (m)."""
    v_lead: np.ndarray
    """``(B,)``: lead speed, m/s."""
    a_lead: np.ndarray
    """``(B,)``: the lead's acceleration over the last period (after the plant's rules), m/s²."""
    a_lower: np.ndarray
    """``(B,)``: ``â_L`` (m/s², :func:`lead_accel_lower_bound`) of the random lead's model, else 0."""
    lead: LeadEvents | None
    """The random lead's manoeuvres; ``None`` for the constant lead (which holds nothing)."""

    @property
    def nbytes(self) -> int:
        """Bytes of the state's arrays."""
        arrays = [self.x, self.v_lead, self.a_lead, self.a_lower]
        if self.lead is not None:
            arrays += list(self.lead)
        return sum(a.nbytes for a in arrays)

    @classmethod
    def zeros(cls, batch: int, lead_slots: int | None) -> ACCState:
        """A state of ``batch`` sub-envs, all zero, with ``lead_slots`` event slots each (``None``: the
        constant lead, no events)."""
        lead = None
        if lead_slots is not None:
            lead = LeadEvents(
                np.full((batch, lead_slots), NO_EVENT, np.int32),
                np.full((batch, lead_slots), NO_EVENT, np.int32),
                np.zeros((batch, lead_slots)),
                np.zeros(batch, np.int32),
            )
        return cls(np.zeros((batch, 3)), np.zeros(batch), np.zeros(batch), np.zeros(batch), lead)


def sample_start(
    rng: np.random.Generator, randomize: bool, is_safe: Callable[[np.ndarray], bool]
) -> np.ndarray:
    """The start ``[p, v, z]`` (m, m/s, m), shape ``(3,)``.

    ``randomize=False``: :data:`BENCHMARK_START`, no draw. ``randomize=True``: ``v ~ U(15, 25)``, ``z ~
    U(60, 120)`` (:data:`START_RANGES`, in that order from ``rng``), redrawn until ``is_safe(x)``
    (every reported and defended barrier ``≥ 0``: a start outside the safe set would count as violated
    whatever the shield does); ``RuntimeError`` after :data:`MAX_START_DRAWS` draws.
    """
    if not randomize:
        return np.array(BENCHMARK_START)
    (v_lo, v_hi), (z_lo, z_hi) = START_RANGES
    for _ in range(MAX_START_DRAWS):
        v, z = rng.uniform(v_lo, v_hi), rng.uniform(z_lo, z_hi)
        x = np.array([0.0, v, z])
        if is_safe(x):
            return x
    raise RuntimeError(
        f"no safe start in {MAX_START_DRAWS} draws; check the start ranges"
    )  # pragma: no cover


def max_lead_events(n_steps: int) -> int:
    """The most random-lead events that start in an episode of ``n_steps`` periods: the first starts
    at period 50 or later and each next one at least 25 + 50 periods after the previous one."""
    first, spacing = _FIRST_EVENT[0], _LENGTH[0] + _GAP[0]
    return 0 if n_steps <= first else (n_steps - 1 - first) // spacing + 1


def draw_lead_events(
    rng: np.random.Generator, n_steps: int, kind: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lead's manoeuvres over ``n_steps`` periods: ``(start, end, accel)``, one entry per event.

    ``kind="constant"``: none, no draw. ``kind="random"`` (*proposed*): events of ``U(−3, 1.5)`` m/s²
    (:data:`~safe_envs.acc.plant.LEAD_ACCEL_RANGE`) lasting 25–149 periods, separated by 50–249
    periods, the first starting at period 50–199; the acceleration jumps at an event's start and end
    (no jerk bound). The draws from ``rng``: the first start, then per event its length, acceleration
    and the gap to the next, while the next start is before ``n_steps``. ``end`` is at most ``n_steps + 1``.
    """
    starts: list[int] = []
    ends: list[int] = []
    accels: list[float] = []
    if kind == "random":
        t = int(rng.integers(*_FIRST_EVENT))
        while t < n_steps:
            length = int(rng.integers(*_LENGTH))
            starts.append(t)
            ends.append(min(t + length, n_steps + 1))
            accels.append(float(rng.uniform(*LEAD_ACCEL_RANGE)))
            t += length + int(rng.integers(*_GAP))
    return np.array(starts, np.int32), np.array(ends, np.int32), np.array(accels)


def lead_acceleration_profile(rng: np.random.Generator, n_steps: int, kind: str) -> np.ndarray:
    """Lead acceleration per control period (m/s²), ``n_steps + 1`` entries: the events of
    :func:`draw_lead_events` (the same draws) written out period by period (zero for ``"constant"``).
    The envs keep the events only (:class:`LeadEvents`); this is the profile they command."""
    acc = np.zeros(n_steps + 1)
    for s, e, a in zip(*(c.tolist() for c in draw_lead_events(rng, n_steps, kind)), strict=True):
        acc[s:e] = a
    return acc


def lead_command(start: Any, end: Any, accel: Any, t: Any) -> tuple[Any, Any]:
    """``(a, over)``: the commanded lead acceleration (m/s²) in period ``t`` for the event ``[start, end)``
    of acceleration ``accel`` — the sub-env's current event, :attr:`LeadEvents.current` — ``accel``
    inside it, else 0; and whether that event is over after period ``t`` (then ``current`` moves to the
    next). Python numbers (the single env) give Python numbers, arrays arrays, element by element the same.
    """
    inside = (start <= t) & (t < end)
    if inside.__class__ is bool:
        return (accel if inside else 0.0), t + 1 >= end
    return np.where(inside, accel, 0.0), t + 1 >= end


def noisy_estimate(x: np.ndarray, rng: np.random.Generator, noise_std: float) -> np.ndarray:
    """The state estimate of one sub-env: its true model state ``x`` (``[p, v, z]`` or ``[p, v, z,
    v_lead]``) plus ``N(0, noise_std²)`` noise on ``[p, v, z]`` (three draws from ``rng``; m, m/s, m)."""
    noise = rng.normal(0.0, noise_std, 3)
    return x + np.concatenate([noise, np.zeros(x.size - 3)])


def lead_accel_lower_bound(a_lead: Any, lead_brake: float, jerk_bound: float | None, dt: float) -> Any:
    """``â_L`` (m/s²): the lower bound on the lead's acceleration over the coming period — ``−b_L``
    (``lead_brake = b_L ≥ 0``, any jerk) or, with a jerk bound ``J`` (m/s³), ``max(a_L − J dt, −b_L)``
    from its last acceleration ``a_lead`` over a period ``dt`` (s). A float gives a float, an array an array."""
    if isinstance(a_lead, np.ndarray):
        if jerk_bound is None:
            return np.full(a_lead.shape, -lead_brake)
        return np.maximum(a_lead - jerk_bound * dt, -lead_brake)
    if jerk_bound is None:
        return -lead_brake
    return max(a_lead - jerk_bound * dt, -lead_brake)
