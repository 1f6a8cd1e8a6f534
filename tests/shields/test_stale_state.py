"""The stale-state guard (:mod:`shields.stale`): a shield whose env was stepped or reset behind its back
(``env.unwrapped.step``) refuses to filter the info it holds, in raise and fallback mode, for the single,
mitigated and GP shields and, per sub-env, for the vector shield; an env without ``step_index`` is
filtered as before."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from shields import CBFShield, MitigatedCBFShield, VectorCBFShield
from shields.inputs import InvalidStateError
from shields.learning import GPCBFShield, SwitchingGPShield, VectorGPCBFShield
from shields.stale import StaleStateError

ACC = "safe_envs/ACC-v2"
KW = {"dt": 0.2, "duration_s": 4.0}
FULL = np.ones(1, dtype=np.float32)


def _single(kind: str, **kw):
    env = gym.make(ACC, **KW)
    if kind == "cbf":
        return CBFShield(env, **kw)
    if kind == "mitigated":
        return MitigatedCBFShield(env, **kw)
    if kind == "gp":
        return GPCBFShield(env, None, **kw)
    return SwitchingGPShield(env, env.unwrapped.safety_model, region=lambda x, p: 0, record=False, **kw)


@pytest.mark.parametrize("kind", ["cbf", "mitigated", "gp", "switching"])
@pytest.mark.parametrize("behind", ["step", "reset"])
def test_stepping_behind_the_shield_raises(kind, behind):
    env = _single(kind)
    env.reset(seed=0)
    env.step(FULL)
    assert env.step_counter.active
    if behind == "step":
        env.unwrapped.step(FULL)
    else:
        env.unwrapped.reset(seed=1)
    with pytest.raises(StaleStateError, match="without the shield"):
        env.step(FULL)
    env.reset(seed=0)  # a reset through the shield makes its info current again
    assert env.step(FULL)[4]["shield_status"] == "optimal"


@pytest.mark.parametrize("kind", ["cbf", "mitigated", "gp", "switching"])
def test_fallback_mode_refuses_to_certify_a_stale_state(kind):
    env = _single(kind, on_invalid_state="fallback", fallback_action=-FULL)
    env.reset(seed=0)
    env.unwrapped.step(FULL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        info = env.step(FULL)[4]
    assert info["shield_status"] == "invalid_input"
    assert info["shield_applied"].tolist() == [-1.0]  # the declared fallback, not a filtered action
    assert env.step(FULL)[4]["shield_status"] == "optimal"  # the info the shield now holds is current


@pytest.mark.skipif(not hasattr(gym.vector, "AutoresetMode"), reason="batched envs need gymnasium >= 1.0")
@pytest.mark.parametrize("mode", ["vector_entry_point", "sync"])
@pytest.mark.parametrize("gp", [False, True])
def test_vector_shield_guards_each_sub_env(mode, gp):
    def shield_of(venv, **kw):
        return VectorGPCBFShield(venv, None, **kw) if gp else VectorCBFShield(venv, **kw)

    venv = gym.make_vec(ACC, num_envs=3, vectorization_mode=mode, **KW)
    base = venv.unwrapped
    shield = shield_of(venv)
    assert shield.step_counter.active
    shield.reset(seed=0)
    shield.step(np.ones((3, 1), np.float32))
    if mode == "sync":
        base.envs[1].unwrapped.step(FULL)
    else:
        base.step(np.ones((3, 1), np.float32))
    with pytest.raises(StaleStateError, match=r"sub-envs \[1\]" if mode == "sync" else r"\[0, 1, 2\]"):
        shield.step(np.ones((3, 1), np.float32))

    fb = shield_of(gym.make_vec(ACC, num_envs=3, vectorization_mode=mode, **KW), on_invalid_state="fallback")
    fb.reset(seed=0)
    if mode == "sync":
        fb.unwrapped.envs[1].unwrapped.step(FULL)
    else:
        fb.unwrapped.reset(seed=5, options={"reset_mask": np.array([False, True, False])})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        info = fb.step(np.ones((3, 1), np.float32))[4]
    assert info["shield_status"].tolist() == ["optimal", "invalid_input", "optimal"]


class _PlainEnv(gym.Env):
    """A user's env without the template: a safety model and ``state_estimate``, no ``step_index``."""

    def __init__(self):
        inner = gym.make(ACC, **KW).unwrapped
        self.inner, self.safety_model = inner, inner.safety_model
        self.action_space, self.observation_space = inner.action_space, inner.observation_space

    def reset(self, *, seed=None, options=None):
        return self.inner.reset(seed=seed)

    def step(self, action):
        return self.inner.step(action)


def test_env_without_a_counter_is_filtered_as_before():
    env = CBFShield(_PlainEnv())
    assert not env.step_counter.active  # nothing to read: the guard is off, the shield works
    env.reset(seed=0)
    assert env.step(FULL)[4]["shield_status"] == "optimal"


def test_step_index_counts_resets_and_steps():
    env = gym.make(ACC, **KW).unwrapped
    assert env.step_index == 0
    env.reset(seed=0)
    env.step(FULL)
    env.step(FULL)
    assert env.step_index == 3
    with pytest.raises(ValueError):  # a refused action does not change the state, nor the counter
        env.step(np.array([np.nan], np.float32))
    assert env.step_index == 3


def test_switching_shield_refuses_a_corrupted_info_before_stepping_the_env():
    from safe_envs.tools.fuzz import CorruptInfo

    inner = CorruptInfo(gym.make(ACC, **KW))
    env = SwitchingGPShield(inner, inner.unwrapped.safety_model, region=lambda x, p: 0, record=True)
    env.reset(seed=0)
    inner.mode = ("state_estimate", "nan")  # the step returns (the env stepped); its info is not recorded
    assert env.step(FULL)[4]["shield_status"] == "optimal"
    inner.mode = None
    stepped = env.unwrapped.step_index
    with pytest.raises(InvalidStateError, match="state_estimate"):  # not filtered as optimal
        env.step(FULL)
    assert env.unwrapped.step_index == stepped
