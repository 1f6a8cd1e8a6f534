"""Construction and reset values checked for sense: ``reset(options=...)`` a dict or ``None`` (single and
batched), ACC's period, margin, noise and episode length within their documented ranges, model bounds
with a finite input, the vector shield's safety model through vector wrappers, and wall-time-free episode
statistics with ``record_time=False``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.acc.model import acc_safety_model
from shields import CBFShield, ControlAffineModel, RecordSafetyStatistics, VectorCBFShield

ACC = "safe_envs/ACC-v2"
GYM1 = hasattr(gym.vector, "AutoresetMode")


@pytest.mark.parametrize("options", ["x", 5, [], (), [("a", 1)]])
def test_reset_options_must_be_a_dict_or_none(options):
    env = gym.make(ACC)
    with pytest.raises(TypeError, match=r"options must be a dict or None, got .*\((str|int|list|tuple)\)"):
        env.reset(options=options)
    env.reset(options=None)
    env.reset(options={})


@pytest.mark.skipif(not GYM1, reason="batched envs need gymnasium >= 1.0")
@pytest.mark.parametrize("options", ["x", 5, []])
def test_batched_reset_options_must_be_a_dict_or_none(options):
    venv = gym.make_vec(ACC, num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(TypeError, match="options must be a dict or None"):
        venv.reset(options=options)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dt": 100.0}, r"dt must be in \(0, 0.5\] s"),
        ({"dt": 0.6}, r"dt must be in \(0, 0.5\] s"),
        ({"dt": 0.5}, r"cbf_rate \* dt must be at most 1 .* got cbf_rate=5.0 with dt=0.5"),
        ({"state_noise_std": 1e300}, "state_noise_std must be at most 100"),
        ({"lead_profile": "random", "duration_s": 1e9}, "at most 10,000,000 control periods"),
        ({"duration_s": 0.001}, "at least half a control period"),
    ],
)
def test_acc_construction_values_are_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ACC, **kwargs)


def test_highway_rate_and_period_are_checked():
    from safe_envs.acc import ACCHighwayParams

    with pytest.raises(ValueError, match=r"cbf_rate \* dt must be at most 1 .* got cbf_rate=20.0"):
        ACCHighwayParams(cbf_rate=20.0, policy_frequency=10, simulation_frequency=10)
    assert ACCHighwayParams(cbf_rate=10.0, policy_frequency=10, simulation_frequency=10).cbf_rate == 10.0


def test_acc_ranges_keep_their_ends():
    env = gym.make(ACC, dt=0.5, cbf_rate=2.0, duration_s=5.0, state_noise_std=100.0)
    assert env.unwrapped.max_steps == 10


def test_acc_model_margin_is_bounded():
    with pytest.raises(ValueError, match=r"margin .* must be in \[0, 60.0\] m/s .*got 1e\+300"):
        acc_safety_model(margin=1e300)


@pytest.mark.parametrize(("lo", "hi"), [(np.inf, np.inf), (-np.inf, -np.inf)])
def test_model_box_needs_a_finite_input(lo, hi):
    with pytest.raises(ValueError, match="u_low may be -inf but not \\+inf"):
        ControlAffineModel("m", 1, 1, f=lambda x, p: [0.0], g=lambda x, p: [[1.0]], u_low=[lo], u_high=[hi])


@pytest.mark.skipif(not GYM1, reason="batched envs need gymnasium >= 1.0")
def test_vector_shield_finds_the_model_through_vector_wrappers():
    venv = gym.make_vec(ACC, num_envs=2, vectorization_mode="vector_entry_point")
    for wrapped in (gym.vector.VectorWrapper(venv), gym.wrappers.vector.RecordEpisodeStatistics(venv)):
        assert VectorCBFShield(wrapped).safety_model is venv.unwrapped.safety_model


def _episode_stats(**kw):
    env = RecordSafetyStatistics(CBFShield(gym.make(ACC, dt=0.2, duration_s=1.0), record_time=False), **kw)
    env.reset(seed=0)
    done = False
    while not done:
        *_, terminated, truncated, info = env.step(np.ones(1, np.float32))
        done = terminated or truncated
    return info["safety"]


def test_record_time_false_gives_deterministic_episode_statistics():
    a, b = _episode_stats(), _episode_stats()
    assert a["t"] == 0.0 and a["mean_solve_time_s"] == 0.0
    assert a == b  # every aggregate, exactly
    assert _episode_stats(record_time=True)["t"] > 0.0  # asked for explicitly, the wall time is kept


@pytest.mark.parametrize("substeps", [0, 1001, 10**9])
def test_suspension_substeps_are_bounded(substeps):
    with pytest.raises(ValueError, match=r"substeps must be an int in \[1, 1000\]"):
        gym.make("safe_envs/ActiveSuspension-v2", substeps=substeps)


@pytest.mark.skipif(not GYM1, reason="batched envs need gymnasium >= 1.0")
def test_batched_acc_lead_profiles_are_memory_bounded():
    # the random lead keeps its events (one slot per 75 periods at most); the constant lead none
    with pytest.raises(ValueError, match=r"lead events per episode \+ 1\) must be at most 50,000,000"):
        gym.make_vec(
            ACC, num_envs=800, vectorization_mode="vector_entry_point", duration_s=1e5, lead_profile="random"
        )
    env = gym.make_vec(ACC, num_envs=21, vectorization_mode="vector_entry_point", duration_s=1e5)
    assert env.unwrapped.state.lead is None
    env.close()
