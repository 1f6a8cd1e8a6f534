"""The learning shields take one options object per concern (and still the flat keywords)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from shields import ShieldOptions
from shields.learning import (
    ConeOptions,
    GPCBFShield,
    SwitchingGPShield,
    SwitchingOptions,
    VectorGPCBFShield,
    VectorSwitchingGPShield,
)

ACC = "safe_envs/ACC-v2"


def test_cone_options_resolve_presets_and_name_bad_values():
    assert ConeOptions(beta="gauss999").beta == pytest.approx(3.090)
    with pytest.raises(ValueError, match="beta"):
        ConeOptions(beta="huge")
    with pytest.raises(ValueError, match="soft_penalty"):
        ConeOptions(soft_penalty=0.0)


def test_gp_shield_options_object_equals_flat_keywords():
    a = GPCBFShield(gym.make(ACC), None, cone=ConeOptions(beta=3.0), options=ShieldOptions(margin=0.1))
    b = GPCBFShield(gym.make(ACC), None, beta=3.0, margin=0.1)
    for env in (a, b):
        assert (env.beta, env.margin, env.cone_filter.predictor) == (3.0, 0.1, None)
    a.reset(seed=0)
    b.reset(seed=0)
    u = np.array([2.0], dtype=np.float32)
    assert a.step(u)[-1]["shield_applied"].tolist() == b.step(u)[-1]["shield_applied"].tolist()
    with pytest.raises(TypeError, match="ConeOptions"):
        GPCBFShield(gym.make(ACC), None, cone={"beta": 3.0})


def test_vector_gp_shield_shares_the_views():
    venv = gym.vector.SyncVectorEnv([lambda: gym.make(ACC)] * 2)
    shield = VectorGPCBFShield(venv, None, cone=ConeOptions(beta=1.0))
    assert shield.beta == 1.0 and shield.conic is shield.cone_filter.conic
    with pytest.raises(TypeError, match="predictor"):
        shield.predictor = object()


def test_switching_options_feed_both_shields():
    sw = SwitchingOptions(region=lambda x, p: 0, beta=1.5, margin=0.2)
    env = gym.make(ACC)
    model = env.unwrapped.safety_model
    single = SwitchingGPShield(
        env, model, switching=sw, options=ShieldOptions(record_time=False), record=False
    )
    venv = gym.vector.SyncVectorEnv([lambda: gym.make(ACC)] * 2)
    vec = VectorSwitchingGPShield(venv, model, switching=sw)
    flat = SwitchingGPShield(gym.make(ACC), model, region=lambda x, p: 0, beta=1.5, margin=0.2, record=False)
    for shield in (single, vec, flat):
        assert (shield.beta, shield.margin) == (1.5, 0.2)
    assert single.record_time is False
    with pytest.raises(ValueError, match="beta"):
        SwitchingOptions(beta=-1.0)
    with pytest.raises(TypeError, match="region must be callable"):
        SwitchingOptions(region=3)
    with pytest.raises(ValueError, match="give region"):
        SwitchingGPShield(gym.make(ACC), model, switching=SwitchingOptions())
