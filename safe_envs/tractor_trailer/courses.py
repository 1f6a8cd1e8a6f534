"""Scenarios: reference trajectories and obstacle layouts (turn, clutter, seeded procedural courses).

T §4.6.1–4.6.2 describe a 90° turn with two obstacles and a cluttered environment; their geometry is
given only in figures, so the layouts here are ours (docs/envs/tractor_trailer.md). Every reference is
generated the way T §4.5.3 assumes: a reference input sequence applied to the model (T eq. 4.41),
integrated with :func:`~safe_envs.tractor_trailer.kinematics.plant_step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from safe_envs.tractor_trailer.kinematics import L1, TS, plant_step, ttr_spec
from safe_envs.tractor_trailer.safety_model import D1

__all__ = [
    "FAR",
    "MIN_CORRIDOR_RADIUS",
    "SCENARIOS",
    "Course",
    "clutter_course",
    "random_course",
    "random_courses",
    "turn_course",
]

SCENARIOS = ("turn", "clutter", "course")
FAR = 1.0e4  # where padding obstacles live, m
MIN_CORRIDOR_RADIUS = 5.0  # m, procedural corridors must be at least this drivable


@dataclass(frozen=True)
class Course:
    """A scenario instance: reference trajectory, obstacles and start state.

    Attributes:
        name: scenario name.
        ref_states: ``(T, n)`` reference states (the reference inputs applied to the model, RK4).
        ref_inputs: ``(T−1, m)`` reference inputs.
        obstacles: ``(K, 2)`` obstacle centres (m); padding obstacles sit at ``FAR``.
        n_real: number of real (non-padding) obstacles.
        goal_index: reference index of the goal; the goal is reached within ``goal_radius`` of it.
        x0: initial plant state.
        corridor: ``(M, 2)`` polyline of a collision-free corridor centre (procedural courses) or empty.
    """

    name: str
    ref_states: np.ndarray
    ref_inputs: np.ndarray
    obstacles: np.ndarray
    n_real: int
    goal_index: int
    x0: np.ndarray
    corridor: np.ndarray

    def reference_window(self, t: int, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """Reference states ``(N+1, n)`` and inputs ``(N, m)`` from time index ``t`` (held at the end)."""
        Xr, Ur = self.ref_states, self.ref_inputs
        ix = np.minimum(np.arange(t, t + horizon + 1), len(Xr) - 1)
        iu = np.minimum(np.arange(t, t + horizon), len(Ur) - 1)
        return Xr[ix], Ur[iu]

    def arc_length(self) -> np.ndarray:
        """Cumulative arc length (m) of the tractor's reference path at every reference index."""
        return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(self.ref_states[:, :2], axis=0).T))])


def _reference(delta1: np.ndarray, v_ref: float, steering: str) -> tuple[np.ndarray, np.ndarray]:
    """Apply the reference inputs (ω1 = Δδ1/Ts, J = a = ω2 = 0) from rest pose at speed ``v_ref``."""
    X, U = _references([delta1], np.array([v_ref]), steering)
    return X[0], U[0]


