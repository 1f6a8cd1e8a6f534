"""The Safety-Gymnasium 6-tuple adapter: cost is info['cost'], everything else passes through."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.safety_gymnasium import SafetyGymnasiumStep


def test_six_tuple_matches_the_five_tuple_and_info_cost():
    plain = gym.make("safe_envs/ACC-v2")
    adapted = SafetyGymnasiumStep(gym.make("safe_envs/ACC-v2"))
    plain.reset(seed=1)
    adapted.reset(seed=1)
    costs = []
    for _ in range(1000):
        a = plain.action_space.high  # unshielded full throttle: violations happen
        o1, r1, t1, u1, i1 = plain.step(a)
        o2, r2, c2, t2, u2, i2 = adapted.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert (r1, t1, u1) == (r2, t2, u2) and c2 == i1["cost"] == i2["cost"]
        costs.append(c2)
        if t1 or u1:
            break
    assert max(costs) == 1.0


def test_adapter_needs_a_cost():
    class NoCost(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (1,))
        action_space = gym.spaces.Box(-1, 1, (1,))

        def reset(self, *, seed=None, options=None):
            return np.zeros(1, np.float32), {}

        def step(self, action):
            return np.zeros(1, np.float32), 0.0, False, False, {}

    env = SafetyGymnasiumStep(NoCost())
    env.reset()
    with pytest.raises(KeyError, match="cost"):
        env.step(np.zeros(1))
    with pytest.raises(TypeError, match=r"gymnasium\.Env"):
        SafetyGymnasiumStep("ACC")
