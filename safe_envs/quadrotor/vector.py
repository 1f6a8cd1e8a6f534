"""QuadrotorVIO-v2, natively batched: :class:`QuadrotorVIOVectorEnv` (numpy over ``N`` vehicles).

``gym.make_vec("safe_envs/QuadrotorVIO-v2", num_envs=N, vectorization_mode="vector_entry_point")`` (or
``QuadrotorVIOVectorEnv(N, **kwargs)``) holds ``N`` quadrotors of :class:`~safe_envs.quadrotor.env.QuadrotorVIOEnv`
in arrays and advances them in one vectorised call: the plant is the same function
(:func:`~safe_envs.quadrotor.model.advance_plant`, elementwise over the batch), the start pairs the same
(:func:`~safe_envs.quadrotor.model.random_pair`), and wind and VIO errors the same processes
(:mod:`~safe_envs.quadrotor.disturbances`) written over the batch, drawing from each vehicle's own
generator in the single env's order (per step: 2 + 6 normal then 4 uniform draws; the 8 normals in one
call). Reset with ``seed=[s_0, …]`` it equals ``N`` single envs with those seeds, step by step
(``tests/safe_envs/test_vector_native.py``), with the template's autoreset and ``info`` arrays
(:mod:`safe_envs.core.vector`). Arguments: those of :class:`~safe_envs.quadrotor.env.QuadrotorVIOEnv`
(checked by it), plus ``num_envs`` and ``autoreset_mode``; no rendering (``render_mode=None``). Reset
options apply to every sub-env reset by that call.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from safe_envs.core.vector import BatchedSafeEnv, Info
from safe_envs.quadrotor.disturbances import KMH
from safe_envs.quadrotor.env import SUBSTEPS, QuadrotorVIOEnv, progress_reward
from safe_envs.quadrotor.model import GRAVITY, TILT_MAX_DEG, advance_plant, detour_velocity, random_pair

__all__ = ["QuadrotorVIOVectorEnv", "signed_distance_superellipse_batch"]


def signed_distance_superellipse_batch(
    P: np.ndarray, centre: np.ndarray, a1: float, a2: float, d_s: float
) -> np.ndarray:
    """:func:`~safe_envs.quadrotor.model.signed_distance_superellipse` at ``N`` positions ``P (N, 2)`` (m)."""
    d = P - centre
    r = np.hypot(d[:, 0], d[:, 1])
    s4 = (d[:, 0] / a1) ** 4 + (d[:, 1] / a2) ** 4
    inside = s4 <= 1e-300
    scale = (d_s / np.where(inside, 1.0, s4)) ** 0.25
    return np.where(inside, -min(a1, a2) * d_s**0.25, r * (1.0 - scale))


def _norm_rows(x: np.ndarray) -> np.ndarray:
    return np.sqrt(x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1])


class QuadrotorVIOVectorEnv(BatchedSafeEnv):
    """``N`` QuadrotorVIO-v2 vehicles in arrays (module docstring; the physics: :class:`QuadrotorVIOEnv`).

    Args:
        num_envs: batch size ``N``.
        autoreset_mode: ``gymnasium.vector.AutoresetMode.NEXT_STEP`` (default) or ``SAME_STEP``.
        **kwargs: the arguments of :class:`~safe_envs.quadrotor.env.QuadrotorVIOEnv` (same defaults).
    """

    metadata = {"render_modes": [], "autoreset_mode": None}
    has_bodies = True

    def __init__(self, num_envs: int = 1, autoreset_mode: Any = "NextStep", **kwargs: Any) -> None:
        one = self._setup_from(QuadrotorVIOEnv, kwargs, num_envs, autoreset_mode)
        self.params, self.trial, self.obstacle = one.params, one.trial, one.obstacle
        self.goal_radius, self.terminate_on_collision = one.goal_radius, one.terminate_on_collision
        self.action_scale, self.u_max, self.drag = one.action_scale, one.u_max, one.drag
        self.delay_steps, self._h, self._lag = one.delay_steps, one.substep_s, one.attitude_lag
        W = one.params.wind
        self._wind_mean, self._gust_std = W.wind_mean_kmh * KMH, W.wind_gust_std_kmh * KMH
        self._wind_phi = math.exp(-self.dt / W.wind_tau_s)
        self._wind_max = W.wind_max_kmh * KMH
        V = one.params.vio
        self._drift_step = V.drift_std * math.sqrt(self.dt)
        self._jump_decay = math.exp(-self.dt / V.jump_recovery_s)
        self._jump_thr_far = 1.0 - math.exp(-V.jump_rate_hz * self.dt)
        self._jump_thr_near = 1.0 - math.exp(-V.jump_rate_near_hz * self.dt)
        n, d = self.num_envs, self.delay_steps
        self._p, self._v, self._tilt, self._goal = (np.zeros((n, 2)) for _ in range(4))
        self._u_prev, self._wind_v, self._wind_mean_vec = (np.zeros((n, 2)) for _ in range(3))
        self._cmd_buf = np.zeros((n, d, 2))
        self._head = np.zeros(n, dtype=np.int64)
        self._goal_dist, self._prev_goal_dist = np.zeros(n), np.zeros(n)
        self._drift, self._jump, self._noise = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 4))
        self._jumped = np.zeros(n, dtype=bool)
        self._injected: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(n)]
        self._z = np.zeros((n, 8))
        self._u = np.zeros((n, 4))
        self._pending = np.zeros(n, dtype=bool)
        self._dist = np.zeros(n)

    # ------------------------------------------------------------------ reset
    def _reset_state(self, idx: np.ndarray, options: dict[str, Any]) -> None:
        start, goal, injected = self.single.parse_reset_options(options)
        for i in idx:
            rng = self.rng(i)
            s_i, g_i = (start, goal) if start is not None else random_pair(rng, self.obstacle)
            self._p[i], self._goal[i] = s_i, g_i
            ang = rng.uniform(0, 2 * math.pi)  # Wind.reset
            self._wind_mean_vec[i] = self._wind_mean * np.array([math.cos(ang), math.sin(ang)])
            self._injected[i] = list(injected)
        self._v[idx] = self._tilt[idx] = self._u_prev[idx] = 0.0
        self._cmd_buf[idx] = 0.0
        self._head[idx] = 0
        self._goal_dist[idx] = self._prev_goal_dist[idx] = _norm_rows(self._p[idx] - self._goal[idx])
        self._wind_v[idx] = self._wind_mean_vec[idx]
        self._drift[idx] = self._jump[idx] = self._noise[idx] = 0.0
        self._jumped[idx] = False
        self._pending[idx] = False

    # ------------------------------------------------------------------ step
    def _draw(self, idx: np.ndarray) -> None:
        """Each vehicle's draws of one period: 8 normals (wind 2, VIO 6) then 4 uniforms."""
        z, u, rngs = self._z, self._u, self.np_randoms
        for i in idx.tolist():
            rng = rngs[i]
            assert rng is not None
            rng.standard_normal(out=z[i])
            rng.random(out=u[i])
        self._pending[idx] = True

    def _apply_action(self, idx: np.ndarray, actions: np.ndarray) -> None:
        u = actions * self.action_scale  # m/s^2
        cap = math.radians(TILT_MAX_DEG)
        tilt_cmd = np.clip(np.arctan(u / GRAVITY), -cap, cap)
        if self.delay_steps:
            head = self._head[idx]
            tilt_in = self._cmd_buf[idx, head].copy()
            self._cmd_buf[idx, head] = tilt_cmd
            self._head[idx] = (head + 1) % self.delay_steps
        else:
            tilt_in = tilt_cmd
        self._draw(idx)
        self._wind_step(idx)
        p, v, tilt = advance_plant(
            self._p[idx],
            self._v[idx],
            self._tilt[idx],
            tilt_in,
            self._wind_v[idx],
            self.drag,
            self._lag,
            self._h,
            SUBSTEPS,
        )
        self._p[idx], self._v[idx], self._tilt[idx] = p, v, tilt
        self._u_prev[idx] = actions
        self._prev_goal_dist[idx] = self._goal_dist[idx]
        self._goal_dist[idx] = _norm_rows(p - self._goal[idx])

    def _wind_step(self, idx: np.ndarray) -> None:
        """:meth:`~safe_envs.quadrotor.disturbances.Wind.step` over the batch (normals 0–1 of the draw)."""
        if self._gust_std == 0.0 and self._wind_mean == 0.0:
            return
        phi = self._wind_phi
        gust = self._wind_v[idx] - self._wind_mean_vec[idx]
        gust = phi * gust + self._gust_std * math.sqrt(1 - phi * phi) * self._z[idx, 0:2]
        w = self._wind_mean_vec[idx] + gust
        speed = np.hypot(w[:, 0], w[:, 1])
        fast = speed > self._wind_max
        w[fast] = w[fast] * (self._wind_max / speed[fast])[:, None]
        self._wind_v[idx] = w

    def _distance(self, idx: np.ndarray) -> np.ndarray:
        """Signed distance to the safe set at the current positions, computed in :meth:`_estimate` (which
        runs first after every change of state) and reused by the collision and info hooks."""
        return self._dist[idx]

    def _estimate(self, idx: np.ndarray) -> np.ndarray:
        """:meth:`~safe_envs.quadrotor.disturbances.VIOErrors.estimate` over the batch."""
        fresh = idx[~self._pending[idx]]
        if len(fresh):  # a reset: the estimate's own draws (the step drew them with the wind's)
            for i in fresh:
                rng = self.rng(i)
                self._z[i, 2:8] = rng.standard_normal(6)
                self._u[i] = rng.random(4)
        self._pending[idx] = False
        P, S = self.params.vio, self.params.safe_set
        z, (u_evt, u_size, u_large, u_dir) = self._z[idx], self._u[idx].T
        self._dist[idx] = signed_distance_superellipse_batch(self._p[idx], self.obstacle, S.a1, S.a2, S.d_s)
        near = self._dist[idx] < P.jump_near_m
        self._drift[idx] = self._drift[idx] + self._drift_step * z[:, 2:4]
        self._jump[idx] = self._jump[idx] * self._jump_decay
        thr = np.where(near, self._jump_thr_near, self._jump_thr_far)
        rate = np.where(near, P.jump_rate_near_hz, P.jump_rate_hz)
        event = (rate > 0) & (u_evt < thr)
        self._jumped[idx] = event
        for k in np.flatnonzero(event):  # rare: the scalar code of VIOErrors._advance
            if u_large[k] < P.jump_large_prob:
                lo, hi = P.jump_large_m
                size = lo + (hi - lo) * u_size[k]
            else:
                lo, hi = P.jump_small_m
                size = math.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * u_size[k])
            ang = 2 * math.pi * u_dir[k]
            self._jump[idx[k]] = self._jump[idx[k]] + size * np.array([math.cos(ang), math.sin(ang)])
        for i in idx.tolist():
            for at, offset in self._injected[i]:
                if at == self._t[i]:
                    if offset.shape == (1,):
                        offset = -offset[0] * (self._p[i] - self.obstacle)
                    self._jump[i] = self._jump[i] + offset
                    self._jumped[i] = True
        self._noise[idx] = z[:, 4:8]
        offset = self._drift[idx] + self._jump[idx]
        n = self._noise[idx]
        p_hat = self._p[idx] + offset + P.pos_noise_std * n[:, 0:2]
        v_hat = self._v[idx] + P.vel_noise_std * n[:, 2:4]
        return np.concatenate([p_hat, v_hat], axis=1)

    # ------------------------------------------------------------------ contract
    def _true_state(self, idx: np.ndarray) -> np.ndarray:
        return np.concatenate([self._p[idx], self._v[idx]], axis=1)

    def _true_params(self, idx: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.obstacle, (len(idx), 2)).copy()

    def _collision(self, idx: np.ndarray) -> np.ndarray:
        return np.maximum(0.0, -self._distance(idx)) > self.params.safe_set.buffer_m

    def nominal_policy(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        """:meth:`QuadrotorVIOEnv.nominal_policy` over the batch (goal-seeking PD, Q §II)."""
        N = self.params.nominal
        k0, k1 = N.nominal_gains
        vd = k0 * (estimate[:, :2] - self._goal[idx])
        if N.nominal_detour_speed > 0.0:
            S = self.params.safe_set
            vd = vd + detour_velocity(
                estimate[:, :2], self._goal[idx], self.obstacle, S.a1, S.a2, S.d_s, N.nominal_detour_speed
            )
        nv = _norm_rows(vd)
        over = nv > N.nominal_v_max
        vd[over] *= (N.nominal_v_max / nv[over])[:, None]
        u = k1 * (estimate[:, 2:4] - vd)
        nu = _norm_rows(u)
        over = nu > N.nominal_u_max
        u[over] *= (N.nominal_u_max / nu[over])[:, None]
        u = u / self.action_scale
        space = self.single_action_space
        return np.clip(u, space.low, space.high).astype(np.float32)

    def _extra_info(self, idx: np.ndarray, estimate: np.ndarray, h: np.ndarray) -> Info:
        P = self.params.vio
        x = self._true_state(idx)
        dist = self._distance(idx)
        t = self._t[idx] * self.dt
        cov = np.zeros((len(idx), 4, 4))
        sp2 = P.pos_noise_std**2 + P.drift_std**2 * t
        cov[:, 0, 0] = cov[:, 1, 1] = sp2
        cov[:, 2, 2] = cov[:, 3, 3] = P.vel_noise_std**2
        return {
            "state_estimate_cov": cov,
            "distance_to_safe_set": dist,
            "penetration": np.maximum(0.0, -dist),
            "true_state": x,
            "goal": self._goal[idx].copy(),
            "wind": self._wind_v[idx].copy(),
            "estimate_error": estimate - x,
            "estimate_jump": self._jumped[idx].copy(),
            "tilt": self._tilt[idx].copy(),
        }

    def _at_goal(self, idx: np.ndarray) -> np.ndarray:
        return self._goal_dist[idx] <= self.goal_radius

    def _is_terminated(self, idx: np.ndarray, info: Info) -> np.ndarray:
        return self._at_goal(idx) | (info["collision"] & self.terminate_on_collision)

    def _is_success(
        self, idx: np.ndarray, info: Info, terminated: np.ndarray, truncated: np.ndarray
    ) -> np.ndarray:
        return self._at_goal(idx)

    def _reward(self, idx: np.ndarray, actions: np.ndarray, info: Info) -> np.ndarray:
        progress = self._prev_goal_dist[idx] - self._goal_dist[idx]
        return progress_reward(progress, info["success"], self.dt, self.single.reward)

    def _observation(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [
                estimate[:, :2] - self._goal[idx],
                estimate[:, 2:4],
                estimate[:, :2] - self.obstacle,
                self._u_prev[idx],
            ],
            axis=1,
        )

    def close_extras(self, **kwargs: Any) -> None:
        self.single.close()
        super().close_extras(**kwargs)
