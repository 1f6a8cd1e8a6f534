"""ActiveSuspension-v2, batched: :class:`ActiveSuspensionVectorEnv` (``N`` quarter cars in arrays;
:mod:`safe_envs.core.vector`).

One source of truth, the single env :class:`~safe_envs.suspension.ActiveSuspensionEnv`. The plant, the
nominal controller, the reward and the backup shield's parameters run over the batch through the single
env's array-capable functions (a batch column equals the single-state call): the quarter car
:func:`~safe_envs.suspension.model.quarter_car_rhs` under :func:`~safe_envs.core.rk4` (the road velocity
at each sub-env's own stage times), :func:`~safe_envs.suspension.model.nominal_force`,
:func:`~safe_envs.suspension.model.ride_reward` and :func:`~safe_envs.suspension.backup_safety_params`
(the exact sub-step rows of :class:`~safe_envs.suspension.BackupPredictor`, docs/envs/suspension.md).
Each sub-env's episode is drawn at reset from its own generator by the single env's
:meth:`~safe_envs.suspension.ActiveSuspensionEnv.sample_episode` (ISO road phases or the bump's shape,
then the load), and its road preview is pre-computed there as the single env does
(:meth:`~safe_envs.suspension.BackupPredictor.preview_terms`); the fixed cosine bump
(``randomize_bump=False``) is the same for every sub-env, so its preview is computed once. Reset with ``seed=[s_0, …]`` it equals ``N``
single envs with those seeds in a ``SyncVectorEnv`` (``tests/safe_envs/test_vector_suspension.py``),
up to the rounding of vectorised sines and matrix products (1e-12). Arguments: those of
:class:`~safe_envs.suspension.ActiveSuspensionEnv` (checked by it), plus ``num_envs`` and
``autoreset_mode``; no rendering. Per-sub-env Python loops remain only in reset and in the estimate
noise (``state_noise_std > 0``). Memory: an ISO road keeps a preview of ``(duration_s/dt) × (4 +
substeps)`` floats and ``n_waves`` phases per sub-env (about 150 kB at the defaults).
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from safe_envs.core import rk4
from safe_envs.core.vector import BatchedSafeEnv, Info
from safe_envs.suspension.env import ActiveSuspensionEnv
from safe_envs.suspension.model import (
    nominal_force,
    quarter_car_rhs,
    ride_reward,
    sprung_acceleration,
    tyre_load_ratio,
)
from safe_envs.suspension.road import CosineBump, ISO8608Road
from safe_envs.suspension.travel import backup_safety_params

__all__ = ["ActiveSuspensionVectorEnv"]


class _Bumps:
    """One :class:`~safe_envs.suspension.road.CosineBump` per row: peaks ``amplitude`` (m), lengths
    ``duration`` (s) and times ``t0`` (s), ``(B,)`` each, evaluated at one time per row (``(B,)`` s) by
    the single bump's arithmetic."""

    def __init__(self, amplitude: np.ndarray, duration: np.ndarray, t0: np.ndarray) -> None:
        self.amplitude, self.duration, self.t0 = amplitude, duration, t0

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tau = np.asarray(t, dtype=float) - self.t0
        w = 2.0 * np.pi / self.duration
        inside = (tau >= 0.0) & (tau <= self.duration)
        return np.where(inside, 0.5 * self.amplitude * (1.0 - np.cos(w * tau)), 0.0), self.velocities(t)

    def velocities(self, t: np.ndarray) -> np.ndarray:
        tau = np.asarray(t, dtype=float) - self.t0
        w = 2.0 * np.pi / self.duration
        inside = (tau >= 0.0) & (tau <= self.duration)
        return np.where(inside, 0.5 * self.amplitude * w * np.sin(w * tau), 0.0)


