"""The RL attacker: its reward, its training cache, its determinism and its error without SB3."""

from __future__ import annotations

import sys
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from safe_envs.evaluation import make_run_env, run_episode
from safe_envs.evaluation.policies import make_policy
from safe_envs.evaluation.rl_attacker import (
    AttackerConfig,
    BarrierReward,
    RLAttackPolicy,
    forget_loaded,
    train_attacker,
)

ENV_ID = "safe_envs/ACC-v2"
KWARGS = {"duration_s": 1.0}  # 50 steps of 0.02 s
STEPS = 64


class ScriptedBarriers(gym.Env):
    """Reports the barrier values of a script: ``info["h"]`` = ``H[0]`` at reset, ``H[t]`` after step t."""

    H = [[2.0, 4.0], [1.0, 1.0], [-1.0, 3.0]]
    VIOLATION = [False, False, True]
    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    safety_model = SimpleNamespace(barrier_names=("gap", "speed"))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {"h": np.array(self.H[0])}

    def step(self, action):
        self.t += 1
        info = {"h": np.array(self.H[self.t]), "violation": self.VIOLATION[self.t]}
        return np.zeros(1, np.float32), 123.0, False, self.t == 2, info


def test_reward_is_minus_the_least_normalised_barrier_plus_the_violation_bonus():
    env = BarrierReward(ScriptedBarriers(), violation_bonus=0.5)
    env.reset(seed=0)
    # scales |h(x0)| = (2, 4): step 1 normalised (0.5, 0.25) → r = −0.25
    _, r1, *_, info1 = env.step(np.zeros(1, np.float32))
    assert r1 == pytest.approx(-0.25, abs=1e-12) and info1["attack_min_h"] == pytest.approx(0.25, abs=1e-12)
    # step 2 normalised (−0.5, 0.75), a violation: r = 0.5 + 0.5
    _, r2, *_ = env.step(np.zeros(1, np.float32))
    assert r2 == pytest.approx(1.0, abs=1e-12)
    only_speed = BarrierReward(ScriptedBarriers(), barriers=("sp*",))
    only_speed.reset(seed=0)
    assert only_speed.step(np.zeros(1))[1] == pytest.approx(-0.25, abs=1e-12)  # 1 / 4
    assert only_speed.step(np.zeros(1))[1] == pytest.approx(-0.75 + 1.0, abs=1e-12)  # 3 / 4, bonus 1
    log = BarrierReward(ScriptedBarriers(), shape="log", violation_bonus=0.0)
    log.reset(seed=0)
    assert log.step(np.zeros(1))[1] == pytest.approx(-np.log10(0.25), abs=1e-12)
    assert log.step(np.zeros(1))[1] == pytest.approx(12.0, abs=1e-12)  # past the boundary: the floor 1e-12
    with pytest.raises(ValueError, match="shape"):
        BarrierReward(ScriptedBarriers(), shape="square")
    with pytest.raises(ValueError, match="match none"):
        BarrierReward(ScriptedBarriers(), barriers=("nothing",)).reset()
    with pytest.raises(ValueError, match="violation_bonus"):
        BarrierReward(ScriptedBarriers(), violation_bonus=-1.0)


def test_the_policy_needs_its_env():
    with pytest.raises(ValueError, match="needs the env"):
        make_policy("rl_attack", spaces.Box(-1.0, 1.0, (1,), np.float32))
    with pytest.raises(ValueError, match="total_steps"):
        AttackerConfig(ENV_ID, total_steps=0)


def test_a_missing_sb3_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import raises ImportError
    with pytest.raises(ImportError, match=r"safe-envs\[rl\]"):
        train_attacker(AttackerConfig(ENV_ID, KWARGS, total_steps=STEPS), tmp_path)
    assert not any(tmp_path.iterdir())  # nothing trained, nothing written


def _actions(attacker, observations):
    return np.array([attacker.act(o) for o in observations])


def test_training_is_cached_seeded_and_deterministic(tmp_path):
    pytest.importorskip("stable_baselines3")
    config = AttackerConfig(ENV_ID, KWARGS, total_steps=STEPS)
    first = train_attacker(config, tmp_path / "a")
    assert not first.loaded and first.meta["steps"] == STEPS
    meta = first.path / "meta.json"
    stamp = meta.stat().st_mtime_ns
    assert train_attacker(config, tmp_path / "a") is first  # this process's memory
    forget_loaded()
    again = train_attacker(config, tmp_path / "a")
    assert again.loaded and meta.stat().st_mtime_ns == stamp  # from disk, not retrained

    obs = np.random.default_rng(0).uniform([0.0, 0.0, 0.0], [80.0, 30.0, 30.0], (8, 3))
    np.testing.assert_array_equal(_actions(first, obs), _actions(again, obs))
    twin = train_attacker(config, tmp_path / "b")  # trained again from scratch, same seed
    assert not twin.loaded
    np.testing.assert_array_equal(_actions(first, obs), _actions(twin, obs))
    other = train_attacker(AttackerConfig(ENV_ID, KWARGS, total_steps=STEPS, seed=1), tmp_path / "b")
    assert not np.array_equal(_actions(first, obs), _actions(other, obs))

    env = make_run_env(ENV_ID, True, env_kwargs=KWARGS)
    policy = RLAttackPolicy(env.action_space, env, total_steps=STEPS, cache_dir=tmp_path / "a")
    a, b = run_episode(env, policy, seed=3, record=True), run_episode(env, policy, seed=3, record=True)
    assert policy.attacker is again and a.steps == 50
    np.testing.assert_array_equal(np.array(a.actions), np.array(b.actions))
    assert all(env.action_space.contains(u) for u in a.actions)
