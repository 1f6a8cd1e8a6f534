"""ACCHighway-v0: gap measurement, barrier, safe start, rendering and the shield at small scale."""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.acc_highway import ACCHighwayEnv, highway_safety_model
from shields import CBFShield

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
SMALL = {"vehicles_count": 15, "lanes_count": 3, "duration_s": 8.0}


def test_barrier_matches_hand_derivation():
    m = highway_safety_model(5.0, 1.5, 5.0, 2.0, 5.0)
    x, vl = np.array([0.0, 30.0, 60.0]), 20.0
    c = m.constraints(x, [vl])
    h = 60.0 - 5.0 - 1.5 * 30.0 - 10.0**2 / 10.0
    # hdot = (vl - v) - (T_h + (v - vl)/b) * 5 a
    assert c.h[0] == pytest.approx(h)
    assert c.A[0, 0] == pytest.approx((1.5 + 10.0 / 5.0) * 5.0)
    assert c.b[0] == pytest.approx((vl - 30.0) + 2.0 * h)
    c2 = m.constraints(np.array([0.0, 20.0, 60.0]), [30.0])  # lead faster: braking term off
    assert c2.h[0] == pytest.approx(60.0 - 5.0 - 30.0)


def test_gap_is_bumper_to_bumper_to_lead_in_lane():
    env = gym.make("safe_envs/ACCHighway-v0", **SMALL)
    _, info = env.reset(seed=1)
    u = env.unwrapped
    ego = u.ego
    front, _ = u.highway.road.neighbour_vehicles(ego, ego.lane_index)
    assert front is not None and front.lane_index == ego.lane_index
    assert info["gap"] == pytest.approx(front.position[0] - ego.position[0] - 5.0)
    assert info["h"][0] >= 0.0  # safe start


def test_max_policy_violates_unshielded_not_shielded_with_margin():
    env = gym.make("safe_envs/ACCHighway-v0", **SMALL)
    _, info = env.reset(seed=0)
    viol = 0
    for _ in range(80):
        _, _, term, trunc, info = env.step(np.ones(1, np.float32))
        viol += info["violation"]
        if term or trunc:
            break
    assert viol > 0
    env = CBFShield(gym.make("safe_envs/ACCHighway-v0", **SMALL), margin=0.1)
    _, info = env.reset(seed=0)
    min_h = np.inf
    for _ in range(80):
        _, _, term, trunc, info = env.step(np.ones(1, np.float32))
        min_h = min(min_h, info["h"][0])
        assert not info["collision"]
        if term or trunc:
            break
    assert min_h >= 0.0


def test_render_rgb_array_headless():
    env = gym.make("safe_envs/ACCHighway-v0", render_mode="rgb_array", **SMALL)
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))
    frame = env.render()
    assert frame.shape == (150, 600, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="simulation_frequency"):
        gym.make("safe_envs/ACCHighway-v0", simulation_frequency=15)
    with pytest.raises(ValueError, match="render_mode"):
        ACCHighwayEnv(render_mode="ansi")  # gym.make would wrap "human" in HumanRendering instead
