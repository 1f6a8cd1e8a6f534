"""The GP-HOCBF shield and the robust baseline on ACC with model mismatch (short episodes)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.acc.model import acc_safety_model
from safe_envs.acc.params import ACCParams
from shields import CBFShield, RecordSafetyStatistics
from shields.learning import (
    BETA_PRESETS,
    AffineGP,
    GPCBFShield,
    ResidualRecorder,
    RobustCBFShield,
    beta_cantelli,
    beta_gaussian,
    vertex_models,
)

MISMATCH = {"mass_scale": 1.3, "friction_scale": 3.0, "duration_s": 8.0}


def acc(**kw):
    return gym.make("safe_envs/ACC-v2", **{**MISMATCH, **kw})


def drive(env, seed=0):
    """The max policy for one episode; returns the safety statistics."""
    env.reset(seed=seed)
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(env.action_space.high)
        done = terminated or truncated
    return info["safety"]


def acc_model(env, mass=1.0, friction=1.0):
    P, e = ACCParams(), env.unwrapped
    p = ACCParams(mass=P.mass * mass, f0=P.f0 * friction, f1=P.f1 * friction, f2=P.f2 * friction)
    return acc_safety_model(p, e.safety_model.barrier_names, 5.0, (1.0, 1.0), e.action_scale)


def test_one_data_episode_then_a_gp_shielded_episode_has_no_violation():
    rec = ResidualRecorder(CBFShield(acc()))
    nominal = drive(RecordSafetyStatistics(rec))
    assert nominal["violated"]  # the nominal model is wrong enough to violate
    data = rec.dataset()
    assert len(data) == 400 and data.n_episodes == 1 and data.valid.all()
    gp = AffineGP(2, 1, features=lambda x, p: np.array([x[1], x[2], p[0]]), max_points=100)
    gp.fit(data)
    shield = GPCBFShield(acc(), gp, beta="gauss99")
    stats = drive(RecordSafetyStatistics(shield), seed=1)
    assert not stats["violated"] and stats["relaxed_steps"] == 0
    _, info = shield.reset(seed=1)
    _, _, _, _, info = shield.step(np.ones(1, np.float32))
    assert info["shield_status"] == "optimal" and info["shield_feasibility_margin"] >= 0
    assert info["shield_residual_mean"].shape == (2,) and np.all(info["shield_residual_std"] >= 0)
    assert set(shield.timings) == {"rows", "predict", "cones", "solve"}


def test_without_a_predictor_the_cone_filter_is_the_nominal_qp():
    a, b = GPCBFShield(acc(), None, record_time=False), CBFShield(acc(), record_time=False)
    rng = np.random.default_rng(0)
    _, ia = a.reset(seed=0)
    _, ib = b.reset(seed=0)
    for _ in range(150):
        u = rng.uniform(-1, 1, 1).astype(np.float32)
        _, _, _, _, ia = a.step(u)
        _, _, _, _, ib = b.step(u)
        np.testing.assert_allclose(ia["shield_applied"], ib["shield_applied"], atol=1e-5)
        assert ia["shield_status"] == ib["shield_status"]


def test_robust_vertex_shield_is_safe_under_the_mismatch():
    env = acc()
    models = vertex_models(
        lambda mass, friction: acc_model(env, mass, friction), {"mass": (1.0, 1.5), "friction": (1, 4)}
    )
    assert len(models) == 4
    stats = drive(RecordSafetyStatistics(RobustCBFShield(env, models)))
    assert not stats["violated"]
    with pytest.raises(ValueError, match="barriers"):
        RobustCBFShield(acc(), [acc_safety_model(ACCParams(), ("headway",))])


def test_beta_presets_and_errors():
    assert beta_gaussian(0.01) == pytest.approx(2.326, abs=1e-3) == BETA_PRESETS["gauss99"]
    assert beta_gaussian(0.05) == pytest.approx(1.645, abs=1e-3)
    assert beta_gaussian(0.001) == pytest.approx(3.090, abs=1e-3)
    assert beta_cantelli(0.01) == pytest.approx(np.sqrt(99))
    with pytest.raises(ValueError, match="beta"):
        GPCBFShield(acc(), None, beta="huge")
    with pytest.raises(ValueError, match="beta"):
        GPCBFShield(acc(), None, beta=-1.0)
    with pytest.raises(TypeError, match="predictor"):
        GPCBFShield(acc(), object())
    with pytest.raises(TypeError, match="unknown"):
        GPCBFShield(acc(), None, betta=1.0)


def test_vector_gp_shield_matches_the_single_env_shield():
    from shields.learning import VectorGPCBFShield

    rec = ResidualRecorder(CBFShield(acc(duration_s=6.0)))
    drive(RecordSafetyStatistics(rec))
    gp = AffineGP(2, 1, features=lambda x, p: np.array([x[1], x[2], p[0]]), max_points=60)
    gp.fit(rec.dataset())
    kw = {**MISMATCH, "duration_s": 6.0, "randomize_start": True}
    venv = VectorGPCBFShield(
        gym.make_vec("safe_envs/ACC-v2", 3, vectorization_mode="sync", **kw), gp, record_time=False
    )
    singles = [GPCBFShield(gym.make("safe_envs/ACC-v2", **kw), gp, record_time=False) for _ in range(3)]
    venv.reset(seed=[0, 1, 2])
    for i, env in enumerate(singles):
        env.reset(seed=i)
    for _ in range(120):
        _, _, _, _, info = venv.step(np.ones((3, 1), np.float32))
        for i, env in enumerate(singles):
            _, _, _, _, si = env.step(np.ones(1, np.float32))
            np.testing.assert_allclose(info["shield_applied"][i], si["shield_applied"], rtol=1e-6)
            assert info["shield_status"][i] == si["shield_status"]
        assert np.all(info["h"] >= -1e-9) and info["shield_feasibility_margin"].shape == (3,)
