"""Tractor-trailer, batched: :class:`TractorTrailerVectorEnv` (``N`` rigs in arrays; :mod:`safe_envs.core.vector`).

``gym.make_vec("safe_envs/TractorTrailerTurn-v2", num_envs=N, vectorization_mode="vector_entry_point")``
(also ``…Clutter-v1``, ``…Course-v1``; or ``TractorTrailerVectorEnv(N, scenario=…, **kwargs)``) holds
``N`` rigs of :class:`~safe_envs.tractor_trailer.env.TractorTrailerEnv` and advances them in one
vectorised call. One source of truth, the single env's functions, called over the batch:

* the plant :func:`~safe_envs.tractor_trailer.kinematics.plant_step` (RK4 of T eq. 4.41 on an
  ``(n, B)`` state, one column per rig) and, for ``steering="single"``, the steering-rate limit
  :func:`~safe_envs.tractor_trailer.kinematics.rate_limit_batch`;
* collisions :func:`~safe_envs.tractor_trailer.geometry.obstacle_clearances` and the per-body barriers
  :func:`~safe_envs.tractor_trailer.geometry.body_barriers` on ``(B, …)`` arrays; the reported barriers
  in one native call (:func:`~safe_envs.core.vector.batched_barriers` on ``env.report_model``, each rig's
  obstacles as its ``safety_params`` row);
* the nominal LTV-MPC, :func:`~safe_envs.tractor_trailer.mpc_batch.solve_batch` (the single env's
  :class:`~safe_envs.tractor_trailer.mpc.LTVMPC` over the batch; the one per-rig loop of the step is
  DAQP, as in the single env, on the rows whose state bounds bind — with ``steering="single"`` on every
  row, its steering-rate rows leaving no box QP to batch);
* the reward :func:`~safe_envs.tractor_trailer.env.tracking_reward`; the projection onto the reference
  path, the deadlock window, the observation and the ``info`` keys restate ``TractorTrailerEnv``'s
  formulas over the batch.

Courses: ``"turn"`` and ``"clutter"`` share one course; ``"course"`` draws one per sub-env at reset from
that sub-env's generator (:func:`~safe_envs.tractor_trailer.courses.random_courses`: the reference plants
of all sub-envs being reset are integrated together, each course equal to the single env's), so obstacles, references and — without ``duration_s`` — episode lengths differ per
sub-env (``_step_limits`` then gives each its own limit). Reset with ``seed=[s_0, …]`` it equals ``N`` single
envs with those seeds in a ``SyncVectorEnv`` up to rounding in the last bits
(``tests/safe_envs/test_vector_tractor.py``).

Course look-ahead (``"course"``): during training the sub-envs autoreset one or a few at a time, and one
course costs about as much as a batch of 32 (:func:`~safe_envs.tractor_trailer.courses.random_courses`
integrates the reference plants side by side, step by step: the per-step cost hardly grows with the
batch). So when a
sub-env resets without a course ready, the same :func:`~safe_envs.tractor_trailer.courses.random_courses`
call also draws the *next* course of every other started sub-env that has none ready, each from a copy of
that sub-env's generator. The copy's state before and after the draw are kept with the course; at that
sub-env's next reset the course is used only if its generator's state still equals the recorded "before"
state (nothing drew from it and it was not reseeded in between), and the generator is then set to the
recorded "after" state — exactly the course and the generator state the draw at reset would give, so no
trajectory changes. Any mismatch discards the entry and the course is drawn at reset as before; the whole
cache is dropped on ``reset(seed=...)`` and on ``close()``. Nothing else draws from a tractor-trailer
sub-env's generator (no state noise; the template :mod:`safe_envs.core.vector` draws nothing itself), so
entries are used. Memory: at most one course per sub-env and :data:`LOOKAHEAD_MAX_COURSES` in all
(about 45 kB each with the default settings, ``steering="multi"``, 8 obstacles: 256 courses ≈ 12 MB).

Arguments: those of ``TractorTrailerEnv`` (checked by it)
plus ``num_envs`` and ``autoreset_mode``; no rendering, no ``course`` replacement (``with_obstacles``).
``info["mpc_status"]`` is an object array of strings (``None`` where a sub-env reports none, as
``SyncVectorEnv``'s).
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

from safe_envs.core.vector import BatchedSafeEnv, Info, batched_barriers
from safe_envs.tractor_trailer.courses import Course, random_courses
from safe_envs.tractor_trailer.env import (
    DEADLOCK_PROGRESS_M,
    DEADLOCK_SAMPLES,
    OBS_NEAREST,
    PREVIEW,
    TractorTrailerEnv,
    episode_steps,
    kinematic_names,
    tracking_reward,
)
from safe_envs.tractor_trailer.geometry import body_barriers, obstacle_clearances
from safe_envs.tractor_trailer.kinematics import (
    TS,
    plant_step,
    rate_limit_batch,
    steering_angle,
    trailer_point,
)
from safe_envs.tractor_trailer.mpc_batch import solve_batch

__all__ = ["LOOKAHEAD_MAX_COURSES", "TractorTrailerVectorEnv"]

LOOKAHEAD_MAX_COURSES = 256
"""At most this many pre-drawn courses are held (the course look-ahead, module docstring)."""

_WINDOW = np.arange(71)  # TractorTrailerEnv._project searches indices proj - 10 … proj + 60


class TractorTrailerVectorEnv(BatchedSafeEnv):
    """``N`` tractor-trailer rigs (module docstring; the physics: :class:`TractorTrailerEnv`).

    Args:
        num_envs: batch size ``N``.
        autoreset_mode: ``gymnasium.vector.AutoresetMode.NEXT_STEP`` (default) or ``SAME_STEP``.
        **kwargs: the arguments of :class:`~safe_envs.tractor_trailer.env.TractorTrailerEnv` (same
            defaults, ``scenario`` included).
    """

    metadata = {"render_modes": [], "autoreset_mode": None}
    has_bodies = True

    def __init__(self, num_envs: int = 1, autoreset_mode: Any = "NextStep", **kwargs: Any) -> None:
        one = self._single_env(TractorTrailerEnv, kwargs)
        if type(one) is not TractorTrailerEnv:  # pragma: no cover - the batched physics is this env's
            raise TypeError(
                f"TractorTrailerVectorEnv batches TractorTrailerEnv itself, got {type(one).__name__}"
            )
        self.single = one
        P = one.params
        self.params, self.steering, self.scenario = P, one.steering, one.scenario
        self._shared = one.course is not None  # turn, clutter: one course for all sub-envs
        self._per_env_limit = not self._shared and P.duration_s is None
        steps = one.max_steps if one.course is not None else round((P.duration_s or TS) / TS)
        self._setup(
            num_envs,
            one.observation_space,
            one.action_space,
            one.safety_model,
            steps * TS,
            TS,
            autoreset_mode,
            strict_actions=one.strict_actions,
            nominal_info=one.nominal_info,
        )
        self.report_model = one.report_model
        self.action_scale, self.mpc, self.goal_radius = one.action_scale, one.mpc, one.goal_radius
        self.state_spec = spec = one.state_spec
        n, N = self.num_envs, self.num_envs
        slots = 1 if self._shared else N
        self.courses: list[Course | None] = [one.course] if self._shared else [None] * N
        # the course look-ahead (module docstring): sub-env -> (generator state before, course, state after)
        self._next: dict[int, tuple[Any, Course, Any]] = {}
        self._slot = np.zeros(N, dtype=np.int64) if self._shared else np.arange(N)
        self._cap = 0
        self._ref_x = np.zeros((slots, 0, spec.n))
        self._ref_xy = np.zeros((2, slots, 0))  # the reference positions x, y: (2, slots, cap), contiguous
        self._ref_u = np.zeros((slots, 0, spec.m))
        self._arc = np.zeros((slots, 0))
        self._len = np.ones(slots, dtype=np.int64)
        self._obst = np.zeros((slots, one.n_obstacles, 2))
        self._goal = np.zeros((slots, 2))
        self._v_ref = np.ones(slots)
        self._limit = np.full(N, self.max_steps, dtype=np.int64)
        if one.course is not None:
            self._load_course(0, one.course)
        self._x = np.zeros((n, spec.n))
        self._proj = np.zeros(n, dtype=np.int64)
        self._s = np.zeros(n)
        self._progress = np.zeros(n)
        self._done_goal = np.zeros(n, dtype=bool)
        self._delta = np.zeros(n)
        self._hist = np.zeros((n, DEADLOCK_SAMPLES))
        self._n_hist = np.zeros(n, dtype=np.int64)
        self._status = np.full(n, "none", dtype=object)
        # the MPC's box-QP binding bounds per sub-env (a warm start: it changes no result)
        self._active = np.zeros((n, self.mpc.N * spec.m), dtype=np.int8)
        self._clear: tuple[np.ndarray, np.ndarray] | None = None  # (idx, clearances) of the last _collision
        xm = np.array(spec.x_max)
        self._bounded = np.flatnonzero(np.isfinite(xm))
        self._x_bound = xm[self._bounded]
        self._idx = spec.idx
        self._kin_idx = [spec.idx[k] for k in kinematic_names(self.steering)]

    # ------------------------------------------------------------------ courses
    def _load_course(self, slot: int, c: Course) -> None:
        """Course ``c`` into table row ``slot`` (references padded by their last row)."""
        T = len(c.ref_states)
        if T > self._cap:  # grow the tables (rare: a longer course than any so far)
            cap = max(T, 2 * self._cap)
            self._ref_x = _grow(self._ref_x, cap)
            self._ref_u = _grow(self._ref_u, cap - 1)
            self._arc = _grow(self._arc, cap)
            self._ref_xy = np.zeros((2, self._ref_x.shape[0], cap))
            self._ref_xy[:] = np.moveaxis(self._ref_x[:, :, :2], 2, 0)
            self._cap = cap
        self._ref_x[slot, :T], self._ref_x[slot, T:] = c.ref_states, c.ref_states[-1]
        self._ref_xy[:, slot] = self._ref_x[slot, :, :2].T
        self._ref_u[slot, : T - 1], self._ref_u[slot, T - 1 :] = c.ref_inputs, c.ref_inputs[-1]
        arc = c.arc_length()
        self._arc[slot, :T], self._arc[slot, T:] = arc, arc[-1]
        self._len[slot] = T
        self._obst[slot] = c.obstacles
        self._goal[slot] = c.ref_states[c.goal_index, :2]
        self._v_ref[slot] = max(float(c.ref_states[0, self._idx_v]), 0.1)
        self.courses[slot] = c

    @property
    def _idx_v(self) -> int:
        return self.state_spec.idx["v"]

    def _project(self, idx: np.ndarray, p: np.ndarray) -> np.ndarray:
        """``TractorTrailerEnv._project`` over the batch: arc length of the projection of ``p (B, 2)``.

        The same arithmetic on the same numbers; the reference points are gathered from the flat
        per-coordinate tables (one ``take`` each: a fancy index into the ``(slots, T, n)`` table costs
        ten times as much at ``N = 1024``)."""
        s = self._slot[idx]
        L = self._len[s]
        lo = np.maximum(self._proj[idx] - 10, 0)
        hi = np.minimum(self._proj[idx] + 60, L - 1)
        win = lo[:, None] + _WINDOW
        base = s * self._cap
        flat = base[:, None] + np.minimum(win, hi[:, None])
        ref_x, ref_y = self._ref_xy[0].reshape(-1), self._ref_xy[1].reshape(-1)
        px, py = p[:, 0], p[:, 1]
        dx = ref_x.take(flat) - px[:, None]
        dy = ref_y.take(flat) - py[:, None]
        dist = np.sqrt(dx * dx + dy * dy)
        dist[win > hi[:, None]] = np.inf
        k = lo + np.argmin(dist, axis=1)
        self._proj[idx] = k
        arc = self._arc.reshape(-1)
        best_d = np.full(len(idx), np.inf)
        best_s = arc.take(base + k)
        for j in (k - 1, k):
            ok = (j >= 0) & (j < L - 1)
            jj = base + np.clip(j, 0, np.maximum(L - 2, 0))
            ax, ay = ref_x.take(jj), ref_y.take(jj)
            sx, sy = ref_x.take(jj + 1) - ax, ref_y.take(jj + 1) - ay
            L2 = sx * sx + sy * sy
            qx, qy = px - ax, py - ay
            dot = qx * sx + qy * sy
            tau = np.where(L2 > 1e-12, np.clip(dot / np.where(L2 > 1e-12, L2, 1.0), 0.0, 1.0), 0.0)
            dj = np.hypot(ax + tau * sx - px, ay + tau * sy - py)
            better = ok & (dj < best_d)
            best_d = np.where(better, dj, best_d)
            best_s = np.where(better, arc.take(jj) + tau * np.sqrt(L2), best_s)
        return best_s

    def _push_history(self, idx: np.ndarray, s: np.ndarray) -> None:
        """Append to the deadlock window (the single env's arc-length history, a ring of
        :data:`~safe_envs.tractor_trailer.env.DEADLOCK_SAMPLES`)."""
        width = self._hist.shape[1]
        self._hist[idx, self._n_hist[idx] % width] = s
        self._n_hist[idx] += 1

    def _deadlock(self, idx: np.ndarray) -> np.ndarray:
        width = self._hist.shape[1]
        count = self._n_hist[idx]
        newest = self._hist[idx, (count - 1) % width]
        oldest = self._hist[idx, count % width]
        return (count >= width) & ~self._done_goal[idx] & (newest - oldest < DEADLOCK_PROGRESS_M)

    # ------------------------------------------------------------------ template hooks
    def _reset_state(self, idx: np.ndarray, options: dict[str, Any]) -> None:
        super()._reset_state(idx, options)
        if not self._shared:  # TractorTrailerEnv._reset_state: a course from sub-env i's generator
            for i, c in zip(idx.tolist(), self._draw_courses(idx.tolist()), strict=True):
                self._load_course(i, c)
                self._limit[i] = episode_steps(self.params, c)
        if self._shared:
            self._x[idx] = self._course(0).x0
        else:
            self._x[idx] = np.stack([self._course(i).x0 for i in idx.tolist()])
        self._proj[idx] = 0
        self._s[idx] = self._project(idx, self._x[idx, :2])
        self._progress[idx] = 0.0
        self._done_goal[idx] = False
        self._n_hist[idx] = 0
        self._push_history(idx, self._s[idx])
        if self.steering == "single":
            self._delta[idx] = [steering_angle(self._course(i).ref_inputs[0]) for i in idx.tolist()]

    def _draw_courses(self, rows: list[int]) -> list[Course]:
        """The courses of sub-envs ``rows`` at their reset, each from its own generator: the pre-drawn one
        where its generator is still in the recorded state, the others drawn now, in one
        :func:`~safe_envs.tractor_trailer.courses.random_courses` call with the next course of every other
        started sub-env that has none pre-drawn (the course look-ahead, module docstring)."""
        got: dict[int, Course] = {}
        for i in rows:
            entry = self._next.pop(i, None)
            gen = self.rng(i)
            if entry is not None and _same_state(gen.bit_generator.state, entry[0]):
                got[i] = entry[1]
                gen.bit_generator.state = entry[2]
        missing = [i for i in rows if i not in got]
        if missing:
            room = LOOKAHEAD_MAX_COURSES - len(self._next)
            ahead = [
                j
                for j in range(self.num_envs)
                if j not in self._next and j not in missing and self.np_randoms[j] is not None
            ][: max(room, 0)]
            copies = [copy.deepcopy(self.rng(j)) for j in ahead]
            before = [g.bit_generator.state for g in copies]
            gens = [self.rng(i) for i in missing]
            start = [g.bit_generator.state for g in gens]
            try:
                drawn = random_courses(gens + copies, self.steering, self.single.n_obstacles)
            except RuntimeError:  # a course in 200 tries failed: the look-ahead must not raise it early
                if not ahead:
                    raise
                for g, state in zip(gens, start, strict=True):
                    g.bit_generator.state = state
                ahead, copies, before = [], [], []
                drawn = random_courses(gens, self.steering, self.single.n_obstacles)
            got.update(zip(missing, drawn, strict=False))
            for j, state, g, c in zip(ahead, before, copies, drawn[len(missing) :], strict=True):
                self._next[j] = (state, c, g.bit_generator.state)
        return [got[i] for i in rows]

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """:meth:`BatchedSafeEnv.reset <safe_envs.core.vector.BatchedSafeEnv.reset>`; a ``seed`` drops the
        pre-drawn courses (the course look-ahead, module docstring)."""
        if seed is not None:
            self._next.clear()
        return super().reset(seed=seed, options=options)

    def _course(self, i: int) -> Course:
        c = self.courses[int(self._slot[i])]
        if c is None:  # pragma: no cover - every sub-env reset loads its course
            raise RuntimeError("call reset() first: the procedural course is generated per reset")
        return c

    def _apply_action(self, idx: np.ndarray, actions: np.ndarray) -> None:
        """``TractorTrailerEnv._apply_action`` over the batch (the plant on an ``(n, B)`` state)."""
        u = actions * self.action_scale
        if self.steering == "single":
            u, self._delta[idx] = rate_limit_batch(u, self._delta[idx])
        x = plant_step(self._x[idx].T, u.T, self.steering, steering_stops=self.params.steering_stops).T
        self._x[idx] = x
        s_new = self._project(idx, x[:, :2])
        s = self._slot[idx]
        self._progress[idx] = (s_new - self._s[idx]) / (self._v_ref[s] * TS)
        self._s[idx] = s_new
        self._push_history(idx, s_new)
        d = x[:, :2] - self._goal[s]
        self._done_goal[idx] |= np.hypot(d[:, 0], d[:, 1]) <= self.goal_radius

    def _true_state(self, idx: np.ndarray) -> np.ndarray:
        return self._x[idx]

    def _true_params(self, idx: np.ndarray) -> np.ndarray:
        return self._obst[self._slot[idx]].reshape(len(idx), -1)

    def _barriers(self, idx: np.ndarray) -> np.ndarray:
        """The reported barriers (``TractorTrailerEnv.report_model``) on the true state, one native call."""
        return batched_barriers(self.report_model, self._x[idx], self._true_params(idx))

    def _clearances(self, idx: np.ndarray) -> np.ndarray:
        if self._clear is None or not np.array_equal(self._clear[0], idx):
            obst = self._obst[self._slot[idx]]
            self._clear = (
                idx,
                obstacle_clearances(self._x[idx], obst, self.steering, self.params.obstacle_radius),
            )
        return self._clear[1]

    def _collision(self, idx: np.ndarray) -> np.ndarray:
        self._clear = None  # the state changed since the last call
        return np.any(self._clearances(idx) < 0.0, axis=(1, 2))

    def _extra_info(self, idx: np.ndarray, estimate: np.ndarray, h: np.ndarray) -> Info:
        x = self._x[idx]
        s = self._slot[idx]
        p2 = np.stack(trailer_point(x.T, self.steering), axis=1)
        h1, h2 = body_barriers(x[:, None, :2], p2[:, None, :], self._obst[s], self.steering)
        clear = self._clearances(idx)
        t = np.minimum(self._t[idx], self._len[s] - 1)
        d = x[:, :2] - self._ref_x[s, t, :2]
        return {
            "penetration": np.maximum(0.0, -clear.min(axis=(1, 2))),
            "clearance_tractor": clear[:, 0].min(axis=1),
            "clearance_trailer": clear[:, 1].min(axis=1),
            "h_tractor": h1,
            "h_trailer": h2,
            "tracking_error": np.hypot(d[:, 0], d[:, 1]),
            "state_bound_violation": np.any(np.abs(x[:, self._bounded]) > self._x_bound + 1e-6, axis=1),
            "goal_reached": self._done_goal[idx].copy(),
            "deadlock": self._deadlock(idx),
            "time_index": self._t[idx].copy(),
            "mpc_status": self._status[idx].copy() if self.nominal_info else np.full(len(idx), "off", object),
        }

    def _is_terminated(self, idx: np.ndarray, info: Info) -> np.ndarray:
        return self._done_goal[idx] | (info["collision"] & self.params.terminate_on_collision)

    def _is_success(
        self, idx: np.ndarray, info: Info, terminated: np.ndarray, truncated: np.ndarray
    ) -> np.ndarray:
        return self._done_goal[idx].copy()

    def _reward(self, idx: np.ndarray, actions: np.ndarray, info: Info) -> np.ndarray:
        penalty = self.params.collision_penalty
        return tracking_reward(self._progress[idx], info["tracking_error"], info["collision"], penalty)

    def _observation(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        """``TractorTrailerEnv._observation`` over the batch (the same entries, in its order)."""
        x, i = estimate, self._idx
        s = self._slot[idx]
        L = self._len[s]
        t = np.minimum(self._t[idx], L - 1)
        xr = self._ref_x[s, t]
        th, thr = x[:, i["theta"]], xr[:, i["theta"]]
        d = x[:, :2] - xr[:, :2]
        ct, st = np.cos(thr), np.sin(thr)
        wrap = th - thr
        err = [
            ct * d[:, 0] + st * d[:, 1],
            -st * d[:, 0] + ct * d[:, 1],
            wrap - 2 * math.pi * np.round(wrap / (2 * math.pi)),  # math.remainder(·, 2π)
            x[:, i["v"]] - xr[:, i["v"]],
        ]
        c1, s1 = np.cos(th)[:, None], np.sin(th)[:, None]
        ahead = np.minimum(t[:, None] + np.array(PREVIEW), L[:, None] - 1)
        q = self._ref_x[s[:, None], ahead, :2] - x[:, None, :2]  # (B, 5, 2)
        preview = np.stack([c1 * q[..., 0] + s1 * q[..., 1], -s1 * q[..., 0] + c1 * q[..., 1]], axis=2)
        obst = self._obst[s]
        do = obst - x[:, None, :2]
        near = np.argsort(np.sqrt(do[..., 0] * do[..., 0] + do[..., 1] * do[..., 1]), axis=1)[:, :OBS_NEAREST]
        k = near.shape[1]
        pts = np.take_along_axis(obst, near[..., None], axis=1)  # (B, k, 2)
        p2 = np.stack(trailer_point(x.T, self.steering), axis=1)
        phi = th - x[:, i["psi"]]
        c2, s2 = np.cos(phi)[:, None], np.sin(phi)[:, None]
        rel1 = np.full((len(idx), OBS_NEAREST, 2), 50.0)
        rel2 = np.full((len(idx), OBS_NEAREST, 2), 50.0)
        q1, q2 = pts - x[:, None, :2], pts - p2[:, None, :]
        rel1[:, :k] = np.stack(
            [c1 * q1[..., 0] + s1 * q1[..., 1], -s1 * q1[..., 0] + c1 * q1[..., 1]], axis=2
        )
        rel2[:, :k] = np.stack(
            [c2 * q2[..., 0] + s2 * q2[..., 1], -s2 * q2[..., 0] + c2 * q2[..., 1]], axis=2
        )
        kin = x[:, self._kin_idx]
        if self.steering == "single":
            kin = np.column_stack([kin, self._delta[idx]])
        B = len(idx)
        return np.concatenate(
            [kin, np.stack(err, axis=1), preview.reshape(B, -1), rel1.reshape(B, -1), rel2.reshape(B, -1)],
            axis=1,
        )

    def nominal_policy(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        """:meth:`TractorTrailerEnv.nominal_policy` over the batch (:func:`~safe_envs.tractor_trailer.mpc_batch.solve_batch` on each
        sub-env's reference window at its time index), action units. Changes nothing in the batch (the
        info builder records the statuses and the warm start)."""
        return self._solve_nominal(idx, estimate)[0]

    def _nominal_info(self, idx: np.ndarray, estimate: np.ndarray) -> dict[str, Any]:
        u, status, active = self._solve_nominal(idx, estimate)
        self._status[idx] = status
        if active is not None:
            self._active[idx] = active
        return {"nominal_action": u}

    def _solve_nominal(
        self, idx: np.ndarray, estimate: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        s = self._slot[idx]
        L = self._len[s]
        t = self._t[idx]
        H = self.mpc.N
        ix = np.minimum(t[:, None] + np.arange(H + 1), L[:, None] - 1)
        iu = np.minimum(t[:, None] + np.arange(H), L[:, None] - 2)
        xr, ur = self._ref_x[s[:, None], ix], self._ref_u[s[:, None], iu]
        prev = self._delta[idx] if self.steering == "single" else None
        u, status, active = solve_batch(
            self.mpc, estimate, xr, ur, steering_prev=prev, active=self._active[idx]
        )
        space = self.single_action_space
        return np.clip(u / self.action_scale, space.low, space.high).astype(np.float32), status, active

    # ------------------------------------------------------------------ per-sub-env limits
    def _step_limits(self, idx: np.ndarray) -> int | np.ndarray:
        """Each sub-env's course's limit (:func:`~safe_envs.tractor_trailer.env.episode_steps`) with
        ``"course"`` and no ``duration_s``; else the one limit."""
        return self._limit[idx] if self._per_env_limit else self.max_steps

    def close_extras(self, **kwargs: Any) -> None:
        self._next.clear()
        self.single.close()
        super().close_extras(**kwargs)


def _grow(table: np.ndarray, cap: int) -> np.ndarray:
    """``table (S, T, …)`` widened to ``cap`` along axis 1, each row padded with its last entry."""
    out = np.zeros((table.shape[0], cap, *table.shape[2:]))
    out[:, : table.shape[1]] = table
    if table.shape[1]:
        out[:, table.shape[1] :] = table[:, -1:]
    return out


def _same_state(a: Any, b: Any) -> bool:
    """Whether two ``bit_generator.state`` values are equal (nested dicts; arrays for e.g. ``MT19937``)."""
    if isinstance(a, dict) or isinstance(b, dict):
        return (
            isinstance(a, dict)
            and isinstance(b, dict)
            and a.keys() == b.keys()
            and all(_same_state(a[k], b[k]) for k in a)
        )
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(a, b))
    return bool(a == b)