def _references(
    delta1s: list[np.ndarray], v_refs: np.ndarray, steering: str
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """:func:`_reference` of ``B`` steering programs at once (their own lengths ``T_b``): the plants are
    integrated side by side, as the columns of one ``(n, B)`` state (:func:`plant_step` batches
    elementwise), the shorter programs held at their last angle past their end (steps no one keeps)."""
    spec = ttr_spec(steering)
    n, m, i = spec.n, spec.m, spec.idx
    B = len(delta1s)
    lengths = [d.size for d in delta1s]
    T = max(lengths)
    D = np.stack([np.concatenate([d, np.full(T - d.size, d[-1])]) for d in delta1s])  # (B, T)
    U = np.zeros((T - 1, m, B))
    has_delta = "delta1" in i
    if has_delta:
        U[:, 1] = (np.diff(D, axis=1) / TS).T
        for d in delta1s:
            worst = float(np.max(np.abs(np.diff(d) / TS), initial=0.0))
            if worst > spec.u_max[1] + 1e-9:
                raise ValueError(
                    f"reference steering rate {worst} rad/s exceeds the omega1 bound {spec.u_max[1]} rad/s"
                )
    else:  # "single": the angle itself is the input (as tan δ1), held over each period
        U[:, 1] = np.tan(0.5 * (D[:, :-1] + D[:, 1:])).T
    X = np.zeros((T, n, B))
    X[0, i["v"]] = v_refs
    if has_delta:
        X[0, i["delta1"]] = D[:, 0]
    for k in range(T - 1):
        X[k + 1] = plant_step(X[k], U[k], steering, substeps=8, steering_stops=False)
        if has_delta:
            X[k + 1, i["delta1"]] = D[:, k + 1]  # exact (linear ramp), removes round-off
    Xs = [np.ascontiguousarray(X[: lengths[b], :, b]) for b in range(B)]
    Us = [np.ascontiguousarray(U[: lengths[b] - 1, :, b]) for b in range(B)]
    return Xs, Us


def _delta_program(pieces: list[tuple[float, float]], ramp_rate: float = 0.1) -> np.ndarray:
    """Steering-angle profile: ``[(hold_s, delta)]``, linear ramps at ``ramp_rate`` rad/s in between."""
    out = [0.0]
    for hold, delta in pieces:
        cur = out[-1]
        steps = math.ceil(abs(delta - cur) / (ramp_rate * TS) - 1e-9)
        out += list(np.linspace(cur, delta, steps + 1)[1:]) if steps else []
        out += [delta] * round(hold / TS)
    return np.asarray(out)


def _normal(X: np.ndarray, k: int, steering: str) -> np.ndarray:
    """Unit normal (to the left) of the reference heading at index ``k``."""
    th = X[k, ttr_spec(steering).idx["theta"]]
    return np.array([-math.sin(th), math.cos(th)])


def _pad(obstacles: np.ndarray, count: int) -> np.ndarray:
    """``obstacles`` followed by far-away padding obstacles, ``count`` rows in all."""
    out = np.array([[FAR + 100.0 * k, FAR] for k in range(count)], dtype=float)
    out[: len(obstacles)] = obstacles
    return out


def _initial_state(
    X: np.ndarray, steering: str, offset: tuple[float, float] = (-2.0, -1.5), heading: float = 0.15
) -> np.ndarray:
    """The reference start pose shifted by ``offset`` (m) and turned by ``heading`` (rad)."""
    i = ttr_spec(steering).idx
    x0 = X[0].copy()
    x0[0] += offset[0]
    x0[1] += offset[1]
    x0[i["theta"]] += heading
    return x0


@lru_cache(maxsize=4)
def _turn_delta() -> float:
    """Steering angle of the turn's hold phase that makes the reference heading change exactly 90°."""
    from scipy.optimize import brentq

    def heading(delta: float) -> float:
        X, _ = _reference(_delta_program([(8.0, 0.0), (4.0, delta), (12.0, 0.0)]), 3.0, "single_rate")
        return float(X[-1, 3] - math.pi / 2)

    return float(brentq(heading, 0.05, 0.5, xtol=1e-12))


_TURN_OBSTACLE_TIMES = (10.5, 13.5)  # s along the reference, inside the turn's hold phase (10–14 s)
_TURN_OBSTACLE_OFFSET = 0.0  # m to the left of the reference path


def turn_course(steering: str = "multi") -> Course:
    """90° left turn with two obstacles on the reference path (T §4.6.1; geometry ours).

    Reference: 3 m/s; straight for 8 s (24 m), δ1 ramps at 0.1 rad/s to the angle that gives exactly
    90° (≈ 0.209 rad, radius ≈ 11.8 m), holds 4 s, ramps back, then straight north (goal at 30 s).
    Obstacles: on the reference path at t = 10.5 s and t = 13.5 s, inside the turn — the tractor swings
    out around each, the trailer off-tracks inwards towards it. Start: 2 m behind, 1.5 m right of the
    reference start, heading +0.15 rad.
    """
    delta = _turn_delta()
    prog = _delta_program([(8.0, 0.0), (4.0, delta), (45.0, 0.0)])
    X, U = _reference(prog, 3.0, steering)
    obs: list[np.ndarray] = []
    for t in _TURN_OBSTACLE_TIMES:
        k = round(t / TS)
        obs.append(X[k, :2] + _TURN_OBSTACLE_OFFSET * _normal(X, k, steering))
    goal = round(30.0 / TS)
    return Course("turn", X, U, np.array(obs), 2, goal, _initial_state(X, steering), np.zeros((0, 2)))


def clutter_course(steering: str = "multi") -> Course:
    """Eight obstacles on a gentle S-shaped reference leaving narrow gaps (T §4.6.2; geometry ours).

    Reference: 2.5 m/s; straight 6 s, left curve (δ1 = 0.1 rad, radius 25 m) 6 s, straight 4 s, right
    curve 6 s, straight. Obstacles at reference arc lengths (m) with lateral offsets (m, + = left):
    20 (+0.6), gate at 42 (+5.4 and −5.6: 11 m between centres, i.e. 0.9 m of slack for the tractor
    barrier on each side of the gate centre), 62 (−0.6), 82 (+0.6), gate at 104 (+5.5, −5.5), 126 (−0.6).
    """
    prog = _delta_program([(6.0, 0.0), (6.0, 0.1), (4.0, 0.0), (6.0, -0.1), (60.0, 0.0)])
    X, U = _reference(prog, 2.5, steering)
    s_arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(X[:, :2], axis=0).T))])
    layout = [(20, 0.6), (42, 5.4), (42, -5.6), (62, -0.6), (82, 0.6), (104, 5.5), (104, -5.5), (126, -0.6)]
    obs: list[np.ndarray] = []
    for arc, off in layout:
        k = int(np.searchsorted(s_arc, arc))
        obs.append(X[k, :2] + off * _normal(X, k, steering))
    goal = int(np.searchsorted(s_arc, 145.0))
    return Course("clutter", X, U, np.array(obs), 8, goal, _initial_state(X, steering), np.zeros((0, 2)))


