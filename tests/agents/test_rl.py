"""RL under the shield: the replay buffer holds applied actions; a tiny training run works."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO, SAC

import safe_envs  # noqa: F401
from agents.rl import make_training_env, store_applied_actions
from scripts.train import TrainConfig, train


def test_replay_buffer_fills_within_bounds():
    env = make_training_env("safe_envs/ACC-v2", env_kwargs={"duration_s": 2.0})
    model = store_applied_actions(SAC)("MlpPolicy", env, learning_starts=10_000, seed=0, buffer_size=1000)
    model.learn(total_timesteps=150)
    stored = model.replay_buffer.actions[: model.replay_buffer.pos, 0, 0]
    assert stored.shape[0] == 150
    assert np.all(np.abs(stored) <= 1.0 + 1e-6)
    with pytest.raises(TypeError, match="off-policy"):
        store_applied_actions(PPO)


def test_stored_action_is_the_shield_output():
    # 0.2 s steps: within 120 random steps the gap closes enough for the shield to act
    env = make_training_env("safe_envs/ACC-v2", env_kwargs={"dt": 0.2, "duration_s": 24.0})
    model = store_applied_actions(SAC)("MlpPolicy", env, learning_starts=10_000, seed=1, buffer_size=1000)
    applied = []

    from stable_baselines3.common.callbacks import BaseCallback

    class Grab(BaseCallback):
        def _on_step(self):
            applied.append(float(self.locals["infos"][0]["shield_applied"][0]))
            requested = float(self.locals["infos"][0]["shield_requested"][0])
            applied[-1] = (applied[-1], requested)
            return True

    model.learn(total_timesteps=120, callback=Grab())
    stored = model.replay_buffer.actions[:120, 0, 0]
    app = np.array([a for a, _ in applied])
    req = np.array([r for _, r in applied])
    np.testing.assert_allclose(stored, app, atol=1e-6)
    assert np.any(np.abs(app - req) > 1e-3), "the shield never intervened: the test would be vacuous"


def test_train_smoke():
    result = train(TrainConfig(steps=300, eval_episodes=1, env_kwargs={"duration_s": 2.0}))
    assert result["eval_shield_on"]["violation_rate"] == 0.0
    assert result["training_episodes"] >= 1


def test_safety_logger_callback_sends_episode_aggregates_to_the_logger():
    from stable_baselines3.common.logger import configure

    from agents.rl import LOGGED_STATS, SafetyLoggerCallback

    env = gym.make("safe_envs/ACCShielded-v2", duration_s=0.5)  # 25-step episodes
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0)
    logger = configure(None, [])
    model.set_logger(logger)
    seen: dict = {}
    callback = SafetyLoggerCallback()
    original = logger.dump

    def dump(step=0):
        seen.update(logger.name_to_value)
        original(step)

    logger.dump = dump
    model.learn(total_timesteps=128, callback=callback)
    assert callback.episodes >= 4 and callback.violated_episodes == 0
    assert {f"safety/{k}" for k in LOGGED_STATS} <= set(seen)
    assert seen["safety/violated"] == 0.0 and seen["safety/cost"] == 0.0


def test_learn_recording_counts_every_step_and_intervention():
    from agents.rl import learn_recording, make_agent

    env = make_training_env("safe_envs/ACC-v2", env_kwargs={"dt": 0.2, "duration_s": 24.0})  # 120 steps
    model = make_agent("ppo", env, steps=240, seed=0, shield=True, n_steps=120, batch_size=60)
    log = learn_recording(model, 240)
    assert log.steps == log.shielded_steps == 240
    assert [e["step"] for e in log.episodes] == [120, 240]
    per_episode = sum(round(e["intervention_rate"] * e["l"]) for e in log.episodes)
    assert log.intervened_steps == per_episode > 0
    assert log.intervention_rate == log.intervened_steps / 240
    assert log.totals() == {"episodes": 2, "violation_episodes": 0, "violation_steps": 0}
    with pytest.raises(ValueError, match="algo"):
        make_agent("dqn", env, steps=10, seed=0, shield=True)
