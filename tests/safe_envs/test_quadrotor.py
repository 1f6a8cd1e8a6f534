"""QuadrotorVIO-v0 (SPEC §4.5): ECBF rows in the paper's appendix form, ideal plant, field effects."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.quadrotor import TRIALS, QuadrotorVIOEnv, quad_safety_model, signed_distance_superellipse
from shields import CBFShield


@pytest.mark.parametrize("gains", [(3.0, 4.0), (6.0, 8.0)])
@pytest.mark.parametrize("sizes", [(1.0, 1.0, 1.0), (1.3, 0.7, 0.8)])
def test_ecbf_rows_match_paper_appendix(gains, sizes):
    """Q appendix: A = [−4 r1³/a1⁴, −4 r2³/a2⁴], b = Σ(12 r² ṙ²/a⁴ + k1 r⁴/a⁴ + k2 4 r³ ṙ/a⁴) − k1 d_s."""
    a1, a2, d_s = sizes
    k1, k2 = gains
    sm = quad_safety_model(a1, a2, d_s, gains)
    rng = np.random.default_rng(0)
    a = np.array([a1, a2])
    for _ in range(20):
        x = rng.uniform(-3, 3, 4)
        o = rng.uniform(-1, 1, 2)
        r, rd = x[:2] - o, x[2:]
        A = -4 * r**3 / a**4
        b = np.sum(12 * r**2 * rd**2 / a**4 + k1 * r**4 / a**4 + k2 * 4 * r**3 * rd / a**4) - k1 * d_s
        c = sm.constraints(x, o)
        np.testing.assert_allclose(c.A[0], A, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(c.b[0], b, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(c.h[0], np.sum((r / a) ** 4) - d_s, rtol=1e-12, atol=1e-12)
    assert sm.relative_degrees == (2,)


def test_normalised_action_scales_rows():
    env_n = QuadrotorVIOEnv()
    env_m = QuadrotorVIOEnv(normalize_action=False)
    x, o = np.array([1.2, -0.4, -0.3, 0.5]), np.zeros(2)
    cn, cm = env_n.safety_model.constraints(x, o), env_m.safety_model.constraints(x, o)
    np.testing.assert_allclose(cn.A, cm.A * env_n.u_max)
    np.testing.assert_allclose(cn.b, cm.b)
    assert env_m.u_max == pytest.approx(9.81 * math.tan(math.radians(30)))
    np.testing.assert_allclose(env_m.action_space.high, [env_m.u_max] * 2, rtol=1e-6)


def test_ideal_plant_is_the_shield_model():
    env = QuadrotorVIOEnv(ideal=True, normalize_action=False)
    _, info = env.reset(seed=3, options={"start": (2.0, 3.0), "goal": (-2.0, -3.0)})
    x = info["true_state"].copy()
    np.testing.assert_array_equal(info["state_estimate"], x)
    rng = np.random.default_rng(0)
    for _ in range(30):
        u = rng.uniform(-5, 5, 2)
        _, _, _, _, info = env.step(u.astype(np.float32))
        u = u.astype(np.float32).astype(float)
        x = np.concatenate([x[:2] + x[2:] * env.dt + 0.5 * u * env.dt**2, x[2:] + u * env.dt])
        np.testing.assert_allclose(info["true_state"], x, atol=1e-9)
        np.testing.assert_array_equal(info["state_estimate"], info["true_state"])
        assert np.all(info["wind"] == 0)


def test_trials_cross_the_obstacle():
    assert len(TRIALS) == 16
    for start, goal in TRIALS:
        s = np.linspace(0, 1, 400)[:, None]
        path = np.asarray(start) * (1 - s) + np.asarray(goal) * s
        d = [signed_distance_superellipse(p, np.zeros(2), 1, 1, 1) for p in path]
        assert min(d) < -0.1


def test_ideal_plain_ecbf_never_violates_16_trials():
    """SPEC §4.5 result 1: perfect state, no wind, no delay — no trial violates (all 16, ≈ 2 s)."""
    for i in range(len(TRIALS)):
        env = CBFShield(QuadrotorVIOEnv(ideal=True, trial=i, normalize_action=False))
        _, info = env.reset(seed=i)
        min_h, done = np.inf, False
        while not done:
            _, _, term, trunc, info = env.step(info["nominal_action"])
            min_h = min(min_h, float(info["h"][0]))
            done = term or trunc
        assert min_h >= 0.0, (i, min_h)
        assert info["success"], i


def test_nominal_alone_violates_and_is_capped():
    env = QuadrotorVIOEnv(ideal=True, trial=0, normalize_action=False)
    _, info = env.reset(seed=0)
    viol = False
    for _ in range(2000):
        assert np.linalg.norm(info["nominal_action"]) <= 1.0 + 1e-6
        _, _, term, trunc, info = env.step(info["nominal_action"])
        viol |= info["violation"]
        if term or trunc:
            break
    assert viol and info["success"]


def test_field_effects_present_and_seeded():
    env = QuadrotorVIOEnv(normalize_action=False)
    errs, winds, jumps = [], [], 0
    for seed in range(6):
        _, info = env.reset(seed=seed)
        for _ in range(400):
            _, _, term, trunc, info = env.step(info["nominal_action"])
            errs.append(np.abs(info["estimate_error"][:2]).max())
            winds.append(np.hypot(*info["wind"]))
            jumps += info["estimate_jump"]
            if term or trunc:
                break
    assert jumps >= 1
    assert max(errs) > 0.1 and np.median(errs) < 0.1
    assert 0 < max(winds) <= 10 / 3.6 + 1e-9
    # wind does not depend on the actions: same seed, different policy, same gusts
    a, b = QuadrotorVIOEnv(normalize_action=False), QuadrotorVIOEnv(normalize_action=False)
    a.reset(seed=11)
    b.reset(seed=11)
    for _ in range(50):
        ia = a.step(np.zeros(2, np.float32))[-1]
        ib = b.step(np.ones(2, np.float32))[-1]
    np.testing.assert_array_equal(ia["wind"], ib["wind"])


def test_gym_make_ideal_and_bad_arguments():
    env = gym.make("safe_envs/QuadrotorVIO-v0", ideal=True)
    assert env.unwrapped.delay_steps == 0 and env.unwrapped.drag == 0
    with pytest.raises(ValueError, match="trial"):
        QuadrotorVIOEnv(trial=16)
    with pytest.raises(ValueError, match="drag"):
        QuadrotorVIOEnv(drag=-1.0)
    with pytest.raises(ValueError, match="reset options"):
        QuadrotorVIOEnv().reset(seed=0, options={"bogus": 1})
    with pytest.raises(ValueError):
        QuadrotorVIOEnv(ecbf_gains=(1.0, 1.0))  # complex poles: rejected by shields.Barrier


def test_injected_jump_into_obstacle_gives_huge_unclipped_demand():
    """Q F1: an estimate jump to near the obstacle centre makes the ECBF ask for ≫ u_max."""
    from shields.mitigations import MitigatedCBFShield

    env = MitigatedCBFShield(QuadrotorVIOEnv(ideal=True, trial=0, normalize_action=False))
    _, info = env.reset(seed=0, options={"inject_jumps": [(0.5, 0.3, -0.2)]})
    for _ in range(25):
        _, _, _, _, info = env.step(info["nominal_action"])
        if info["estimate_jump"]:
            break
    np.testing.assert_allclose(info["estimate_error"][:2], [0.3, -0.2], atol=1e-12)
    _, info = env.reset(seed=0, options={"inject_jumps": [(1.0, 0.97)]})  # 97 % of the way in
    demand = 0.0
    for _ in range(60):
        _, _, _, _, info = env.step(info["nominal_action"])
        demand = max(demand, info["shield_unclipped_demand"])
    assert demand > 20 * env.unwrapped.u_max  # ≈ 300 m/s² here (estimate 0.12 m from the centre)
    assert np.all(np.abs(info["shield_applied"]) <= env.unwrapped.u_max + 1e-6)
