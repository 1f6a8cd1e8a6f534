"""SB3VecEnv: episode ends and terminal observations as DummyVecEnv over Monitor; PPO trains on it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
if not hasattr(gym.vector, "AutoresetMode"):  # pragma: no cover - gymnasium 0.29
    pytest.skip("SB3 >= 2.3 needs gymnasium 1.x; the 0.29 path is the SAME_STEP one", allow_module_level=True)

from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import safe_envs  # noqa: F401
from agents.sb3 import SB3VecEnv, make_sb3_vec_env, split_infos
from shields import CBFShield, RecordSafetyStatistics, VectorCBFShield, VectorRecordSafetyStatistics

ACC = "safe_envs/ACC-v2"
UNBATCHED = "tests/ACCUnbatched-v0"  # registered by a test: an id without a vector_entry_point
KW = {"dt": 0.2, "duration_s": 3.0, "randomize_start": True}  # 15-step episodes: several ends per run
N = 3
SAME, NEXT = gym.vector.AutoresetMode.SAME_STEP, gym.vector.AutoresetMode.NEXT_STEP


def _vec(mode, n=N):
    return gym.make_vec(
        ACC, num_envs=n, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **KW
    )


def _dummy(shield: bool):
    def make():
        env = gym.make(ACC, **KW)
        return Monitor(CBFShield(env) if shield else env)

    return DummyVecEnv([make] * N)


def _compare(adapter, reference, steps=40, atol=0.0):
    adapter.seed(7)
    reference.seed(7)
    np.testing.assert_allclose(adapter.reset(), reference.reset(), atol=atol, rtol=0)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(steps):
        actions = rng.uniform(-1, 1, (N, 1)).astype(np.float32)
        actions[0] = 1.0  # full throttle: the shield must act
        obs_a, rew_a, done_a, infos_a = adapter.step(actions)
        obs_r, rew_r, done_r, infos_r = reference.step(actions)
        np.testing.assert_array_equal(done_a, done_r)
        np.testing.assert_allclose(obs_a, obs_r, atol=atol, rtol=0)
        np.testing.assert_allclose(rew_a, rew_r, atol=max(atol, 1e-6), rtol=0)
        for ia, ir in zip(infos_a, infos_r, strict=True):
            assert ia["TimeLimit.truncated"] == ir["TimeLimit.truncated"]
            assert ("terminal_observation" in ia) == ("terminal_observation" in ir)
            if "terminal_observation" in ir:
                ends += 1
                np.testing.assert_allclose(ia["terminal_observation"], ir["terminal_observation"], atol=atol)
            np.testing.assert_allclose(ia["h"], ir["h"], atol=max(atol, 1e-9))
            if "shield_applied" in ir:
                np.testing.assert_allclose(ia["shield_applied"], ir["shield_applied"], atol=atol)
        for ra, rr in zip(adapter.reset_infos, reference.reset_infos, strict=True):
            assert ra.keys() >= {"h", "state_estimate"}
            np.testing.assert_allclose(ra["state_estimate"], rr["state_estimate"], atol=atol)
    assert ends >= 2 * N  # episodes really ended (15 steps each)
    return ends


def test_next_step_vector_env_matches_dummy_vec_env_of_monitors_exactly():
    _compare(SB3VecEnv(_vec(NEXT)), _dummy(shield=False))


def test_shielded_same_step_vector_env_matches_shielded_monitors():
    adapter = SB3VecEnv(VectorCBFShield(_vec(SAME)))
    _compare(adapter, _dummy(shield=True), atol=1e-5)  # batched vs single QP solves (tests/shields)


def test_shielded_next_step_vector_env_matches_shielded_monitors():
    # partial resets through the shield and the statistics (supports_reset_mask)
    adapter = SB3VecEnv(VectorRecordSafetyStatistics(VectorCBFShield(_vec(NEXT))))
    _compare(adapter, _dummy(shield=True), atol=1e-5)


def test_stateful_wrapper_over_next_step_env_is_refused():
    with pytest.raises(ValueError, match="supports_reset_mask"):
        SB3VecEnv(gym.wrappers.vector.RecordEpisodeStatistics(VectorCBFShield(_vec(NEXT))))
    with pytest.raises(ValueError, match="autoreset_mode"):
        SB3VecEnv(_vec(gym.vector.AutoresetMode.DISABLED))
    with pytest.raises(TypeError, match="VectorEnv"):
        SB3VecEnv(gym.make(ACC))


def test_attributes_methods_and_options():
    env = SB3VecEnv(VectorCBFShield(_vec(SAME)))
    assert env.get_attr("dt") == [0.2] * N
    env.set_attr("goal_speed_test", 1.5, indices=[1])
    assert env.get_attr("goal_speed_test", indices=1) == [1.5]
    assert len(env.env_method("nominal_policy", np.zeros(3), indices=[0, 2])) == 2
    assert env.env_is_wrapped(gym.wrappers.PassiveEnvChecker) == [True] * N
    env.set_options([{}, {}, {"x": 1}])
    with pytest.raises(ValueError, match="one options dict"):
        env.reset()


def test_split_infos_keeps_masks_and_nesting():
    infos = {
        "h": np.array([1.0, 2.0]),
        "_h": np.array([True, True]),
        "final_info": {"r": np.array([0.0, 3.0]), "_r": np.array([False, True])},
        "_final_info": np.array([False, True]),
    }
    assert split_infos(infos, 2) == [{"h": 1.0}, {"h": 2.0, "final_info": {"r": 3.0}}]


def test_ppo_trains_on_a_shielded_vector_env():
    env = SB3VecEnv(VectorCBFShield(_vec(SAME, n=4)))
    from stable_baselines3.common.callbacks import BaseCallback

    seen = {"ends": 0}

    class Count(BaseCallback):
        def _on_step(self):
            for info in self.locals["infos"]:
                seen["ends"] += "terminal_observation" in info
                assert "shield_applied" in info
            return True

    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=256, callback=Count())
    assert model.num_timesteps == 256
    assert seen["ends"] == 4 * (64 // 15)  # every sub-env's 15-step episodes, reset in the step
    assert np.all(np.isfinite(model.rollout_buffer.returns))


@pytest.mark.parametrize("shield", [False, True])
def test_natively_batched_env_matches_monitors(shield):
    # bare: NEXT_STEP through reset_mask; shielded: SAME_STEP under the vector shield
    quad = "safe_envs/QuadrotorVIO-v2"
    kw = {"duration_s": 0.3}  # 15 steps
    mode = SAME if shield else NEXT
    native = gym.make_vec(
        quad, num_envs=N, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kw
    )
    adapter = SB3VecEnv(VectorCBFShield(native) if shield else native)
    wrap = CBFShield if shield else (lambda env: env)
    reference = DummyVecEnv([lambda: Monitor(wrap(gym.make(quad, **kw)))] * N)
    adapter.seed(3)
    reference.seed(3)
    np.testing.assert_allclose(adapter.reset(), reference.reset(), atol=1e-6, rtol=0)
    rng = np.random.default_rng(1)
    ends = 0
    for _ in range(35):
        actions = rng.uniform(-1, 1, (N, 2)).astype(np.float32)
        obs_a, rew_a, done_a, infos_a = adapter.step(actions)
        obs_r, rew_r, done_r, infos_r = reference.step(actions)
        np.testing.assert_array_equal(done_a, done_r)
        np.testing.assert_allclose(obs_a, obs_r, atol=1e-6, rtol=0)
        np.testing.assert_allclose(rew_a, rew_r, atol=1e-6, rtol=0)
        for ia, ir in zip(infos_a, infos_r, strict=True):
            assert ("terminal_observation" in ia) == ("terminal_observation" in ir)
            if "terminal_observation" in ir:
                ends += 1
                np.testing.assert_allclose(ia["terminal_observation"], ir["terminal_observation"], atol=1e-6)
            np.testing.assert_allclose(ia["state_estimate"], ir["state_estimate"], atol=1e-9)
            if shield:
                np.testing.assert_allclose(ia["shield_applied"], ir["shield_applied"], atol=1e-6)
    assert ends == 2 * N


def test_make_sb3_vec_env_picks_the_batched_env_and_same_step():
    env = make_sb3_vec_env("safe_envs/QuadrotorVIO-v2", 4, shield_kwargs={"margin": 0.1}, seed=5)
    assert type(env.venv.unwrapped).__name__ == "QuadrotorVIOVectorEnv"
    assert env.mode == "same_step" and env.venv.env.margin == 0.1
    assert env.reset().shape == (4, 8)
    assert type(make_sb3_vec_env(ACC, 2).venv.unwrapped).__name__ == "ACCVectorEnv"
    assert type(make_sb3_vec_env("safe_envs/ACCSwitching-v1", 2).venv.unwrapped).__name__ == (
        "ACCSwitchingVectorEnv"
    )
    if UNBATCHED not in gym.registry:
        gym.register(UNBATCHED, entry_point="safe_envs.acc:ACCEnv")  # no vector_entry_point
    plain = make_sb3_vec_env(UNBATCHED, 2, shield=False, env_kwargs={"duration_s": 1.0})
    assert isinstance(plain.venv, VectorRecordSafetyStatistics)
    assert isinstance(plain.venv.env, gym.vector.SyncVectorEnv) and plain.get_attr("duration_s") == [1.0, 1.0]
    twin = make_sb3_vec_env("safe_envs/ACCShielded-v2", 2, shield=False, stats_kwargs={"stats_key": "s"})
    assert isinstance(twin.venv, VectorRecordSafetyStatistics) and twin.venv.stats_key == "s"
    assert isinstance(twin.venv.env, VectorCBFShield)  # the batched twin's own layers, not added twice
    with pytest.raises(ValueError, match="need shield=True"):
        make_sb3_vec_env(ACC, 2, shield=False, shield_kwargs={"margin": 0.1})
    with pytest.raises(ValueError, match="shielded twin"):
        make_sb3_vec_env("safe_envs/ACCShielded-v2", 2)
    with pytest.raises(ValueError, match="autoreset_mode"):
        make_sb3_vec_env(ACC, 2, autoreset_mode=gym.vector.AutoresetMode.DISABLED)


def _single_stack(shield: bool, mode):
    """The reference: a SyncVectorEnv of single envs under RecordSafetyStatistics (shielded or not) and
    SB3's Monitor, in autoreset mode ``mode``."""

    def make():
        env = gym.make(ACC, **KW)
        return Monitor(RecordSafetyStatistics(CBFShield(env) if shield else env))

    return SB3VecEnv(gym.vector.SyncVectorEnv([make] * N, autoreset_mode=mode))


