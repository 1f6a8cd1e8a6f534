"""Seeded two-obstacle layouts of the 90° turn, for comparing SSTTR and MSTTR (T §4.6.1; layouts ours).

T §4.6.1 tests one 90° turn "in the presence of two obstacles" and shows (T Fig. 4.2) the SSTTR with
an ECBF on the tractor colliding "with obstacles at the corner of the trailer", while the MSTTR with
multiple CBFs passes (T Fig. 4.4). T gives the obstacle positions only in its figures; one layout
decides little, so :func:`turn_layout` draws many, each from its own seed:

* the reference is that of :func:`~safe_envs.tractor_trailer.courses.turn_course` (3 m/s; straight
  for 8 s, the steering ramps to ≈ 0.209 rad and holds — the 11.8 m-radius arc — and ramps back by
  ≈ 16.2 s; then straight north);
* obstacle 1 sits on the reference at time ``t1 ~ U(6, 12) s`` (the last 6 m of the entry straight,
  the ramp-in and the arc), obstacle 2 at ``t2 = t1 + U(2.5, 5) s`` (7.5–15 m further along the
  path), cut at 16.5 s (the end of the ramp-out);
* each is shifted across the path by ``U(−1.5, 1.5) m`` (positive: to the left, the inside of the
  turn) — "on and near the reference path", as T's obstacles sit on it.

At ``t ≥ 6 s`` an obstacle is at least 18 m along the path from the reference start, so no layout
starts in collision or inside a barrier. The layouts are absolute positions (m) computed on the
``"multi"`` reference; the ``"single"`` reference traces the same path to within 0.005 m.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np

from safe_envs.tractor_trailer.courses import Course, turn_course
from safe_envs.tractor_trailer.kinematics import TS

__all__ = ["FIRST_TIME_S", "GAP_S", "LAST_TIME_S", "OFFSET_M", "turn_layout", "with_obstacles"]

FIRST_TIME_S = (6.0, 12.0)  # s, range of the first obstacle's reference time
GAP_S = (2.5, 5.0)  # s, range of the time (at 3 m/s: 7.5–15 m) from the first to the second
LAST_TIME_S = 16.5  # s, latest reference time of the second obstacle
OFFSET_M = 1.5  # m, largest shift across the path (either side)


@lru_cache(maxsize=1)
def _turn_reference() -> np.ndarray:
    """The ``"multi"`` turn reference states (read-only; computed once)."""
    X = turn_course("multi").ref_states.copy()
    X.flags.writeable = False
    return X


def turn_layout(seed: int) -> np.ndarray:
    """The two obstacle centres ``(2, 2)`` (m) of turn layout ``seed`` (module docstring).

    Args:
        seed: a non-negative int; ``np.random.default_rng(seed)`` draws ``t1``, the gap and the two
            offsets, in that order.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    t1 = float(rng.uniform(*FIRST_TIME_S))
    t2 = min(t1 + float(rng.uniform(*GAP_S)), LAST_TIME_S)
    offsets = rng.uniform(-OFFSET_M, OFFSET_M, 2)
    X = _turn_reference()
    out = np.zeros((2, 2))
    for j, (t, off) in enumerate(zip((t1, t2), offsets, strict=True)):
        k = round(t / TS)
        th = X[k, 4]  # heading θ of the "multi" reference
        out[j] = X[k, :2] + off * np.array([-np.sin(th), np.cos(th)])
    return out


def with_obstacles(course: Course, obstacles: np.ndarray) -> Course:
    """``course`` with its obstacles replaced by ``obstacles`` (``(K, 2)`` m, the same count ``K``).

    The env's safety model has one barrier per obstacle and body, so the count must not change. Use:
    ``env.unwrapped.course = with_obstacles(env.unwrapped.course, turn_layout(seed))`` before
    ``reset`` (the turn scenario keeps its course across resets).
    """
    obs = np.asarray(obstacles, dtype=float)
    if obs.shape != course.obstacles.shape or not np.all(np.isfinite(obs)):
        raise ValueError(
            f"obstacles must be finite with shape {course.obstacles.shape} (the course's), got {obs.shape}"
        )
    return dataclasses.replace(course, obstacles=obs.copy(), n_real=len(obs))
