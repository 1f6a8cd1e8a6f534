"""The RL-ready task defaults: rewards (formulas, the ``reward=`` options) and seed-varying starts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.acc import ACCParams
from safe_envs.acc.env import tracking_reward

P = ACCParams()
T_H, VD = P.T_h, P.vd


@pytest.mark.parametrize(
    ("v", "z", "action", "expected"),
    [
        (VD, T_H * VD, 0.0, 1.0),  # cruising at v_d at the headway: the best step
        (VD, 1.5 * T_H * VD, 0.0, 0.5),  # time gap 1.5 T_h: g = 0.5
        (VD, 3.0 * T_H * VD, 0.0, 0.0),  # time gap beyond 2 T_h: g = 1
        (VD / 2, T_H * VD / 2, 0.0, 0.75),  # half speed at the headway: s = 0.25
        (VD, 0.5 * T_H * VD, 1.0, 0.99),  # inside the headway: no following error; full force costs 0.01
        (0.0, 50.0, 0.0, 0.0),  # standstill: s = 1 (the time gap uses max(v, 1 m/s))
    ],
)
def test_follow_reward_formula(v, z, action, expected):
    r = tracking_reward(v, action, P.u_max, P, z)
    assert float(r) == pytest.approx(expected, abs=1e-12)


def test_follow_reward_float_path_equals_the_array_path():
    # the single env's float arithmetic against the ufunc path (np.float64 inputs take it), bit for bit,
    # at the clamps' corners (v = 1 m/s, time gap T_h and 2 T_h, s = 1), below them and NaN / inf
    vs = [0.0, 0.5, 1.0, VD / 2, VD, 2 * VD, 3 * VD, np.nan, np.inf]
    zs = [-1.0, 0.0, T_H, 2 * T_H, T_H * VD, 2 * T_H * VD, 1e3, np.nan, np.inf]
    for v in vs:
        for z in zs:
            for a in (-1.0, 0.0, 0.3):
                fast = tracking_reward(float(v), a, P.u_max, P, float(z))
                with np.errstate(invalid="ignore"):  # inf / inf in the ufunc path
                    ref = tracking_reward(np.float64(v), a, P.u_max, P, np.float64(z))
                assert type(fast) is float
                assert np.array_equal(fast, ref, equal_nan=True), (v, z, a, fast, ref)


def test_source_reward_is_the_benchmark_speed_tracking():
    assert tracking_reward(VD / 2, 0.5, P.u_max, P, None, "source") == pytest.approx(
        1.0 - 0.25 - 0.01 * 0.25, abs=1e-12
    )
    with pytest.raises(ValueError, match="needs the gap z"):
        tracking_reward(VD, 0.0, P.u_max, P)


@pytest.mark.parametrize("env_id", ["safe_envs/ACC-v2", "safe_envs/ACCSwitching-v1"])
def test_acc_reward_option_is_checked_and_used(env_id):
    with pytest.raises(ValueError, match="reward"):
        gym.make(env_id, reward="speed")
    rewards = {}
    for form in ("follow", "source"):
        env = gym.make(env_id, reward=form, randomize_start=False)
        env.reset(seed=0)
        _, rewards[form], *_ = env.step(np.zeros(1, np.float32))
        env.close()
    # start v = 20 m/s, z = 100 m: time gap 5 s > 2 T_h, so the following reward is 0 and the source's
    # is the speed term (the step changes v by about 0.01 m/s)
    assert rewards["follow"] == pytest.approx(0.0, abs=1e-12)
    assert rewards["source"] == pytest.approx(1.0 - ((20.0 - VD) / VD) ** 2, abs=1e-3)


def test_acc_start_varies_with_the_seed_and_the_fixed_start_stays_reachable():
    env = gym.make("safe_envs/ACC-v2")
    starts = {tuple(env.reset(seed=s)[1]["state_estimate"].tolist()) for s in range(5)}
    assert len(starts) == 5
    for v, z in ((s[1], s[2]) for s in starts):
        assert 15.0 <= v <= 25.0 and 60.0 <= z <= 120.0
    fixed = gym.make("safe_envs/ACC-v2", randomize_start=False)
    for s in range(3):
        np.testing.assert_array_equal(fixed.reset(seed=s)[1]["state_estimate"], [0.0, 20.0, 100.0])


def test_suspension_bump_varies_with_the_seed_and_the_stated_bump_stays_reachable():
    from safe_envs.suspension.env import BUMP_RANGES

    env = gym.make("safe_envs/ActiveSuspension-v2", duration_s=0.05).unwrapped
    bumps = set()
    for s in range(5):
        env.reset(seed=s)
        b = env.road
        bumps.add((b.amplitude, b.duration, b.t0))
        for key, value, stated in (("amplitude", b.amplitude, 0.1), ("duration", b.duration, 0.5)):
            lo, hi = BUMP_RANGES[key]
            assert lo * stated <= value <= hi * stated
        assert BUMP_RANGES["t0"][0] <= b.t0 <= BUMP_RANGES["t0"][1]
    assert len(bumps) == 5
    fixed = gym.make("safe_envs/ActiveSuspension-v2", duration_s=0.05, randomize_bump=False).unwrapped
    for s in range(3):
        fixed.reset(seed=s)
        assert (fixed.road.amplitude, fixed.road.duration, fixed.road.t0) == (0.1, 0.5, 0.5)
    with pytest.raises(TypeError, match="randomize_bump"):
        gym.make("safe_envs/ActiveSuspension-v2", randomize_bump="yes")


def test_quadrotor_rate_reward_is_the_distance_reward_per_v_ref_dt():
    from safe_envs.quadrotor.env import progress_reward

    assert progress_reward(0.03, False, 0.02, "distance") == pytest.approx(0.03, abs=1e-15)
    assert progress_reward(0.03, False, 0.02) == pytest.approx(1.5, abs=1e-12)  # 1.5 m/s towards the goal
    assert progress_reward(0.01, True, 0.02) == pytest.approx((0.01 + 10.0) / 0.02, abs=1e-9)
    batch = progress_reward(np.array([0.03, -0.01]), np.array([False, True]), 0.05)
    np.testing.assert_allclose(batch, [0.6, (10.0 - 0.01) / 0.05], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="reward"):
        gym.make("safe_envs/QuadrotorVIO-v2", reward="metres")
    steps = {}
    for form in ("rate", "distance"):
        env = gym.make("safe_envs/QuadrotorVIO-v2", reward=form, duration_s=0.2)
        env.reset(seed=3)
        steps[form] = [env.step(np.array([0.5, 0.5], np.float32))[1] for _ in range(5)]
        env.close()
    np.testing.assert_allclose(np.array(steps["rate"]) * 0.02, steps["distance"], rtol=1e-12, atol=1e-15)
    assert any(abs(r) > 1e-6 for r in steps["distance"])  # the check compares moving steps