@pytest.mark.parametrize("shield", [False, True])
@pytest.mark.parametrize("mode", ["NEXT_STEP", "SAME_STEP"])
def test_make_sb3_vec_env_episodes_and_statistics_match_single_env_wrappers(mode, shield):
    """``info["episode"]`` (SB3's Monitor) and ``info["safety"]`` (RecordSafetyStatistics) of every
    finished episode agree with single-env wrappers: return, length, violations, shield activity."""
    autoreset = getattr(gym.vector.AutoresetMode, mode)
    adapter = make_sb3_vec_env(ACC, N, shield=shield, env_kwargs=KW, autoreset_mode=autoreset)
    assert adapter.mode == mode.lower()
    reference = _single_stack(shield, autoreset)
    adapter.seed(3)
    reference.seed(3)
    adapter.reset()
    reference.reset()
    rng = np.random.default_rng(2)
    episodes = violated = interventions = 0
    for _ in range(50):
        actions = rng.uniform(-1, 1, (N, 1)).astype(np.float32)
        actions[0] = 1.0  # full throttle: violations without the shield, interventions with it
        _, rew_a, done_a, infos_a = adapter.step(actions)
        _, rew_r, done_r, infos_r = reference.step(actions)
        np.testing.assert_array_equal(done_a, done_r)
        np.testing.assert_allclose(rew_a, rew_r, atol=1e-6, rtol=0)
        for ia, ir in zip(infos_a, infos_r, strict=True):
            assert ("episode" in ia) == ("episode" in ir) == ("safety" in ia) == ("safety" in ir)
            if "episode" not in ir:
                continue
            episodes += 1
            assert ia["episode"]["l"] == ir["episode"]["l"]
            assert ia["episode"]["r"] == pytest.approx(ir["episode"]["r"], abs=2e-6)  # both rounded to 1e-6
            sa, sr = ia["safety"], ir["safety"]
            for key in ("l", "violation_steps", "violated", "collision", "relaxed_steps", "infeasible_steps"):
                assert sa[key] == sr[key], key
            for key in ("r", "cost", "min_h", "max_penetration", "intervention_rate", "mean_correction"):
                assert float(sa[key]) == pytest.approx(sr[key], abs=1e-9), key
            violated += bool(sa["violated"])
            interventions += round(float(sa["intervention_rate"]) * int(sa["l"]))
    assert episodes >= 2 * N  # several 15-step episodes per sub-env (fewer steps where one collides)
    if shield:
        assert interventions > 0 and violated == 0
    else:
        assert violated > 0  # the statistics compared do count violations