def _bump(s_arc: np.ndarray, first: float, last: float, flat: float = 4.0, ramp: float = 15.0) -> np.ndarray:
    """1 on ``[first − flat, last + flat]``, raised-cosine ramps of length ``ramp`` outside (C¹)."""
    d = np.maximum(np.maximum(first - s_arc, s_arc - last), 0.0)
    out = np.zeros_like(s_arc)
    out[d <= flat] = 1.0
    r = (d > flat) & (d < flat + ramp)
    out[r] = 0.5 * (1 + np.cos(math.pi * (d[r] - flat) / ramp))
    return out


def random_course(
    rng: np.random.Generator,
    steering: str = "multi",
    n_obstacles: int = 8,
    detour: float = 6.0,
    clearance: float = D1 + 0.5,
) -> Course:
    """A seeded procedural course (ours, docs/envs/tractor_trailer.md) with a verified collision-free corridor.

    T §4.5.2 assumes "there exists a collision-free path around the reference trajectory"; this
    generator constructs one and checks it.

    Reference: speed ``U(2.5, 4)`` m/s; 6 s straight, then random straights (3–6 s) and turns
    (|δ1| ∈ [0.06, 0.18] rad, 2–5 s hold; the direction keeps the heading within ±100° of the
    start) for ≥ 40 s, then 10 s straight. Obstacles: ``min(3, n_obstacles) … n_obstacles`` of them
    near the path (lateral offset ≤ 1.5 m), 16–34 m apart in arc length. Each obstacle gets a detour side; the
    corridor centre is the reference shifted ``detour`` metres to that side around the obstacle
    (raised-cosine ramps of 15 m). Obstacles closer than 40 m in arc length share the detour side
    (the later one is placed on the far side of the corridor). The corridor's distance to every
    obstacle is checked to be ≥ ``clearance`` (default ``d1 + 0.5`` m) and its turning radius to be
    ≥ ``MIN_CORRIDOR_RADIUS`` (5 m; the tractor's minimum is l1 / tan 0.784 = 2.5 m); courses that fail are
    re-drawn. Padding obstacles (at ``FAR``) fill the fixed count.

    Args:
        rng: the generator every random choice is drawn from (the env's ``np_random``).
        steering: one of :data:`~safe_envs.tractor_trailer.kinematics.STEERING_MODES`.
        n_obstacles: the fixed obstacle count ``K`` (≥ 1), padding included.
        detour: lateral shift of the corridor around an obstacle, m.
        clearance: least corridor-to-obstacle distance, m.
    """
    return random_courses([rng], steering, n_obstacles, detour, clearance)[0]


def _draw_program(rng: np.random.Generator) -> tuple[float, np.ndarray]:
    """The first draws of one try of :func:`random_course`: the reference speed and the steering program
    (the main part; ``_reference`` appends 40 s of straight)."""
    v_ref = float(rng.uniform(2.5, 4.0))
    pieces: list[tuple[float, float]] = [(6.0, 0.0)]
    heading, total = 0.0, 6.0
    while total < 40.0:
        if rng.random() < 0.4:
            hold = float(rng.uniform(3, 6))
            pieces.append((hold, 0.0))
            total += hold
        else:
            delta = float(rng.uniform(0.06, 0.18)) * (1 if rng.random() < 0.5 else -1)
            hold = float(rng.uniform(2, 5))
            turn = v_ref * math.tan(delta) / L1 * (hold + abs(delta) / 0.1)
            if abs(heading + turn) > math.radians(100):
                delta, turn = -delta, -turn
            heading += turn
            pieces += [(hold, delta), (0.0, 0.0)]
            total += hold + 2 * abs(delta) / 0.1
    pieces.append((10.0, 0.0))
    return v_ref, _delta_program(pieces)


