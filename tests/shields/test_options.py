"""ShieldOptions: one validated place for the shield options; the shields take it or the flat keywords."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from shields import CBFShield, ShieldCore, ShieldOptions, VectorCBFShield


@pytest.mark.parametrize(
    ("kw", "exc", "words"),
    [
        ({"margin": -0.1}, ValueError, "margin"),
        ({"intervention_tol": float("nan")}, ValueError, "intervention_tol"),
        ({"intervention_penalty": "1"}, ValueError, "intervention_penalty"),
        ({"slack_penalty": 0.0}, ValueError, "slack_penalty"),
        ({"slack_penalty": True}, TypeError, "slack_penalty"),
        ({"on_invalid_state": "ignore"}, ValueError, "'raise', 'fallback'"),
        ({"fallback_action": "zero"}, ValueError, "last_certified"),
        ({"record_time": "yes"}, TypeError, "record_time"),
        ({"solver": 3}, TypeError, "solver"),
        ({"solver_options": [1]}, TypeError, "solver_options"),
    ],
)
def test_each_bad_option_names_itself_and_its_value(kw, exc, words):
    with pytest.raises(exc, match=words):
        ShieldOptions(**kw)


def test_options_are_frozen_and_replace_makes_a_checked_copy():
    opts = ShieldOptions(margin=0.2)
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.margin = 0.3  # type: ignore[misc]
    assert dataclasses.replace(opts, margin=0.3).margin == 0.3
    with pytest.raises(ValueError, match="margin"):
        dataclasses.replace(opts, margin=-1.0)
    assert opts.changed() == {"margin": 0.2}
    assert ShieldOptions().changed() == {}


def test_options_object_and_flat_keywords_build_the_same_shield():
    opts = ShieldOptions(margin=0.15, intervention_tol=1e-3, record_time=False, slack_penalty=1e5)
    a = CBFShield(gym.make("safe_envs/ACC-v2"), options=opts)
    b = CBFShield(
        gym.make("safe_envs/ACC-v2"), margin=0.15, intervention_tol=1e-3, record_time=False, slack_penalty=1e5
    )
    for env in (a, b):
        assert (env.margin, env.intervention_tol, env.record_time) == (0.15, 1e-3, False)
        assert env.filter.slack_penalty == 1e5
    a.reset(seed=0)
    b.reset(seed=0)
    u = np.array([2.0], dtype=np.float32)
    ia, ib = a.step(u)[-1], b.step(u)[-1]
    assert ia["shield_applied"].tolist() == ib["shield_applied"].tolist()


def test_flat_keywords_replace_fields_of_options():
    env = CBFShield(
        gym.make("safe_envs/ACC-v2"), options=ShieldOptions(margin=0.1, record_time=False), margin=0.3
    )
    assert env.margin == 0.3
    assert env.record_time is False
    assert env.core.options.margin == 0.3


@pytest.mark.parametrize(
    "build", [CBFShield, lambda e, **kw: ShieldCore(e.unwrapped.safety_model, e.action_space, **kw)]
)
def test_unknown_keyword_lists_the_options(build):
    with pytest.raises(TypeError, match=r"not_an_option.*intervention_tol"):
        build(gym.make("safe_envs/ACC-v2"), not_an_option=1)


def test_options_must_be_a_shield_options():
    with pytest.raises(TypeError, match=r"options must be a shields\.ShieldOptions, got dict"):
        CBFShield(gym.make("safe_envs/ACC-v2"), options={"margin": 0.1})


def test_vector_shield_takes_the_options():
    venv = gym.vector.SyncVectorEnv([lambda: gym.make("safe_envs/ACC-v2")] * 2)
    shield = VectorCBFShield(venv, options=ShieldOptions(margin=0.05, on_invalid_state="fallback"))
    assert shield.margin == 0.05
    assert shield.on_invalid_state == "fallback"
