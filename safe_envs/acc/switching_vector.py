"""ACCSwitching-v1, batched: :class:`ACCSwitchingVectorEnv` (``N`` ego/lead pairs over dry and icy road
segments in arrays; :mod:`safe_envs.core.vector`).

One source of truth, the single env :class:`~safe_envs.acc.switching.ACCSwitchingEnv`. It is the
batched ACC-v2 (:class:`~safe_envs.acc.vector.ACCVectorEnv`: the same explicit state and reset per sub-env through
the functions of :mod:`safe_envs.acc.state`, estimate noise, collision, termination and reward) with the switching
road: the surface under each ego, at each RK4 stage's position, picks the road constants of the plant
:func:`~safe_envs.acc.plant.plant_rhs` (each sub-env's column is computed by a call with its surface's
constants, so it equals the single-state call exactly); the force is saturated to the surface's
friction limit (:func:`~safe_envs.acc.switching.friction_limited_force`), the random lead's acceleration
to its own surface's (:func:`~safe_envs.acc.switching.lead_accel_limit`); the shield model's and the
nominal's mode follows :func:`~safe_envs.acc.switching.model_on_ice`, the surfaces
:func:`~safe_envs.acc.switching.on_ice` — the functions the single env calls. Barriers on
``ACCSwitchingEnv.true_model`` with the current surface's constants (one native call for the batch).
``info["mode"]`` and ``info["model_mode"]`` are object arrays of ``"dry"``/``"ice"`` (``None`` where a
sub-env has no entry), as a ``SyncVectorEnv`` gives them. Reset with ``seed=[s_0, …]`` it equals ``N``
``ACCSwitchingEnv`` with those seeds in a ``SyncVectorEnv`` (``tests/safe_envs/test_vector_switching.py``).
Arguments: those of :class:`~safe_envs.acc.switching.ACCSwitchingEnv` (checked by it), plus ``num_envs``
and ``autoreset_mode``; no rendering. Per-sub-env Python loops remain only in reset and in the state
noise; the plant runs one call per surface (pair) present in the batch.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safe_envs.acc.control import CLF_RATE, clf_action
from safe_envs.acc.params import ROAD_MODES
from safe_envs.acc.plant import lead_acceleration, plant_rhs
from safe_envs.acc.switching import (
    ACCSwitchingEnv,
    friction_limited_force,
    lead_accel_limit,
    model_on_ice,
    on_ice,
    road_params,
)
from safe_envs.acc.vector import ACCVectorEnv
from safe_envs.core import rk4
from safe_envs.core.vector import Info, batched_barriers

__all__ = ["ACCSwitchingVectorEnv"]

_ROADS = np.stack([road_params("dry"), road_params("ice")])  # [f0, f1, f2, c_d] per surface (dry 0, ice 1)
_MODES = np.array(["dry", "ice"], dtype=object)


def _groups(keys: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """``(key, columns)`` for each distinct value of the int array ``keys``."""
    return [(int(k), np.flatnonzero(keys == k)) for k in np.unique(keys)]


class ACCSwitchingVectorEnv(ACCVectorEnv):
    """``N`` ACCSwitching-v1 ego/lead pairs (module docstring; the physics: :class:`ACCSwitchingEnv`).

    Args:
        num_envs: batch size ``N``.
        autoreset_mode: ``gymnasium.vector.AutoresetMode.NEXT_STEP`` (default) or ``SAME_STEP``.
        **kwargs: the arguments of :class:`~safe_envs.acc.switching.ACCSwitchingEnv` (same defaults).
    """

    single: ACCSwitchingEnv

    single_env_cls = ACCSwitchingEnv

    def __init__(self, num_envs: int = 1, autoreset_mode: Any = "NextStep", **kwargs: Any) -> None:
        # ACCVectorEnv's set-up on ACCSwitchingEnv; â_L is unused (the switching env's models keep the
        # lead's speed a parameter); true_model: the barriers info["h"] reports
        super().__init__(num_envs, autoreset_mode, **kwargs)
        self._saturated = np.zeros(self.num_envs, dtype=bool)

    def _reset_state(self, idx: np.ndarray, options: dict[str, Any]) -> None:
        super()._reset_state(idx, options)  # as ACCSwitchingEnv._reset_state, per sub-env
        self._saturated[idx] = False

    def _ice(self, position: np.ndarray) -> np.ndarray:
        return np.asarray(on_ice(position, self.single.ice_segments), dtype=bool)

    def _apply_action(self, idx: np.ndarray, actions: np.ndarray) -> None:
        """``ACCSwitchingEnv._apply_action`` over the batch: the force saturated on the ego's surface, one
        RK4 step of :func:`~safe_envs.acc.plant.plant_rhs` with the constants of each column's surface at
        each stage (and, with the random lead, its surface's acceleration bound)."""
        one, st = self.single, self.state
        random_lead = one.lead_profile == "random"
        force, self._saturated[idx] = friction_limited_force(
            actions[:, 0] * self.action_scale, self._ice(st.x[idx, 0])
        )
        a_lead = np.broadcast_to(self._lead_command(idx), idx.shape)

        def surfaces(y: np.ndarray) -> np.ndarray:
            """0/1: the ego on dry/ice, + 2 with the random lead on ice."""
            keys = self._ice(y[0]).astype(np.int64)
            return keys + 2 * self._ice(y[0] + y[2]) if random_lead else keys

        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            out = np.empty_like(y)
            for key, cols in _groups(surfaces(y)):
                road = ROAD_MODES["ice" if key & 1 else "dry"]
                lead_max = lead_accel_limit(bool(key & 1), bool(key & 2)) if random_lead else None
                out[:, cols] = plant_rhs(
                    y[:, cols], force[cols], a_lead[cols], road, lead_max, one.mass_scale, one.friction_scale
                )
            return out

        s = rk4(rhs, np.vstack([st.x[idx].T, st.v_lead[idx]]), self.dt)  # (4, len(idx))
        s[1] = np.maximum(s[1], 0.0)
        s[3] = np.maximum(s[3], 0.0)
        st.x[idx], st.v_lead[idx] = s[:3].T, s[3]
        if not random_lead:  # the lead's acceleration over the period just simulated
            st.a_lead[idx] = lead_acceleration(s[3], a_lead)
            return
        for key, cols in _groups(surfaces(s)):
            limit = lead_accel_limit(bool(key & 1), bool(key & 2))
            st.a_lead[idx[cols]] = lead_acceleration(s[3, cols], a_lead[cols], limit)

    def _road_rows(self, ice: np.ndarray) -> np.ndarray:
        """``[f0, f1, f2, c_d]`` of the surfaces ``ice`` ``(B,)``, ``(B, 4)``."""
        return _ROADS[ice.astype(np.int64)]

    def _barriers(self, idx: np.ndarray) -> np.ndarray:
        """``ACCSwitchingEnv._barriers``: ``true_model`` with the constants of the surface under the ego."""
        x, st = self.state.x[idx], self.state
        params = np.column_stack([st.v_lead[idx], self._road_rows(self._ice(x[:, 0]))])
        return batched_barriers(self.true_model, x, params)

    def _model_ice(self, estimate: np.ndarray) -> np.ndarray:
        one = self.single
        return np.asarray(
            model_on_ice(one.shield_model, estimate.T, one.ice_segments, one.preview_s), dtype=bool
        )

    def _shield_params(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        v_lead = self.state.v_lead[idx]
        if self.single.shield_model.startswith("oracle"):  # [v_lead, f0, f1, f2, c_d] of the model's mode
            return np.column_stack([v_lead, self._road_rows(self._model_ice(estimate))])
        return v_lead[:, None].copy()

    def _extra_info(self, idx: np.ndarray, estimate: np.ndarray, h: np.ndarray) -> Info:
        st = self.state
        ice = self._ice(st.x[idx, 0])
        return {
            "lead_speed": st.v_lead[idx],
            "lead_accel": st.a_lead[idx],
            "mode": _MODES[ice.astype(np.int64)],
            "model_mode": _MODES[self._model_ice(estimate).astype(np.int64)],
            "force_saturated": self._saturated[idx].copy(),
        }

    def _observation(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        ice = self._ice(self.state.x[idx, 0]).astype(np.float64)
        return np.stack([estimate[:, 1], estimate[:, 2], self.state.v_lead[idx], ice], axis=1)

    def nominal_policy(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        """:meth:`ACCSwitchingEnv.nominal_policy` over the batch: :func:`~safe_envs.acc.control.clf_action`
        at the estimated speeds with the constants of the model's mode (one call per mode present)."""
        high = float(self.single_action_space.high[0])
        out = np.empty((len(idx), 1), dtype=np.float32)
        for key, cols in _groups(self._model_ice(estimate).astype(np.int64)):
            road = ROAD_MODES["ice" if key else "dry"]
            out[cols] = clf_action(estimate[cols, 1], road, self.action_scale, high, CLF_RATE)
        return out