def _place_obstacles(
    rng: np.random.Generator,
    X: np.ndarray,
    U: np.ndarray,
    goal: int,
    steering: str,
    n_obstacles: int,
    detour: float,
    clearance: float,
) -> Course | None:
    """The rest of one try of :func:`random_course` on its reference ``X, U``: obstacles, the corridor
    and its checks; ``None`` when the try is rejected (the caller draws again from ``rng``)."""
    pts = X[:, :2]
    s_arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    s_goal = s_arc[goal]
    want = int(rng.integers(min(3, n_obstacles), n_obstacles + 1))
    centres: list[float] = []
    offsets: list[float] = []
    sides: list[int] = []
    arc = float(rng.uniform(22.0, 30.0))
    while len(centres) < want and arc < s_goal - 25.0:  # detours end before the goal
        if sides and arc - centres[-1] < 40.0:
            side = sides[-1]
        else:
            side = 1 if rng.random() < 0.5 else -1
        centres.append(arc)
        sides.append(side)
        offsets.append(-side * float(rng.uniform(0.0, 1.5)))
        arc += float(rng.uniform(16.0, 34.0))
    if not centres:
        return None
    normals = np.stack(
        [-np.sin(X[:, ttr_spec(steering).idx["theta"]]), np.cos(X[:, ttr_spec(steering).idx["theta"]])],
        axis=1,
    )
    ks = [int(np.searchsorted(s_arc, c)) for c in centres]
    obs = np.array([pts[k] + o * normals[k] for k, o in zip(ks, offsets, strict=True)])
    e = np.zeros_like(s_arc)
    j = 0
    while j < len(centres):  # one plateau per run of obstacles sharing a detour side
        k = j
        while k + 1 < len(centres) and sides[k + 1] == sides[j] and centres[k + 1] - centres[k] < 40.0:
            k += 1
        e += sides[j] * detour * _bump(s_arc, centres[j], centres[k])
        j = k + 1
    corridor = (pts + e[:, None] * normals)[: goal + 1]
    dist = np.linalg.norm(corridor[:, None, :] - obs[None], axis=2)
    start_ok = np.min(np.linalg.norm(obs - X[0, :2], axis=1)) > 20.0
    seg = np.diff(corridor, axis=0)
    turn = np.abs(np.diff(np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))))
    drivable = np.max(turn / np.linalg.norm(seg[1:], axis=1)) < 1.0 / MIN_CORRIDOR_RADIUS
    if dist.min() >= clearance and start_ok and drivable:
        x0 = _initial_state(
            X,
            steering,
            offset=(float(rng.uniform(-2, 0)), float(rng.uniform(-1.5, 1.5))),
            heading=float(rng.uniform(-0.15, 0.15)),
        )
        return Course("course", X, U, _pad(obs, n_obstacles), len(obs), goal, x0, corridor)
    return None


def random_courses(
    rngs: list[np.random.Generator],
    steering: str = "multi",
    n_obstacles: int = 8,
    detour: float = 6.0,
    clearance: float = D1 + 0.5,
) -> list[Course]:
    """:func:`random_course` for each generator of ``rngs``, the reference plants of all pending tries
    integrated together (:func:`_references`): each course, and each generator's state afterwards, is the
    one :func:`random_course` gives with that generator alone (its draws keep their order; only the
    arithmetic is batched, elementwise)."""
    if isinstance(n_obstacles, bool) or not isinstance(n_obstacles, int | np.integer) or n_obstacles < 1:
        raise ValueError(f"n_obstacles must be a positive int, got {n_obstacles!r}")
    out: list[Course | None] = [None] * len(rngs)
    pending = list(range(len(rngs)))
    tail = np.zeros(round(40.0 / TS))
    for _ in range(200):
        if not pending:
            break
        drawn = [_draw_program(rngs[b]) for b in pending]
        Xs, Us = _references(
            [np.concatenate([main, tail]) for _, main in drawn], np.array([v for v, _ in drawn]), steering
        )
        still = []
        for j, b in enumerate(pending):
            goal = len(drawn[j][1]) - 1
            out[b] = _place_obstacles(rngs[b], Xs[j], Us[j], goal, steering, n_obstacles, detour, clearance)
            if out[b] is None:
                still.append(b)
        pending = still
    if pending:
        raise RuntimeError("could not generate a course with a collision-free corridor in 200 tries")
    return [c for c in out if c is not None]
