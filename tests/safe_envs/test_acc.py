"""ACC-v0: constraint rows against a hand derivation (SPEC §4.2), nominal controller, options."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.acc import ACCParams, acc_safety_model

P = ACCParams()


def hand_rows(x, v0, alpha=5.0, k=(1.0, 1.0), scale=P.u_max):
    """A u ≤ b rows derived on paper for u in units of `scale` newtons."""
    _, v, z = x
    m, Th, cdg = P.mass, P.T_h, P.c_d * P.g
    Fr = P.f0 + P.f1 * v + P.f2 * v**2
    vdot0 = -Fr / m  # v̇ without input
    # headway: h = z − T_h v, ḣ = v0 − v − T_h (u s − F_r)/m
    h1 = z - Th * v
    A1, b1 = Th * scale / m, v0 - v - Th * vdot0 + alpha * h1
    # braking: h = z − T_h v − (v0 − v)²/(2 c_d g), ∂h/∂v = −T_h + (v0 − v)/(c_d g)
    h2 = h1 - (v0 - v) ** 2 / (2 * cdg)
    dhdv = -Th + (v0 - v) / cdg
    A2, b2 = -dhdv * scale / m, (v0 - v) + dhdv * vdot0 + alpha * h2
    # gap: h = z − z_min, ḣ = v0 − v, ḧ = −v̇; cascade (s+k1)(s+k2)
    h3 = z - P.z_min
    c1, c0 = k[0] + k[1], k[0] * k[1]
    A3, b3 = scale / m, -vdot0 + c1 * (v0 - v) + c0 * h3
    return np.array([[A1], [A2], [A3]]), np.array([b1, b2, b3]), np.array([h1, h2, h3])


@pytest.mark.parametrize("seed", range(5))
def test_rows_match_hand_derivation(seed):
    rng = np.random.default_rng(seed)
    sm = acc_safety_model(P, ("headway", "braking", "gap"), 5.0, (1.0, 1.0), P.u_max)
    x = np.array([rng.uniform(0, 100), rng.uniform(0, 30), rng.uniform(5, 150)])
    v0 = rng.uniform(0, 25)
    c = sm.constraints(x, [v0])
    A, b, h = hand_rows(x, v0)
    np.testing.assert_allclose(c.h, h, rtol=1e-12)
    np.testing.assert_allclose(c.A, A, rtol=1e-12)
    np.testing.assert_allclose(c.b, b, rtol=1e-10, atol=1e-10)
    assert sm.relative_degrees == (1, 1, 2)


def test_newton_units_option():
    env = gym.make("safe_envs/ACC-v0", normalize_action=False)
    assert env.action_space.high[0] == pytest.approx(P.u_max, rel=1e-6)
    sm = env.unwrapped.safety_model
    c = sm.constraints([0.0, 20.0, 80.0], [14.0])
    A, _, _ = hand_rows([0.0, 20.0, 80.0], 14.0, scale=1.0)
    np.testing.assert_allclose(c.A, A[:2], rtol=1e-12)


def test_nominal_is_clf_closed_form():
    env = gym.make("safe_envs/ACC-v0")
    _, info = env.reset(seed=0)
    # v = 20 < v_d: u = F_r + 2.5 m (v_d − v) = 16700 N, saturated at the bound
    assert info["nominal_action"][0] == pytest.approx(1.0)
    u = env.unwrapped.nominal_policy(np.array([0.0, 23.9, 100.0]))
    fr = P.f0 + P.f1 * 23.9 + P.f2 * 23.9**2
    assert u[0] == pytest.approx((fr + 2.5 * P.mass * 0.1) / P.u_max, rel=1e-5)


def test_random_lead_profile_is_seeded_and_brakes():
    env = gym.make("safe_envs/ACC-v0", lead_profile="random")
    speeds = []
    for _ in range(2):
        _, info = env.reset(seed=11)
        vs = []
        for _ in range(1000):
            _, _, term, trunc, info = env.step(np.array([-1.0], np.float32))
            vs.append(info["lead_speed"])
            if term or trunc:
                break
        speeds.append(vs)
    assert speeds[0] == speeds[1]
    assert min(speeds[0]) < 14.0 - 1.0


def test_model_mismatch_changes_plant_not_model():
    a = gym.make("safe_envs/ACC-v0")
    b = gym.make("safe_envs/ACC-v0", mass_scale=1.3, friction_scale=3.0)
    assert a.unwrapped.safety_model is b.unwrapped.safety_model
    a.reset(seed=0)
    b.reset(seed=0)
    act = np.array([0.5], np.float32)
    _, _, _, _, ia = a.step(act)
    _, _, _, _, ib = b.step(act)
    assert ia["state_estimate"][1] > ib["state_estimate"][1]


@pytest.mark.parametrize(
    "kwargs", [{"lead_profile": "wild"}, {"barriers": ("nope",)}, {"mass_scale": -1.0}, {"dt": 0.0}]
)
def test_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        gym.make("safe_envs/ACC-v0", **kwargs)
