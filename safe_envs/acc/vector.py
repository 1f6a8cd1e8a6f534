"""ACC-v1, batched: :class:`ACCVectorEnv` (``N`` ego/lead pairs in arrays; :mod:`safe_envs.core.vector`).

One source of truth, the single env :class:`~safe_envs.acc.env.ACCEnv`. The plant step and the nominal
controller run over the batch through the single env's array-capable functions
(:func:`~safe_envs.acc.plant.plant_rhs` under :func:`~safe_envs.core.rk4`,
:func:`~safe_envs.acc.plant.lead_acceleration`, :func:`~safe_envs.acc.control.clf_action`; a batch
column equals the single-state call). What draws from a sub-env's generator or depends on its history
runs ACCEnv's own hooks per sub-env, on one ``ACCEnv`` given sub-env ``i``'s state and generator:
``_reset_state`` (start sampling, lead profile), ``_estimate`` (only with ``state_noise_std > 0``) and
``_lead_accel_lower_bound`` (``â_L``, after each step; per sub-env only with a ``lead_jerk_bound``).
The layouts of ``state_estimate`` / ``safety_params`` (``[p, v, z]`` / ``[v_lead]`` with the constant
lead, ``[p, v, z, v_lead]`` / ``[â_L, μ]`` with the random lead; ``docs/envs/acc.md``) follow
``ACCEnv.lead_model``, ``μ`` is ``ACCEnv.sampled_data_mu``. Barriers (one native call for the batch,
on ``ACCEnv.true_model`` as reported; the shield defends ``safety_model``, the single env's), the info
contract, rewards and observations run over the batch. Reset with ``seed=[s_0, …]`` it equals ``N``
``ACCEnv`` with those seeds in a ``SyncVectorEnv`` (``tests/safe_envs/test_vector_native.py``).
Arguments: those of :class:`~safe_envs.acc.env.ACCEnv` (checked by it), plus ``num_envs`` and
``autoreset_mode``; no rendering. Per-sub-env Python loops remain only in reset, in the state noise
and in ``â_L`` under a jerk bound.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safe_envs.acc.control import CLF_RATE, clf_action
from safe_envs.acc.env import ACCEnv, tracking_reward
from safe_envs.acc.fused import ACCPlantKernel
from safe_envs.acc.plant import lead_acceleration, plant_rhs
from safe_envs.core import rk4
from safe_envs.core.vector import BatchedSafeEnv, FusedStep, Info, batched_barriers

__all__ = ["ACCVectorEnv"]


MAX_PROFILE_ENTRIES = 100_000_000
"""The most lead-profile entries (sub-envs × periods, 8 bytes each) a batched ACC env holds."""


class ACCVectorEnv(BatchedSafeEnv):
    """``N`` ACC-v1 ego/lead pairs (module docstring; the physics: :class:`~safe_envs.acc.env.ACCEnv`).

    Args:
        num_envs: batch size ``N``.
        autoreset_mode: ``gymnasium.vector.AutoresetMode.NEXT_STEP`` (default) or ``SAME_STEP``.
        **kwargs: the arguments of :class:`~safe_envs.acc.env.ACCEnv` (same defaults).
    """

    metadata = {"render_modes": [], "autoreset_mode": None}
    has_bodies = True
    single_env_cls: type[ACCEnv] = ACCEnv
    """The single env whose physics this batches (a subclass batching a subclass of it sets its own)."""

    def __init__(self, num_envs: int = 1, autoreset_mode: Any = "NextStep", **kwargs: Any) -> None:
        one = self._setup_from(self.single_env_cls, kwargs, num_envs, autoreset_mode)
        self.params, self.action_scale = one.params, one.action_scale
        #: the barriers ``info["h"]`` reports (``ACCEnv.true_model``); ``safety_model`` is the defended one
        self.true_model = one.true_model
        n = self.num_envs
        self._x = np.zeros((n, 3))
        self._v_lead = np.zeros(n)
        self._a_lead = np.zeros(n)
        self._a_lower = np.zeros(n)  # â_L of the random lead's model, from _a_lead (ACCEnv._true_params)
        if n * (self.max_steps + 1) > MAX_PROFILE_ENTRIES:
            raise ValueError(
                f"num_envs × (duration_s/dt + 1) must be at most {MAX_PROFILE_ENTRIES:,} (the lead profiles "
                f"take 8 bytes per sub-env and period, at most 800 MB), got num_envs={n} with "
                f"duration_s={self.duration_s!r}, dt={self.dt!r} ({self.max_steps + 1:,} periods each)"
            )
        self._profile = np.zeros((n, self.max_steps + 1))
        # the compiled plant step of fused_step: ACCEnv's own plant and reward only (a subclass with its
        # own road or plant runs the hooks), and only with numba
        plain = self.single_env_cls is ACCEnv and all(
            getattr(type(self), hook) is getattr(ACCVectorEnv, hook)
            for hook in ("_reset_state", "_apply_action", "_reward")
        )
        self._kernel = ACCPlantKernel.for_env(one) if plain else None

    def _load(self, i: int) -> ACCEnv:
        """The single env holding sub-env ``i``'s state and generator (to call its hooks on it)."""
        one = self.single
        one._x = self._x[i].copy()
        one._v_lead, one._a_lead = float(self._v_lead[i]), float(self._a_lead[i])
        one._profile, one._t = self._profile[i], int(self._t[i])
        one.np_random = self.rng(i)
        return one

    def _store(self, i: int) -> None:
        """Sub-env ``i``'s state back from the single env (after one of its hooks changed it)."""
        one = self.single
        self._x[i], self._v_lead[i], self._a_lead[i] = one._x, one._v_lead, one._a_lead

    def _reset_state(self, idx: np.ndarray, options: dict[str, Any]) -> None:
        for i in idx.tolist():  # ACCEnv._reset_state on sub-env i's generator (start sampling, lead profile)
            one = self._load(i)
            one._reset_state(options)
            self._store(i)
            self._profile[i] = one._profile
        self._update_lower(idx)

    def _apply_action(self, idx: np.ndarray, actions: np.ndarray) -> None:
        """``ACCEnv._apply_action`` over the batch: one RK4 step of :func:`~safe_envs.acc.plant.plant_rhs` for
        all rows (ACCEnv's plant: one road ``params``, an unbounded lead, the force as commanded)."""
        one = self.single
        force = actions[:, 0] * self.action_scale
        a_lead = self._profile[idx, self._t[idx]]

        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            return plant_rhs(y, force, a_lead, one.params, None, one.mass_scale, one.friction_scale)

        s = rk4(rhs, np.vstack([self._x[idx].T, self._v_lead[idx]]), self.dt)  # (4, len(idx))
        s[1] = np.maximum(s[1], 0.0)
        s[3] = np.maximum(s[3], 0.0)
        self._x[idx], self._v_lead[idx] = s[:3].T, s[3]
        self._a_lead[idx] = lead_acceleration(s[3], a_lead)  # over the period just simulated
        self._update_lower(idx)

    def fused_step(self, actions: np.ndarray) -> FusedStep | None:
        """:meth:`_apply_action`, the barriers and :meth:`_reward` of every sub-env: the plant and the
        reward in one compiled call (:class:`~safe_envs.acc.fused.ACCPlantKernel`), the barriers in one
        native call; ``None`` (the hooks) without numba or for a subclass with its own plant."""
        if self._kernel is None:
            return None
        idx = np.arange(self.num_envs)
        reward, h = self._kernel.step(
            self._x, self._v_lead, self._profile, self._t, actions[:, 0], self._a_lead
        )
        self._update_lower(idx)
        return FusedStep(self._barriers(idx) if h is None else h, reward)

    def _update_lower(self, idx: np.ndarray) -> None:
        """``â_L`` of ``idx`` after their lead's acceleration changed: ``ACCEnv._lead_accel_lower_bound``."""
        one = self.single
        if not one.lead_model:
            return
        if one.lead_jerk_bound is None:  # â_L = −b_L whatever the lead did
            self._a_lower[idx] = one._lead_accel_lower_bound()
            return
        for i in idx.tolist():  # the bound reads the lead's last acceleration only
            one._a_lead = float(self._a_lead[i])
            self._a_lower[i] = one._lead_accel_lower_bound()

    def _true_state(self, idx: np.ndarray) -> np.ndarray:
        if self.single.lead_model:  # ACCEnv._true_state: [p, v, z, v_lead]
            return np.column_stack([self._x[idx], self._v_lead[idx]])
        return self._x[idx].copy()

    def _true_params(self, idx: np.ndarray) -> np.ndarray:
        one = self.single
        if not one.lead_model:  # ACCEnv._true_params: [v_lead]
            return self._v_lead[idx][:, None].copy()
        return np.column_stack([self._a_lower[idx], np.full(len(idx), one.sampled_data_mu)])

    def _barriers(self, idx: np.ndarray) -> np.ndarray:
        """The reported barriers (``ACCEnv.true_model``) on the true state, one native call."""
        return batched_barriers(self.true_model, self._true_state(idx), self._true_params(idx))

    def _estimate(self, idx: np.ndarray) -> np.ndarray:
        one = self.single
        if one.state_noise_std == 0:  # ACCEnv._estimate: the true state
            return self._true_state(idx)
        est = np.empty((len(idx), 4 if one.lead_model else 3))
        for k, i in enumerate(idx.tolist()):  # ACCEnv._estimate on sub-env i's state and generator
            one._x, one._v_lead, one.np_random = self._x[i], float(self._v_lead[i]), self.rng(i)
            est[k] = one._estimate()
        return est

    def _collision(self, idx: np.ndarray) -> np.ndarray:
        return self._x[idx, 2] <= 0.0

    def _extra_info(self, idx: np.ndarray, estimate: np.ndarray, h: np.ndarray) -> Info:
        return {"lead_speed": self._v_lead[idx].copy(), "lead_accel": self._a_lead[idx].copy()}

    def _is_terminated(self, idx: np.ndarray, info: Info) -> np.ndarray:
        return info["collision"] & self.single.terminate_on_collision

    def _reward(self, idx: np.ndarray, actions: np.ndarray, info: Info) -> np.ndarray:
        return tracking_reward(self._x[idx, 1], actions[:, 0], self.action_scale, self.params)

    def _observation(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        return np.stack([estimate[:, 1], estimate[:, 2], self._v_lead[idx]], axis=1)

    def nominal_policy(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        """:meth:`ACCEnv.nominal_policy` over the batch (:func:`~safe_envs.acc.control.clf_action` at the
        estimated speeds, ACCEnv's road ``params``)."""
        high = float(self.single_action_space.high[0])
        return clf_action(estimate[:, 1], self.params, self.action_scale, high, CLF_RATE)

    def close_extras(self, **kwargs: Any) -> None:
        self.single.close()
        super().close_extras(**kwargs)
