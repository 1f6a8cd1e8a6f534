"""PPO-Lagrangian (agents.lagrangian): the GAE of the cost, the multiplier step, the wiring from
``info["cost"]`` to the multiplier, and saving. Tiny budgets: these check the algebra, not learning."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.env_util import make_vec_env

from agents.lagrangian import PPOLagrangian, combined_advantages, gae, multiplier_step


class CostlyEnv(gym.Env):
    """Episodes of ``length`` steps; reward = the action, cost = ``cost`` on every step."""

    def __init__(self, length: int = 10, cost: float = 1.0) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.length, self.cost, self.t = length, cost, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        obs = np.array([self.t / self.length, 0.0], np.float32)
        return obs, float(action[0]), self.t >= self.length, False, {"cost": self.cost}


def test_gae_matches_a_hand_computation() -> None:
    c = np.array([[1.0], [0.0], [2.0]])
    v = np.array([[0.5], [0.2], [0.1]])
    starts = np.array([[1.0], [0.0], [1.0]])  # a new episode begins at t = 2
    g, lam = 0.9, 0.8
    adv, ret = gae(c, v, starts, np.array([0.3]), np.array([0.0]), g, lam)
    d2 = 2.0 + g * 0.3 - 0.1
    d1 = 0.0 + 0.0 - 0.2  # the step before an episode start does not bootstrap
    d0 = 1.0 + g * 0.2 - 0.5
    expect = np.array([[d0 + g * lam * d1], [d1], [d2]])
    np.testing.assert_allclose(adv, expect, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ret, expect + v, rtol=0, atol=1e-12)


def test_multiplier_step_and_combination() -> None:
    assert multiplier_step(0.0, 5.0, 2.0, 0.1) == pytest.approx(0.3)
    assert multiplier_step(0.1, 0.0, 2.0, 0.1) == 0.0  # projected onto λ ≥ 0
    np.testing.assert_allclose(combined_advantages(np.array([2.0]), np.array([1.0]), 1.0), [0.5])
    with pytest.raises(ValueError, match="multiplier"):
        combined_advantages(np.zeros(1), np.zeros(1), -1.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"cost_limit": -1.0}, "cost_limit"),
        ({"lagrangian_lr": float("nan")}, "lagrangian_lr"),
        ({"initial_multiplier": True}, "initial_multiplier"),
        ({"cost_net_arch": ()}, "cost_net_arch"),
    ],
)
def test_bad_arguments_name_themselves(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PPOLagrangian("MlpPolicy", make_vec_env(CostlyEnv, n_envs=1, seed=0), **kwargs)


def test_the_multiplier_follows_the_episode_cost() -> None:
    """Every episode costs 10 (10 steps × 1) against a limit of 4: each rollout of 20 steps finishes two
    episodes, so λ rises by lr × (10 − 4) per rollout, exactly."""
    venv = make_vec_env(CostlyEnv, n_envs=1, seed=0)
    agent = PPOLagrangian(
        "MlpPolicy", venv, cost_limit=4.0, lagrangian_lr=0.01, n_steps=20, batch_size=20, n_epochs=1, seed=0
    )
    agent.learn(60)  # three rollouts
    assert agent.lagrange_multiplier == pytest.approx(3 * 0.01 * 6.0, rel=1e-12)
    assert agent.episode_cost_estimate() == pytest.approx(10.0)


def test_cost_below_the_limit_drives_the_multiplier_to_zero_and_save_load_round_trips(tmp_path) -> None:
    venv = make_vec_env(CostlyEnv, n_envs=2, seed=0, env_kwargs={"cost": 0.0})
    agent = PPOLagrangian(
        "MlpPolicy",
        venv,
        cost_limit=5.0,
        initial_multiplier=0.2,
        lagrangian_lr=0.05,
        n_steps=16,
        batch_size=32,
        seed=0,
    )
    agent.learn(64)
    assert agent.lagrange_multiplier == 0.0  # 0.2 + 0.05 × (0 − 5) < 0: projected onto λ = 0
    path = tmp_path / "ppol.zip"
    agent.lagrange_multiplier = 0.7
    agent.save(path)
    again = PPOLagrangian.load(path, env=venv)
    assert again.lagrange_multiplier == 0.7
    x = np.zeros((1, 2), np.float32)
    np.testing.assert_array_equal(again.cost_values(x), agent.cost_values(x))
