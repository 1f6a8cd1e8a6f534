"""ACC-v2, batched: :class:`ACCVectorEnv` (``N`` ego/lead pairs in arrays; :mod:`safe_envs.core.vector`).

One source of truth, the single env :class:`~safe_envs.acc.env.ACCEnv`. The state is an explicit
:class:`~safe_envs.acc.state.ACCState` over the batch (:attr:`ACCVectorEnv.state`; the single env's is
the batch of one). The plant step and the nominal controller run over the batch through the single
env's array-capable functions (:func:`~safe_envs.acc.plant.plant_rhs` under :func:`~safe_envs.core.rk4`,
:func:`~safe_envs.acc.plant.lead_acceleration`, :func:`~safe_envs.acc.control.clf_action`; a batch
column equals the single-state call). What draws from a sub-env's generator or reads its history is a
function of :mod:`safe_envs.acc.state` that the single env calls too, here on sub-env ``i``'s state and
generator in the same order: :func:`~safe_envs.acc.state.sample_start` and
:func:`~safe_envs.acc.state.draw_lead_events` at reset (the lead's manoeuvres are kept as events, not as
a per-period profile), :func:`~safe_envs.acc.state.noisy_estimate` (only with ``state_noise_std > 0``),
and, over the batch, :func:`~safe_envs.acc.state.lead_command` and
:func:`~safe_envs.acc.state.lead_accel_lower_bound` (``â_L``). The single env is asked only through its
public methods and settings (:meth:`~safe_envs.acc.env.ACCEnv.start_is_safe`, ``lead_model``, …).
The layouts of ``state_estimate`` / ``safety_params`` (``[p, v, z]`` / ``[v_lead]`` with the constant
lead, ``[p, v, z, v_lead]`` / ``[â_L, μ]`` with the random lead; ``docs/envs/acc.md``) follow
``ACCEnv.lead_model``, ``μ`` is ``ACCEnv.sampled_data_mu``. Barriers (one native call for the batch,
on ``ACCEnv.true_model`` as reported; the shield defends ``safety_model``, the single env's), the info
contract, rewards and observations run over the batch. Reset with ``seed=[s_0, …]`` it equals ``N``
``ACCEnv`` with those seeds in a ``SyncVectorEnv`` (``tests/safe_envs/test_vector_native.py``).
Arguments: those of :class:`~safe_envs.acc.env.ACCEnv` (checked by it), plus ``num_envs`` and
``autoreset_mode``; no rendering. Per-sub-env Python loops remain only in reset and in the state noise.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safe_envs.acc.control import CLF_RATE, clf_action
from safe_envs.acc.env import ACCEnv, tracking_reward
from safe_envs.acc.fused import ACCPlantKernel
from safe_envs.acc.plant import lead_acceleration, plant_rhs
from safe_envs.acc.state import (
    NO_EVENT,
    ACCState,
    draw_lead_events,
    lead_accel_lower_bound,
    lead_command,
    max_lead_events,
    noisy_estimate,
    sample_start,
)
from safe_envs.core import rk4
from safe_envs.core.vector import BatchedSafeEnv, FusedStep, Info, batched_barriers

__all__ = ["MAX_LEAD_EVENT_SLOTS", "ACCVectorEnv"]

MAX_LEAD_EVENT_SLOTS = 50_000_000
"""The most random-lead event slots (sub-envs × (events per episode + 1), 16 bytes each: at most 800 MB)
a batched ACC env holds; the constant lead holds none."""


class ACCVectorEnv(BatchedSafeEnv):
    """``N`` ACC-v2 ego/lead pairs (module docstring; the physics: :class:`~safe_envs.acc.env.ACCEnv`).

    Args:
        num_envs: batch size ``N``.
        autoreset_mode: ``gymnasium.vector.AutoresetMode.NEXT_STEP`` (default) or ``SAME_STEP``.
        **kwargs: the arguments of :class:`~safe_envs.acc.env.ACCEnv` (same defaults).
    """

    metadata = {"render_modes": [], "autoreset_mode": None}
    has_bodies = True
    single_env_cls: type[ACCEnv] = ACCEnv
    """The single env whose physics this batches (a subclass batching a subclass of it sets its own)."""
    state: ACCState
    """The batch's state (:class:`~safe_envs.acc.state.ACCState`, ``B = num_envs``), updated in place."""

    def __init__(self, num_envs: int = 1, autoreset_mode: Any = "NextStep", **kwargs: Any) -> None:
        one = self._setup_from(self.single_env_cls, kwargs, num_envs, autoreset_mode)
        self.params, self.action_scale = one.params, one.action_scale
        #: the barriers ``info["h"]`` reports (``ACCEnv.true_model``); ``safety_model`` is the defended one
        self.true_model = one.true_model
        # the random lead's events: at most max_lead_events per episode, and one NO_EVENT slot after them
        slots = None if one.lead_profile == "constant" else max_lead_events(self.max_steps) + 1
        if slots is not None and self.num_envs * slots > MAX_LEAD_EVENT_SLOTS:
            raise ValueError(
                f"num_envs × (lead events per episode + 1) must be at most {MAX_LEAD_EVENT_SLOTS:,} with "
                f'lead_profile="random" (16 bytes each), got num_envs={self.num_envs} with '
                f"duration_s={self.duration_s!r}, dt={self.dt!r} ({slots:,} slots each)"
            )
        self.state = ACCState.zeros(self.num_envs, slots)
        # the compiled plant step of fused_step: ACCEnv's own plant and reward only (a subclass with its
        # own road or plant runs the hooks), and only with numba
        plain = self.single_env_cls is ACCEnv and all(
            getattr(type(self), hook) is getattr(ACCVectorEnv, hook)
            for hook in ("_reset_state", "_apply_action", "_reward")
        )
        self._kernel = ACCPlantKernel.for_env(one) if plain else None
        self._no_lead_command = np.zeros(self.num_envs)  # the constant lead's commanded accelerations

    @property
    def state_nbytes_per_env(self) -> float:
        """Bytes of the batch's arrays per sub-env: the state's and the template's own (its counters,
        flags and last observations), the generators not counted."""
        own = sum(a.nbytes for a in vars(self).values() if isinstance(a, np.ndarray))
        return (self.state.nbytes + own) / self.num_envs

    def _reset_state(self, idx: np.ndarray, options: dict[str, Any]) -> None:
        one, st = self.single, self.state
        if options:  # ACCEnv's check (it takes no options)
            raise ValueError(f"{type(one).__name__}.reset takes no options, got {sorted(options)}")
        for i in idx.tolist():  # sub-env i's generator: the start, then the lead's events (as ACCEnv)
            rng = self.rng(i)
            st.x[i] = sample_start(rng, one.randomize_start, one.start_is_safe)
            start, end, accel = draw_lead_events(rng, self.max_steps, one.lead_profile)
            if st.lead is not None:
                k = len(start)
                st.lead.start[i, :k], st.lead.start[i, k:] = start, NO_EVENT
                st.lead.end[i, :k], st.lead.end[i, k:] = end, NO_EVENT
                st.lead.accel[i, :k], st.lead.accel[i, k:] = accel, 0.0
        st.v_lead[idx] = self.params.v0
        st.a_lead[idx] = 0.0
        if st.lead is not None:
            st.lead.current[idx] = 0
        self._update_lower(idx)

    def _lead_command(self, idx: np.ndarray) -> np.ndarray | float:
        """The commanded lead acceleration of ``idx`` in their current period (m/s²), their current
        events moved on where they end (:func:`~safe_envs.acc.state.lead_command`)."""
        lead = self.state.lead
        if lead is None:  # the constant lead
            return 0.0
        r = self._rows(idx)
        k = lead.current[r]
        a_lead, over = lead_command(lead.start[idx, k], lead.end[idx, k], lead.accel[idx, k], self._t[r])
        lead.current[r] = k + over
        return a_lead

    def _apply_action(self, idx: np.ndarray, actions: np.ndarray) -> None:
        """``ACCEnv._apply_action`` over the batch: one RK4 step of :func:`~safe_envs.acc.plant.plant_rhs` for
        all rows (ACCEnv's plant: one road ``params``, an unbounded lead, the force as commanded)."""
        one, st = self.single, self.state
        force = actions[:, 0] * self.action_scale
        a_lead = self._lead_command(idx)

        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            return plant_rhs(y, force, a_lead, one.params, None, one.mass_scale, one.friction_scale)

        s = rk4(rhs, np.vstack([st.x[idx].T, st.v_lead[idx]]), self.dt)  # (4, len(idx))
        s[1] = np.maximum(s[1], 0.0)
        s[3] = np.maximum(s[3], 0.0)
        st.x[idx], st.v_lead[idx] = s[:3].T, s[3]
        st.a_lead[idx] = lead_acceleration(s[3], a_lead)  # over the period just simulated
        self._update_lower(idx)

    def fused_step(self, actions: np.ndarray) -> FusedStep | None:
        """:meth:`_apply_action`, the barriers and :meth:`_reward` of every sub-env: the plant and the
        reward in one compiled call (:class:`~safe_envs.acc.fused.ACCPlantKernel`), the barriers in one
        native call; ``None`` (the hooks) without numba or for a subclass with its own plant."""
        if self._kernel is None:
            return None
        st, idx = self.state, np.arange(self.num_envs)  # every sub-env (_rows(idx): slices)
        a_cmd = self._lead_command(idx)  # the random lead's events move on here, as in _apply_action
        if not isinstance(a_cmd, np.ndarray):  # the constant lead: the kernel does not read it
            a_cmd = self._no_lead_command
        reward, h = self._kernel.step(st.x, st.v_lead, a_cmd, actions[:, 0], st.a_lead)
        self._update_lower(idx)
        return FusedStep(self._barriers(idx) if h is None else h, reward)

    def _update_lower(self, idx: np.ndarray) -> None:
        """``â_L`` of ``idx`` after their lead's acceleration changed (:func:`~safe_envs.acc.state.lead_accel_lower_bound`)."""
        one = self.single
        if one.lead_model:
            st, r = self.state, self._rows(idx)
            st.a_lower[r] = lead_accel_lower_bound(st.a_lead[r], one.lead_brake, one.lead_jerk_bound, self.dt)

    def _true_state(self, idx: np.ndarray) -> np.ndarray:
        st, r = self.state, self._rows(idx)  # every sub-env: views, one copy
        if self.single.lead_model:  # ACCEnv._true_state: [p, v, z, v_lead]
            return np.column_stack([st.x[r], st.v_lead[r]])
        return st.x.copy() if isinstance(r, slice) else st.x[r]  # fancy indexing copies

    def _true_params(self, idx: np.ndarray) -> np.ndarray:
        one, st, r = self.single, self.state, self._rows(idx)
        if not one.lead_model:  # ACCEnv._true_params: [v_lead]
            return st.v_lead.reshape(-1, 1).copy() if isinstance(r, slice) else st.v_lead[r][:, None]
        return np.column_stack([st.a_lower[r], np.full(len(idx), one.sampled_data_mu)])

    def _barriers(self, idx: np.ndarray) -> np.ndarray:
        """The reported barriers (``ACCEnv.true_model``) on the true state, one native call."""
        return batched_barriers(self.true_model, self._true_state(idx), self._true_params(idx))

    def _estimate(self, idx: np.ndarray) -> np.ndarray:
        one = self.single
        x = self._true_state(idx)
        if one.state_noise_std == 0:  # ACCEnv._estimate: the true state
            return x
        for k, i in enumerate(idx.tolist()):  # sub-env i's generator, as ACCEnv._estimate
            x[k] = noisy_estimate(x[k], self.rng(i), one.state_noise_std)
        return x

    def _collision(self, idx: np.ndarray) -> np.ndarray:
        return self.state.x[self._rows(idx), 2] <= 0.0  # a new array

    def _extra_info(self, idx: np.ndarray, estimate: np.ndarray, h: np.ndarray) -> Info:
        st, r = self.state, self._rows(idx)
        if isinstance(r, slice):  # every sub-env: copies of the state's arrays
            return {"lead_speed": st.v_lead.copy(), "lead_accel": st.a_lead.copy()}
        return {"lead_speed": st.v_lead[r], "lead_accel": st.a_lead[r]}  # fancy indexing: copies

    def _is_terminated(self, idx: np.ndarray, info: Info) -> np.ndarray:
        return info["collision"] & self.single.terminate_on_collision

    def _reward(self, idx: np.ndarray, actions: np.ndarray, info: Info) -> np.ndarray:
        x = self.state.x[idx]
        return tracking_reward(
            x[:, 1], actions[:, 0], self.action_scale, self.params, x[:, 2], self.single.reward
        )

    def _observation(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        """``[v, z, v_lead]`` (ACCEnv's observation), written straight into the float32 array the
        template casts it to (the same rounding as a float64 stack cast afterwards)."""
        obs = np.empty((len(idx), 3), dtype=np.float32)
        obs[:, 0] = estimate[:, 1]
        obs[:, 1] = estimate[:, 2]
        obs[:, 2] = self.state.v_lead[self._rows(idx)]
        return obs

    def nominal_policy(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        """:meth:`ACCEnv.nominal_policy` over the batch (:func:`~safe_envs.acc.control.clf_action` at the
        estimated speeds, ACCEnv's road ``params``)."""
        high = float(self.single_action_space.high[0])
        return clf_action(estimate[:, 1], self.params, self.action_scale, high, CLF_RATE)

    def close_extras(self, **kwargs: Any) -> None:
        self.single.close()
        super().close_extras(**kwargs)
