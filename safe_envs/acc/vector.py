"""ACC-v0, batched: :class:`ACCVectorEnv` (``N`` ego/lead pairs in arrays; :mod:`safe_envs.core.vector`).

The plant, the lead profile and the nominal controller are the single env's functions
(:func:`~safe_envs.acc.plant.plant_rhs` under :func:`~safe_envs.core.rk4`,
:func:`~safe_envs.acc.plant.lead_acceleration_profile`, :func:`~safe_envs.acc.control.clf_action`), called
once per sub-env: they are written for one state (scalar branches), so the results are those of
:class:`~safe_envs.acc.env.ACCEnv` exactly. Validation, barriers (one native call for the batch), the
info contract, rewards and observations run over the batch. Reset with ``seed=[s_0, …]`` it equals ``N``
``ACCEnv`` with those seeds in a ``SyncVectorEnv`` (``tests/safe_envs/test_vector_native.py``).
Arguments: those of :class:`~safe_envs.acc.env.ACCEnv` (checked by it), plus ``num_envs`` and
``autoreset_mode``; no rendering. The safety model is the single env's (``ACCEnv.safety_model``), so a
change of the shield model carries over.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safe_envs.acc.control import CLF_RATE, clf_action
from safe_envs.acc.env import _MAX_START_DRAWS, ACCEnv
from safe_envs.acc.plant import lead_acceleration_profile, plant_rhs
from safe_envs.core import rk4, true_barriers
from safe_envs.core.vector import BatchedSafeEnv, Info

__all__ = ["ACCVectorEnv"]


class ACCVectorEnv(BatchedSafeEnv):
    """``N`` ACC-v0 ego/lead pairs (module docstring; the physics: :class:`~safe_envs.acc.env.ACCEnv`).

    Args:
        num_envs: batch size ``N``.
        autoreset_mode: ``gymnasium.vector.AutoresetMode.NEXT_STEP`` (default) or ``SAME_STEP``.
        **kwargs: the arguments of :class:`~safe_envs.acc.env.ACCEnv` (same defaults).
    """

    metadata = {"render_modes": [], "autoreset_mode": None}
    has_bodies = True

    def __init__(self, num_envs: int = 1, autoreset_mode: Any = "NextStep", **kwargs: Any) -> None:
        if kwargs.get("render_mode") is not None:
            raise ValueError(f"ACCVectorEnv does not render, got render_mode={kwargs['render_mode']!r}")
        one = ACCEnv(**kwargs)  # checks every argument; its settings are the batch's
        if type(one)._apply_action is not ACCEnv._apply_action:  # pragma: no cover - a guard for subclasses
            raise TypeError("ACCVectorEnv batches ACCEnv itself")
        self.single = one
        self._setup(
            num_envs,
            one.observation_space,
            one.action_space,
            one.safety_model,
            one.duration_s,
            one.dt,
            autoreset_mode,
        )
        self.params, self.action_scale = one.params, one.action_scale
        n = self.num_envs
        self._x = np.zeros((n, 3))
        self._v_lead = np.zeros(n)
        self._profile = np.zeros((n, self.max_steps + 1))

    def _reset_state(self, idx: np.ndarray, options: dict[str, Any]) -> None:
        if options:
            raise ValueError(f"ACCEnv.reset takes no options, got {sorted(options)}")
        one = self.single
        self._v_lead[idx] = self.params.v0
        for i in idx.tolist():
            rng = self.rng(i)
            if not one.randomize_start:
                self._x[i] = [0.0, 20.0, 100.0]
            else:  # ACCEnv._reset_state's rejection sampling
                for _ in range(_MAX_START_DRAWS):
                    v, z = rng.uniform(15.0, 25.0), rng.uniform(60.0, 120.0)
                    self._x[i] = [0.0, v, z]
                    if np.all(true_barriers(self.safety_model, self._x[i], self._v_lead[i : i + 1]) >= 0.0):
                        break
                else:  # pragma: no cover - about 0.5 % of draws are rejected
                    raise RuntimeError(f"no safe start in {_MAX_START_DRAWS} draws; check the start ranges")
            self._profile[i] = lead_acceleration_profile(rng, self.max_steps, one.lead_profile)

    def _apply_action(self, idx: np.ndarray, actions: np.ndarray) -> None:
        one, road = self.single, self.params
        for k, i in enumerate(idx.tolist()):
            force = float(actions[k, 0]) * self.action_scale
            a_lead = float(self._profile[i, self._t[i]])

            def rhs(t: float, y: np.ndarray, force: float = force, a_lead: float = a_lead) -> np.ndarray:
                return plant_rhs(y, force, a_lead, road, None, one.mass_scale, one.friction_scale)

            s = rk4(rhs, np.concatenate([self._x[i], [self._v_lead[i]]]), self.dt)
            s[1] = max(s[1], 0.0)
            s[3] = max(s[3], 0.0)
            self._x[i], self._v_lead[i] = s[:3], float(s[3])

    def _true_state(self, idx: np.ndarray) -> np.ndarray:
        return self._x[idx].copy()

    def _true_params(self, idx: np.ndarray) -> np.ndarray:
        return self._v_lead[idx][:, None].copy()

    def _estimate(self, idx: np.ndarray) -> np.ndarray:
        std = self.single.state_noise_std
        est = self._x[idx].copy()
        if std > 0:
            for k, i in enumerate(idx.tolist()):
                est[k] = self._x[i] + self.rng(i).normal(0.0, std, 3)
        return est

    def _collision(self, idx: np.ndarray) -> np.ndarray:
        return self._x[idx, 2] <= 0.0

    def _extra_info(self, idx: np.ndarray, estimate: np.ndarray, h: np.ndarray) -> Info:
        return {"lead_speed": self._v_lead[idx].copy()}

    def _is_terminated(self, idx: np.ndarray, info: Info) -> np.ndarray:
        return info["collision"] & self.single.terminate_on_collision

    def _reward(self, idx: np.ndarray, actions: np.ndarray, info: Info) -> np.ndarray:
        v = self._x[idx, 1]
        a_frac = actions[:, 0] * self.action_scale / self.params.u_max
        return 1.0 - ((v - self.params.vd) / self.params.vd) ** 2 - 0.01 * a_frac**2

    def _observation(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        return np.stack([estimate[:, 1], estimate[:, 2], self._v_lead[idx]], axis=1)

    def nominal_policy(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        """:meth:`ACCEnv.nominal_policy` per sub-env (the CLF controller at the estimated speed)."""
        high = float(self.single_action_space.high[0])
        return np.stack(
            [clf_action(float(e[1]), self.params, self.action_scale, high, CLF_RATE) for e in estimate]
        ).reshape(len(idx), 1)

    def close_extras(self, **kwargs: Any) -> None:
        self.single.close()
        super().close_extras(**kwargs)
