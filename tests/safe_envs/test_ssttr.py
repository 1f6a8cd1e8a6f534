"""The single-steering tractor-trailer of T §4.6.1: ``x = [x1, y1, v, θ, ψ]``, inputs ``a`` and ``δ1``."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.core import rk4
from safe_envs.tractor_trailer import (
    K1_SSTTR_ECBF,
    STEERING_RATE_MAX,
    STEERING_STOP,
    TS,
    plant_step,
    rate_limit,
    steering_angle,
    ttr_safety_model,
    ttr_spec,
)


def _state(rng):
    return np.array(
        [*rng.uniform(-3, 3, 2), rng.uniform(1.0, 4.0), rng.uniform(-np.pi, np.pi), rng.uniform(-0.5, 0.5)]
    )


def test_spec_is_the_thesis_reading():
    spec = ttr_spec("single")
    assert spec.state_names == ("x1", "y1", "v", "theta", "psi")  # five states, T's five weights Q'
    assert spec.input_names == ("a", "tan_delta1")
    assert spec.u_max == (1.0, math.tan(STEERING_STOP))  # |a| ≤ 1, |δ1| ≤ 0.784 (T Table 4.1)
    assert spec.x_max[2] == 20.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tractor_barrier_has_relative_degree_two_in_both_inputs_and_matches_finite_differences(seed):
    """T §4.6.1: "the position-based CBF has relative degree two with respect to SSTTR"; the automatic
    Lie derivatives (one definition of f, g, h) against finite differences of h along the plant."""
    rng = np.random.default_rng(seed)
    sm = ttr_safety_model("single", 2, "tractor", "ecbf", K1_SSTTR_ECBF)
    assert sm.relative_degrees == (2, 2)
    p = np.array([6.0, 4.0, -5.0, 3.0])
    x0 = _state(rng)
    u = np.array([rng.uniform(-1, 1), math.tan(rng.uniform(-0.7, 0.7))])
    d = 2e-3
    xs = [x0]
    for _ in range(2):
        xs.append(plant_step(xs[-1], u, "single", dt=d, substeps=4))
    xs.insert(0, plant_step(x0, u, "single", dt=-d, substeps=4))  # one step back in time
    for index in (0, 1):
        h = np.array([sm.barrier_values(x, p)[index] for x in xs])  # h at t = -d, 0, d, 2d
        lie, row = sm.lie_derivatives(index, x0, p)
        assert np.all(np.abs(row) > 1e-3)  # both a and tan δ1 appear at relative degree 2
        assert lie[0] == pytest.approx(h[1])
        assert lie[1] == pytest.approx((h[2] - h[0]) / (2 * d), rel=1e-5, abs=1e-5)  # no input in ḣ
        assert lie[2] + row @ u == pytest.approx((h[2] - 2 * h[1] + h[0]) / d**2, rel=1e-3, abs=1e-3)
        # the ECBF row of T eq. 3.34 with K1' = [1, 2] (Nguyen & Sreenath 2016): A u ≤ b is ḧ + 2ḣ + h ≥ 0
        c = sm.constraints(x0, p)
        np.testing.assert_allclose(-c.A[index], row, rtol=1e-12)
        np.testing.assert_allclose(c.b[index], lie[2] + 2.0 * lie[1] + 1.0 * lie[0], rtol=1e-9, atol=1e-9)


def test_env_plant_is_the_shield_model_in_action_units():
    """One env step = RK4 of the shield's (normalised) f(x) + g(x) a, with δ1 = atan(a · tan 0.784)."""
    env = gym.make("safe_envs/TractorTrailerTurn-v2", steering="single").unwrapped
    _, info = env.reset(seed=0)
    sm = env.safety_model
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = info["state_estimate"].copy()
        delta = env.steering_angle
        target = np.clip(delta + rng.uniform(-0.25, 0.25), -STEERING_STOP, STEERING_STOP)  # within the rate
        action = np.array([rng.uniform(-1, 1), math.tan(target) / math.tan(STEERING_STOP)])
        f, g = sm.dynamics(x, info["safety_params"])

        def rhs(t, y, a=action.astype(np.float32).astype(float)):
            fy, gy = sm.dynamics(y, info["safety_params"])
            return fy + gy @ a

        expected = rk4(rhs, x, TS, 4)
        _, _, _, _, info = env.step(action.astype(np.float32))
        np.testing.assert_allclose(info["state_estimate"], expected, rtol=1e-12, atol=1e-12)
        assert env.steering_angle == pytest.approx(target, abs=1e-6)  # float32 action
        assert np.all(np.isfinite(f)) and g.shape == (5, 2)


def test_rate_limit_on_the_steering_angle():
    step = STEERING_RATE_MAX * TS  # 0.3 rad per period (T Table 4.1: |ω1| ≤ 1.5 rad/s)
    u = np.array([0.5, math.tan(0.6)])
    out, delta = rate_limit(u, 0.1)
    assert delta == pytest.approx(0.1 + step) and out[0] == 0.5
    assert steering_angle(out) == pytest.approx(0.1 + step)
    same, delta = rate_limit(u, 0.5)
    assert same[1] == u[1] and delta == pytest.approx(0.6)  # within the limit: untouched
    _, delta = rate_limit(np.array([0.0, -math.tan(0.7)]), 0.2)
    assert delta == pytest.approx(0.2 - step)
    # in the env: a full-left request after full right moves the wheels 0.3 rad per step
    env = gym.make("safe_envs/TractorTrailerTurn-v2", steering="single").unwrapped
    env.reset(seed=0)
    angles = []
    for a in ([0.0, -1.0], [0.0, -1.0], [0.0, -1.0], [0.0, 1.0], [0.0, 1.0]):
        obs, *_ = env.step(np.array(a, dtype=np.float32))
        angles.append(env.steering_angle)
        assert obs[2] == pytest.approx(env.steering_angle, abs=1e-6)  # observed after v, ψ
    np.testing.assert_allclose(
        angles, [-0.3, -0.6, -STEERING_STOP, -STEERING_STOP + 0.3, -STEERING_STOP + 0.6], atol=1e-6
    )


def test_nominal_mpc_respects_the_rate_limit_after_a_swerve():
    env = gym.make("safe_envs/TractorTrailerTurn-v2", steering="single").unwrapped
    _, info = env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0, 1.0], dtype=np.float32))  # +0.3 rad (rate limit)
    _, _, _, _, info = env.step(np.array([0.0, 1.0], dtype=np.float32))  # +0.6 rad
    start = env.steering_angle
    nominal = info["nominal_action"]  # the MPC wants the wheels back near straight
    planned = math.atan(float(nominal[1]) * math.tan(STEERING_STOP))
    assert planned == pytest.approx(start - STEERING_RATE_MAX * TS, abs=1e-5)
