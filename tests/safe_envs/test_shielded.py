"""Shielded twins: every env is reachable shielded from an id alone (tools that only take an id)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs
from shields import CBFShield, RecordSafetyStatistics, VectorCBFShield, VectorRecordSafetyStatistics
from tests.compat import requires_gymnasium_1, skip_without_extras
from tests.safe_envs.fast_kwargs import FAST_KWARGS
from tests.safe_envs.vector_compare import same_infos, same_step

TWINS = sorted(safe_envs.SHIELDED_IDS)
BATCHED_TWINS = [t for t in TWINS if "vector_entry_point" in safe_envs.ENV_IDS[safe_envs.SHIELDED_IDS[t]]]
# short episodes of 10-20 steps, so 40 steps see several ends in each sub-env, and settings where the
# shield acts on the actions at the upper bound (a small CBF rate; the suspension's bump in the first steps)
SHORT_KWARGS = {
    "safe_envs/ACC-v2": {"dt": 0.2, "duration_s": 2.0, "randomize_start": True},
    "safe_envs/ACCSwitching-v1": {"duration_s": 0.5, "dt": 0.05, "cbf_rate": 0.2},
    "safe_envs/QuadrotorVIO-v2": {"duration_s": 0.3},
    "safe_envs/ActiveSuspension-v2": {"duration_s": 0.2, "dt": 0.02},
    "safe_envs/TractorTrailerTurn-v2": {"duration_s": 2.0},
    "safe_envs/TractorTrailerClutter-v2": {"duration_s": 2.0},
    "safe_envs/TractorTrailerCourse-v2": {"duration_s": 2.0, "n_obstacles": 3},
}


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


@pytest.mark.parametrize("twin", ["safe_envs/ACCShielded-v2", "safe_envs/TractorTrailerTurnShielded-v2"])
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
    env = gym.make("safe_envs/ACCShielded-v2", shield={"margin": 0.1}, stats={"stats_key": "safe"})
    assert env.get_wrapper_attr("margin") == 0.1
    env.reset(seed=0)
    done = False
    while not done:
        *_, term, trunc, info = env.step(env.action_space.high)
        done = term or trunc
    assert "safe" in info and info["safe"]["violated"] is False
    with pytest.raises(TypeError, match="shield must be a dict"):
        gym.make("safe_envs/ACCShielded-v2", shield="daqp")


def test_cleanrl_style_loop_on_a_shielded_id():
    """A training loop that only knows an id: make + RecordEpisodeStatistics + a vector env."""
    env_id = "safe_envs/ACCShielded-v2"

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


def test_twins_of_batched_envs_register_a_vector_entry_point():
    assert set(BATCHED_TWINS) == {shielded_id for shielded_id in TWINS if "Highway" not in shielded_id}
    for twin in TWINS:
        batched = twin in BATCHED_TWINS
        assert (gym.spec(twin).vector_entry_point is not None) == batched, twin
        assert ("base_vector_entry_point" in gym.spec(twin).kwargs) == batched, twin


@requires_gymnasium_1
def test_make_vec_of_a_twin_is_the_batched_shielded_stack():
    from safe_envs.acc.vector import ACCVectorEnv

    env = gym.make_vec(
        "safe_envs/ACCShielded-v2", 8, shield={"margin": 0.1}, stats={"stats_key": "safe"}, duration_s=1.0
    )
    assert isinstance(env, VectorRecordSafetyStatistics) and isinstance(env.env, VectorCBFShield)
    assert type(env.unwrapped) is ACCVectorEnv and env.num_envs == 8
    assert env.env.margin == 0.1 and env.stats_key == "safe" and env.unwrapped.duration_s == 1.0
    assert env.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    same = gym.make_vec("safe_envs/ACCShielded-v2", 2, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    assert same.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    sync = gym.make_vec("safe_envs/ACCShielded-v2", 2, vectorization_mode="sync", shield={"margin": 0.1})
    assert isinstance(sync, gym.vector.SyncVectorEnv)
    assert {RecordSafetyStatistics, CBFShield} <= set(_stack(sync.envs[0]))
    assert sync.envs[0].get_wrapper_attr("margin") == 0.1
    with pytest.raises(gym.error.Error, match="vector_kwargs"):  # Gymnasium: autoreset_mode= goes directly
        gym.make_vec("safe_envs/ACCShielded-v2", 2, vector_kwargs={"autoreset_mode": None})
    with pytest.raises(TypeError, match="shield must be a dict"):
        gym.make_vec("safe_envs/ACCShielded-v2", 2, shield="daqp")
    # no batched env: Gymnasium's SyncVectorEnv of single twins
    assert gym.spec("safe_envs/ACCHighwayShielded-v0").vector_entry_point is None


def _drop_wall_time(infos: dict, stats_key: str = "safety") -> None:
    """The episode wall time ``t`` differs between any two runs; everything else must agree."""
    for level in (infos, infos.get("final_info", {})):
        if stats_key in level:
            for key in ("t", "_t"):
                del level[stats_key][key]


@requires_gymnasium_1
@pytest.mark.parametrize("mode", ["NEXT_STEP", "SAME_STEP"])
@pytest.mark.parametrize("twin", BATCHED_TWINS)
def test_batched_twin_equals_the_sync_vector_env_of_single_twins(twin, mode):
    """Observations, rewards, flags and every info array (shield keys and safety statistics included,
    in SyncVectorEnv's layout) agree to 1e-12 over several autoreset episodes; a partial reset of
    sub-envs 1 and 2 staggers the ends, so sub-env 0 ends alone, then the others."""
    autoreset = getattr(gym.vector.AutoresetMode, mode)
    n, kw = 3, SHORT_KWARGS[safe_envs.SHIELDED_IDS[twin]]
    shield = {"record_time": False}  # the solve time is a wall clock too
    batched = gym.make_vec(twin, n, shield=shield, autoreset_mode=autoreset, **kw)
    sync = gym.make_vec(
        twin, n, vectorization_mode="sync", vector_kwargs={"autoreset_mode": autoreset}, shield=shield, **kw
    )
    assert type(batched.unwrapped) is not gym.vector.SyncVectorEnv
    seeds = [11, 12, 13]
    out1, out2 = batched.reset(seed=seeds), sync.reset(seed=seeds)
    np.testing.assert_allclose(out1[0], out2[0], atol=1e-6, rtol=0)
    same_infos(out1[1], out2[1], "reset")
    rng = np.random.default_rng(5)
    low, high = batched.single_action_space.low, batched.single_action_space.high
    summaries = interventions = 0
    for k in range(40):
        if k == 3:
            mask = np.array([False, True, True])
            out1 = batched.reset(options={"reset_mask": mask})
            out2 = sync.reset(options={"reset_mask": mask})
            same_infos(out1[1], out2[1], "partial reset")
        actions = rng.uniform(low, high, (n, *low.shape)).astype(np.float32)
        actions[0] = high  # one sub-env pushes the limit, so the shield acts
        out1, out2 = batched.step(actions), sync.step(actions)
        for out in (out1, out2):
            _drop_wall_time(out[4])
        same_step(out1, out2, f"step {k}")
        info = out1[4].get("final_info", out1[4]) if mode == "SAME_STEP" else out1[4]
        summaries += int(np.sum(info.get("_safety", 0)))
        for level in (out1[4], out1[4].get("final_info", {})):
            interventions += int(np.sum(level.get("shield_intervened", 0)))
    assert summaries >= 2 * n  # several episodes ended, each with its statistics
    assert interventions > 0
