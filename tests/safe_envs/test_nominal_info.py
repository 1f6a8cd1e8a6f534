"""``nominal_info``: the nominal controller on demand (single and batched envs, the RL training stack).

With ``nominal_info=False`` an env leaves ``nominal_action`` out of its info and runs its nominal
controller only when :meth:`~safe_envs.core.SafeEnv.nominal_action` is called; everything else the env
does (observations, rewards, flags, every other info key) is the same as with the default. The
controllers are deterministic functions of the estimate, so within one process the on-demand action
equals the one the info carried, and trajectories are compared exactly.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from tests.safe_envs.fast_kwargs import FAST_KWARGS

IDS = [
    "safe_envs/ACC-v2",
    "safe_envs/ActiveSuspension-v2",
    "safe_envs/QuadrotorVIO-v2",
    "safe_envs/TractorTrailerTurn-v2",
    "safe_envs/TractorTrailerCourse-v2",
]
STEPS = 15


def _rollout(env_id: str, nominal_info: bool) -> tuple[list[dict], list[np.ndarray], list[np.ndarray]]:
    env = gym.make(env_id, nominal_info=nominal_info, **FAST_KWARGS.get(env_id, {}))
    rng = np.random.default_rng(3)
    infos, obs, on_demand = [], [], []
    try:
        o, info = env.reset(seed=11)
        infos.append(info)
        obs.append(o)
        on_demand.append(env.unwrapped.nominal_action())
        for _ in range(STEPS):
            a = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
            o, r, term, trunc, info = env.step(a)
            infos.append({**info, "reward": r, "terminated": term, "truncated": trunc})
            obs.append(o)
            on_demand.append(env.unwrapped.nominal_action())
            if term or trunc:
                break
    finally:
        env.close()
    return infos, obs, on_demand


@pytest.mark.parametrize("env_id", IDS)
def test_nominal_on_demand_equals_the_info_and_changes_nothing_else(env_id: str) -> None:
    on_infos, on_obs, on_demand_on = _rollout(env_id, True)
    off_infos, off_obs, on_demand_off = _rollout(env_id, False)
    assert len(on_infos) == len(off_infos)
    for k, (a, b) in enumerate(zip(on_infos, off_infos, strict=True)):
        assert "nominal_action" in a and "nominal_action" not in b, k
        np.testing.assert_array_equal(on_demand_on[k], a["nominal_action"])
        np.testing.assert_array_equal(on_demand_off[k], a["nominal_action"])
        np.testing.assert_array_equal(on_obs[k], off_obs[k])
        for key in a.keys() - {"nominal_action", "mpc_status"}:
            np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key]), err_msg=f"{key} at {k}")
        if "mpc_status" in a:  # the tractor-trailer: its solver's status belongs to the nominal info
            assert b["mpc_status"] == "off" and a["mpc_status"] != "off"


def test_tractor_nominal_policy_has_no_side_effect() -> None:
    env = gym.make("safe_envs/TractorTrailerTurn-v2").unwrapped
    _, info = env.reset(seed=0)
    before = env.last_mpc
    u = env.nominal_policy(info["state_estimate"])
    assert env.last_mpc is before
    np.testing.assert_array_equal(u, info["nominal_action"])
    assert u.shape == env.action_space.shape
    env.close()


@pytest.mark.parametrize("value", [1, "no", None])
def test_nominal_info_must_be_a_bool(value: object) -> None:
    with pytest.raises((TypeError, ValueError), match="nominal_info"):
        gym.make("safe_envs/ACC-v2", nominal_info=value)


def test_nominal_action_needs_reset() -> None:
    env = gym.make("safe_envs/ACC-v2", nominal_info=False).unwrapped
    with pytest.raises(gym.error.ResetNeeded):
        env.nominal_action()


@pytest.mark.parametrize("env_id", ["safe_envs/ACC-v2", "safe_envs/TractorTrailerTurn-v2"])
def test_batched_nominal_on_demand(env_id: str) -> None:
    n = 4
    venvs = {
        flag: gym.make_vec(env_id, n, vectorization_mode="vector_entry_point", nominal_info=flag)
        for flag in (True, False)
    }
    rng = np.random.default_rng(5)
    try:
        _, on = venvs[True].reset(seed=2)
        _, off = venvs[False].reset(seed=2)
        for _ in range(5):
            assert "nominal_action" in on and "nominal_action" not in off
            np.testing.assert_array_equal(venvs[False].unwrapped.nominal_actions(), on["nominal_action"])
            a = rng.uniform(-1.0, 1.0, venvs[True].action_space.shape).astype(np.float32)
            a = np.clip(a, venvs[True].action_space.low, venvs[True].action_space.high)
            o1, r1, *_, on = venvs[True].step(a)
            o2, r2, *_, off = venvs[False].step(a)
            np.testing.assert_array_equal(o1, o2)
            np.testing.assert_array_equal(r1, r2)
    finally:
        for v in venvs.values():
            v.close()


def test_training_env_kwargs_turn_the_nominal_off() -> None:
    from agents.rl import training_env_kwargs

    assert training_env_kwargs("safe_envs/ACC-v2") == {"nominal_info": False}
    assert training_env_kwargs("safe_envs/ACC-v2", {"nominal_info": True}) == {"nominal_info": True}
    # a shielded twin takes **kwargs: nothing is added (its constructor cannot be listed)
    assert "nominal_info" not in training_env_kwargs("safe_envs/ACCShielded-v2")