@pytest.mark.parametrize("mode", ["NEXT_STEP", "SAME_STEP"])
def test_ppo_logs_ep_rew_mean_and_safety_statistics_out_of_the_box(mode):
    from stable_baselines3.common.logger import KVWriter, Logger

    from agents.rl import SafetyLoggerCallback

    class Capture(KVWriter):
        def __init__(self):
            self.rows = []

        def write(self, key_values, key_excluded, step=0):
            self.rows.append(dict(key_values))

    autoreset = getattr(gym.vector.AutoresetMode, mode)
    env = make_sb3_vec_env(ACC, N, env_kwargs=KW, autoreset_mode=autoreset, seed=0)
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=48, n_epochs=1, seed=0, device="cpu")
    capture = Capture()
    model.set_logger(Logger(folder=None, output_formats=[capture]))
    callback = SafetyLoggerCallback()
    model.learn(total_timesteps=3 * 32 * N, callback=callback, log_interval=1)
    assert len(capture.rows) == 3  # one dump per rollout
    last = capture.rows[-1]
    assert last["rollout/ep_len_mean"] == 15.0  # fixed 15-step episodes, shielded: no collisions
    assert np.isfinite(last["rollout/ep_rew_mean"])
    returns = [ep["r"] for ep in model.ep_info_buffer]
    assert last["rollout/ep_rew_mean"] == pytest.approx(np.mean(returns), rel=1e-6)
    # every finished episode reached the callback with its statistics: 96 steps of 3 sub-envs -> 6 each
    assert callback.episodes == N * (3 * 32 // 15) == len(returns)
    assert last["safety/episodes"] == callback.episodes and last["safety/violated_episodes"] == 0
    assert 0.0 < last["safety/intervention_rate"] <= 1.0 and last["safety/violated"] == 0.0
