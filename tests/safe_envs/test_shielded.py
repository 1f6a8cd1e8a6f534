"""Shielded twins: every env is reachable shielded from an id alone (tools that only take an id)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs
from shields import CBFShield, RecordSafetyStatistics
from tests.compat import skip_without_extras
from tests.safe_envs.fast_kwargs import FAST_KWARGS

TWINS = sorted(safe_envs.SHIELDED_IDS)


def make(twin: str, **kwargs) -> gym.Env:
    skip_without_extras(twin)
    return gym.make(twin, **{**FAST_KWARGS[safe_envs.SHIELDED_IDS[twin]], **kwargs})


def _stack(env: gym.Env) -> list[type]:
    kinds = []
    while isinstance(env, gym.Wrapper):
        kinds.append(type(env))
        env = env.env
    return kinds


def test_every_env_has_a_twin():
    assert set(safe_envs.SHIELDED_IDS.values()) == set(safe_envs.ENV_IDS)
    assert all(twin in gym.registry for twin in TWINS)


@pytest.mark.parametrize("twin", TWINS)
def test_twin_is_the_env_under_shield_and_statistics(twin):
    env = make(twin)
    base = gym.make(safe_envs.SHIELDED_IDS[twin], **FAST_KWARGS[safe_envs.SHIELDED_IDS[twin]])
    assert type(env.unwrapped) is type(base.unwrapped)
    assert CBFShield in _stack(env) and RecordSafetyStatistics in _stack(env)
    _, info = env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert "shield_status" in info and "h" in info
    env.close()


@pytest.mark.parametrize("twin", ["safe_envs/ACCShielded-v1", "safe_envs/TractorTrailerTurnShielded-v1"])
def test_spec_rebuilds_the_same_shielded_env(twin):
    env = make(twin, shield={"solver": "daqp", "record_time": False})
    again = gym.make(env.spec)
    assert again.spec.kwargs == env.spec.kwargs
    for e in (env, again):
        e.action_space.seed(3)
    (oa, ia), (ob, ib) = env.reset(seed=3), again.reset(seed=3)
    for _ in range(10):
        a = env.action_space.sample()
        again.action_space.sample()
        oa, *_, ia = env.step(a)
        ob, *_, ib = again.step(a)
        np.testing.assert_array_equal(oa, ob)
        assert ia["shield_status"] == ib["shield_status"]
    assert again.get_wrapper_attr("filter").solver_name == "daqp"


def test_shield_and_stats_options_travel_through_make():
    env = gym.make("safe_envs/ACCShielded-v1", shield={"margin": 0.1}, stats={"stats_key": "safe"})
    assert env.get_wrapper_attr("margin") == 0.1
    env.reset(seed=0)
    done = False
    while not done:
        *_, term, trunc, info = env.step(env.action_space.high)
        done = term or trunc
    assert "safe" in info and info["safe"]["violated"] is False
    with pytest.raises(TypeError, match="shield must be a dict"):
        gym.make("safe_envs/ACCShielded-v1", shield="daqp")


def test_cleanrl_style_loop_on_a_shielded_id():
    """A training loop that only knows an id: make + RecordEpisodeStatistics + a vector env."""
    env_id = "safe_envs/ACCShielded-v1"

    def thunk():
        return gym.wrappers.RecordEpisodeStatistics(gym.make(env_id, duration_s=1.0))

    envs = gym.vector.SyncVectorEnv([thunk for _ in range(2)])
    envs.action_space.seed(0)
    envs.reset(seed=0)
    episodes = safety = 0
    for _ in range(300):
        *_, infos = envs.step(envs.action_space.sample())
        if "final_info" in infos:  # gymnasium 0.29: same-step autoreset, last infos in final_info
            finals = [i for i in infos["final_info"] if i is not None]
            episodes += sum("episode" in i for i in finals)
            safety += sum("safety" in i for i in finals)
            assert not any(i["safety"]["violated"] for i in finals if "safety" in i)
        else:
            episodes += int(np.sum(infos.get("_episode", 0)))
            safety += int(np.sum(infos.get("_safety", 0)))
            if "safety" in infos:
                assert not np.any(infos["safety"]["violated"][infos["_safety"]])
    assert episodes >= 4 and safety == episodes
    envs.close()


@pytest.mark.parametrize("twin", TWINS)
def test_sb3_check_env_and_make_vec_env(twin):
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env
    from stable_baselines3.common.env_util import make_vec_env

    check_env(make(twin), warn=True)
    venv = make_vec_env(twin, n_envs=1, env_kwargs=FAST_KWARGS[safe_envs.SHIELDED_IDS[twin]])
    venv.reset()
    venv.step(np.array([venv.action_space.sample()]))
    venv.close()
    assert sb3