class ActiveSuspensionVectorEnv(BatchedSafeEnv):
    """``N`` ActiveSuspension-v2 quarter cars (module docstring; the physics: :class:`ActiveSuspensionEnv`).

    Args:
        num_envs: batch size ``N``.
        autoreset_mode: ``gymnasium.vector.AutoresetMode.NEXT_STEP`` (default) or ``SAME_STEP``.
        **kwargs: the arguments of :class:`~safe_envs.suspension.ActiveSuspensionEnv` (same defaults).
    """

    metadata = {"render_modes": [], "autoreset_mode": None}

    def __init__(self, num_envs: int = 1, autoreset_mode: Any = "NextStep", **kwargs: Any) -> None:
        one = self._setup_from(ActiveSuspensionEnv, kwargs, num_envs, autoreset_mode)
        self.params, self.action_scale = one.params, one.action_scale
        self._backup = one.backup_predictor
        n, P = self.num_envs, one.params
        self._x = np.zeros((n, 4))
        self._m_s = np.full(n, P.m_s * one.sprung_mass_scale)
        self._sprung_acc = np.zeros(n)
        self._backup_h = np.full((n, 2), P.z_max)
        self._iso = one.road_kind == "iso"
        #: seeded bumps (one per sub-env, previewed per sub-env as the ISO roads) or the fixed bump
        self._bumps = not self._iso and one.randomize_bump
        self._bump = CosineBump(one.bump_amplitude, one.bump_duration)  # the fixed bump road (same for all)
        self._bump_par = np.zeros((3, n))  # the seeded bumps' peaks (m), lengths (s) and times (s)
        self._iso_road: ISO8608Road | None = None  # class, speed and fade-in of the ISO roads
        self._phase = np.zeros((n, 0))
        # ISO: the preview table and ż_r(t_k) per sub-env; the bump's is the same for every ride, and so
        # are its road terms, held per step k as the single env computes them (BackupPredictor.road_terms)
        self._rho, self._zr = np.zeros((n, 0, 0)), np.zeros((n, 0))
        self._bump_terms: tuple[np.ndarray, ...] = ()
        if self._backup is not None and self._bumps:
            K, W = self.max_steps + self._backup.n + 2, 4 + self._backup.substeps
            self._rho, self._zr = np.zeros((n, K, W)), np.zeros((n, K))
        elif self._backup is not None and not self._iso:
            self._backup.preview(self._bump, self.max_steps)
            terms = [self._backup.road_terms(k) for k in range(self.max_steps + 1)]
            zr = [self._backup.road_velocity(k) for k in range(self.max_steps + 1)]
            self._bump_terms = (*(np.array(t) for t in zip(*terms, strict=True)), np.array(zr))

    # ------------------------------------------------------------------ reset
    def _reset_state(self, idx: np.ndarray, options: dict[str, Any]) -> None:
        super()._reset_state(idx, options)  # no options
        one, backup = self.single, self._backup
        for i in idx.tolist():  # the single env's draws on sub-env i's generator: road phases, then load
            road, self._m_s[i] = one.sample_episode(self.rng(i))
            if self._iso:
                iso = cast(ISO8608Road, road)
                if self._iso_road is None:
                    self._iso_road = iso
                    self._phase = np.zeros((self.num_envs, iso.phase.size))
                    if backup is not None:
                        K, W = self.max_steps + backup.n + 2, 4 + backup.substeps
                        self._rho, self._zr = np.zeros((self.num_envs, K, W)), np.zeros((self.num_envs, K))
                self._phase[i] = iso.phase
                if backup is not None:
                    self._rho[i], self._zr[i] = backup.preview_terms(iso, self.max_steps)
            elif self._bumps:
                bump = cast(CosineBump, road)
                self._bump_par[:, i] = bump.amplitude, bump.duration, bump.t0
                if backup is not None:
                    self._rho[i], self._zr[i] = backup.preview_terms(bump, self.max_steps)
        self._x[idx] = 0.0
        self._sprung_acc[idx] = 0.0

    def _roads(self, idx: np.ndarray) -> CosineBump | ISO8608Road | _Bumps:
        """The roads of ``idx``, evaluated at one time per sub-env (``(len(idx),)`` s)."""
        if self._bumps:
            return _Bumps(*self._bump_par[:, idx])
        if self._iso_road is None:
            return self._bump
        return self._iso_road.with_phase(self._phase[idx])

    # ------------------------------------------------------------------ step
    def _apply_action(self, idx: np.ndarray, actions: np.ndarray) -> None:
        """``ActiveSuspensionEnv._apply_action`` over the batch: ``substeps`` RK4 steps of
        :func:`~safe_envs.suspension.model.quarter_car_rhs` from each sub-env's own time ``t_k``."""
        one = self.single
        force = actions[:, 0] * self.action_scale
        road, m_s = self._roads(idx), self._m_s[idx]
        cache: list[np.ndarray] = []  # (stage times, road velocities): k2 = k3 and k4 = next k1 share them

        def rhs(t: Any, x: np.ndarray) -> np.ndarray:
            if not cache or not np.array_equal(cache[0], t):
                cache[:] = [np.array(t), road.velocities(t)]
            return quarter_car_rhs(x, force, cache[1], self.params, m_s, one.damper_scale)

        t0 = self._t[idx] * self.dt  # rk4 advances these stage times element by element
        x = rk4(rhs, self._x[idx].T, self.dt, one.substeps, t0)
        self._x[idx] = x.T
        self._sprung_acc[idx] = sprung_acceleration(x, force, self.params, m_s, one.damper_scale)

    def _true_state(self, idx: np.ndarray) -> np.ndarray:
        return self._x[idx].copy()

    def _estimate(self, idx: np.ndarray) -> np.ndarray:
        std = self.single.state_noise_std
        if std == 0:
            return self._x[idx].copy()
        noise = np.stack([self.rng(i).normal(0.0, std, 4) for i in idx.tolist()])  # as the single env
        return self._x[idx] + noise

    def _barriers(self, idx: np.ndarray) -> np.ndarray:
        """The stated safe set's margins ``[z_max − x1, z_max + x1]`` (m) on the true state."""
        x1 = self._x[idx, 0]
        return np.column_stack([self.params.z_max - x1, self.params.z_max + x1])

    def _shield_params(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray | None:
        """``[ż_r, μ_ext, μ_cmp]`` of each sub-env (:func:`~safe_envs.suspension.backup_safety_params`)."""
        backup = self._backup
        if backup is None:
            return None
        k = self._t[idx]
        if self._bump_terms:
            rho_k, road_k, road_k1, zr = self._bump_terms
            terms = (rho_k[k], road_k[k], road_k1[k])
            zr_k = zr[k]
        else:  # rows k … k + N + 1 of each sub-env's preview table, (B, N + 2, 4 + S)
            terms = backup.road_terms_of(self._rho[idx[:, None], k[:, None] + np.arange(backup.n + 2)])
            zr_k = self._zr[idx, k]
        one = self.single
        params, self._backup_h[idx] = backup_safety_params(
            backup,
            estimate.T,
            terms,
            zr_k,
            one.cbf_rate,
            self.action_scale,
            float(self.single_action_space.high[0]),
        )
        return params

    def _extra_info(self, idx: np.ndarray, estimate: np.ndarray, h: np.ndarray) -> Info:
        extra = {} if self._backup is None else {"backup_h": self._backup_h[idx].copy()}
        x = self._x[idx]
        return extra | {
            "travel": x[:, 0].copy(),
            "sprung_acc": self._sprung_acc[idx].copy(),
            "tyre_load_ratio": tyre_load_ratio(x.T, self.params),
            "road_height": self._roads(idx)(self._t[idx] * self.dt)[0],
            "sprung_mass": self._m_s[idx].copy(),
        }

    def _reward(self, idx: np.ndarray, actions: np.ndarray, info: Info) -> np.ndarray:
        return ride_reward(info["sprung_acc"], info["tyre_load_ratio"], self.params)

    def _observation(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        return estimate

    def nominal_policy(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        """:meth:`ActiveSuspensionEnv.nominal_policy` over the batch
        (:func:`~safe_envs.suspension.model.nominal_force` at the estimates)."""
        one, space = self.single, self.single_action_space
        u = nominal_force(estimate.T, one.controller, one.lqr_gain, one.skyhook_damping)
        a = np.clip(u / self.action_scale, space.low, space.high)
        return np.asarray(a, dtype=np.float32)[:, None]

    def close_extras(self, **kwargs: Any) -> None:
        self.single.close()
        super().close_extras(**kwargs)
