"""The invalid-state fallback is the env's declared backup, and rows that cannot be solved take the
same declared path as invalid data (raise naming env, barriers and state, or the fallback).

Reproduces: ACC at full throttle with a NaN estimate from step 100 violated with the old default
fallback (the last ``optimal`` action re-applied); rows of magnitude 1e154–1e300 at a finite state
ended in ``ValueError: b must be finite``, a raising vector batch or ``solver_error``, and the GP
shield blamed a residual predictor it did not have.
"""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from shields import CBFShield, MitigatedCBFShield, VectorCBFShield
from shields.core import InvalidStateError, ShieldCore, get_backup_policy, rows_finite
from shields.learning import GPCBFShield
from shields.learning.shields.gp_vector import VectorGPCBFShield
from tests.safe_envs.fast_kwargs import FAST_KWARGS
from tests.shields.test_integrity import CorruptInfo

ENV_IDS = [
    "safe_envs/ACC-v2",
    "safe_envs/ACCSwitching-v1",
    "safe_envs/ACCHighway-v0",
    "safe_envs/ActiveSuspension-v2",
    "safe_envs/QuadrotorVIO-v2",
    "safe_envs/TractorTrailerTurn-v2",
    "safe_envs/TractorTrailerClutter-v2",
    "safe_envs/TractorTrailerCourse-v2",
]


def _episode_violates(env: gym.Env, seed: int) -> bool:
    env.reset(seed=seed)
    violated, done = False, False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        while not done:
            _, _, term, trunc, info = env.step(env.action_space.high)
            violated |= bool(info["violation"])
            done = term or trunc
    return violated


# ------------------------------------------------------------------ item: the default fallback
def test_acc_default_fallback_is_full_brake_and_safe_under_a_dropout():
    """The issue's experiment on seeds not used to build the backup: 0 violating episodes of 10."""
    violating = 0
    for seed in range(7000, 7010):
        base = gym.make("safe_envs/ACC-v2", randomize_start=True)
        env = CBFShield(
            CorruptInfo(base, "state_estimate", np.nan, start=100),
            on_invalid_state="fallback",
        )
        violating += _episode_violates(env, seed)
        assert env.last_info["shield_status"] == "invalid_input"
        np.testing.assert_array_equal(env.last_info["shield_applied"], env.action_space.low)
    assert violating == 0


def test_env_without_backup_gets_nearest_zero_with_a_warning_naming_how_to_declare_one():
    base = gym.make("safe_envs/ACC-v2")
    base.unwrapped.backup_policy = None
    env = CBFShield(CorruptInfo(base, "state_estimate", np.nan, start=1), on_invalid_state="fallback")
    env.reset(seed=0)
    env.step(env.action_space.high)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _, _, _, _, info = env.step(env.action_space.high)
    assert sum("backup_policy" in str(w.message) for w in caught) == 1
    assert info["shield_status"] == "invalid_input"
    np.testing.assert_array_equal(info["shield_applied"], [0.0])


def test_backup_sees_last_valid_state_applied_action_and_periods_never_invalid_data():
    calls = []

    def spy(x, p, u_last, k):
        calls.append((None if x is None else np.array(x), np.array(u_last), k))
        return np.array([-0.5])

    base = gym.make("safe_envs/ACC-v2")
    base.unwrapped.backup_policy = spy
    env = CBFShield(CorruptInfo(base, "state_estimate", np.nan, start=3), on_invalid_state="fallback")
    env.reset(seed=0)
    for _ in range(2):
        _, _, _, _, info = env.step(np.array([0.2], dtype=np.float32))
    x_valid, u_valid = np.array(info["state_estimate"]), info["shield_applied"].copy()
    _, _, _, _, info = env.step(np.array([0.2], dtype=np.float32))  # filtered at x_valid
    u_valid = info["shield_applied"].copy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for _ in range(3):
            _, _, _, _, info = env.step(env.action_space.high)
            assert info["shield_status"] == "invalid_input"
    assert [c[2] for c in calls] == [1, 2, 3]
    for x, u_last, _ in calls:
        np.testing.assert_array_equal(x, x_valid)
        assert np.isfinite(x).all()
        np.testing.assert_array_equal(u_last, u_valid)
    np.testing.assert_array_equal(info["shield_applied"], [-0.5])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_env_declares_a_picklable_backup_with_in_box_actions(env_id):
    env = gym.make(env_id, **FAST_KWARGS.get(env_id, {}))
    backup = get_backup_policy(env)
    assert backup is not None
    backup = pickle.loads(pickle.dumps(backup))
    _, info = env.reset(seed=3)
    u0 = np.zeros(env.action_space.shape)
    for x in (None, info["state_estimate"]):
        for k in (1, 5):
            u = np.asarray(backup(x, info.get("safety_params"), u0, k), dtype=float)
            assert u.shape == env.action_space.shape
            assert np.all(u >= env.action_space.low - 1e-9) and np.all(u <= env.action_space.high + 1e-9)
    env.close()


def test_tractor_backup_brakes_to_rest_with_the_steering_held():
    env = gym.make("safe_envs/TractorTrailerTurn-v2", steering="single")
    _, info = env.reset(seed=0)
    backup = get_backup_policy(env)
    x = np.array(info["state_estimate"], dtype=float)
    x[2] = 3.0  # 3 m/s
    u = backup(x, None, np.array([0.0, 0.4]), 1)
    assert u[0] == -1.0 and u[1] == 0.4  # full brake, tan δ1 held
    u_rest = backup(x, None, np.array([0.0, 0.4]), 40)  # 8 s later the predicted speed is 0
    assert u_rest[0] == 0.0 and u_rest[1] == 0.4


def test_vector_default_fallback_is_each_sub_envs_backup():
    venv = VectorCBFShield(
        gym.vector.SyncVectorEnv([lambda: gym.make("safe_envs/ACC-v2") for _ in range(2)]),
        on_invalid_state="fallback",
    )
    venv.reset(seed=0)
    venv.step(np.array([[0.1], [0.2]], dtype=np.float32))
    venv._infos = dict(venv._infos, state_estimate=np.array([[np.nan] * 3, venv._infos["state_estimate"][1]]))
    with pytest.warns(RuntimeWarning):
        u, sinfo = venv.filter_actions(np.ones((2, 1)))
    assert sinfo["shield_status"].tolist() == ["invalid_input", "optimal"]
    assert u[0, 0] == -1.0


def test_native_batched_env_exposes_the_backup():
    venv = gym.make_vec("safe_envs/ACC-v2", num_envs=2, vectorization_mode="vector_entry_point")
    assert get_backup_policy(venv) is not None
    shield = VectorCBFShield(venv, on_invalid_state="fallback")
    assert shield.core.backup is not None


def test_gp_and_mitigated_default_fallback_is_the_backup():
    for make in (
        lambda e: GPCBFShield(e, None, on_invalid_state="fallback"),
        lambda e: MitigatedCBFShield(e, on_invalid_state="fallback"),
    ):
        env = make(CorruptInfo(gym.make("safe_envs/ACC-v2"), "state_estimate", np.nan, start=1))
        env.reset(seed=0)
        env.step(np.array([0.3], dtype=np.float32))  # its info is the first invalid one
        with pytest.warns(RuntimeWarning):
            _, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))
        assert info["shield_status"] == "invalid_input"
        np.testing.assert_array_equal(info["shield_applied"], [-1.0])


def test_bad_fallback_name_raises():
    env = gym.make("safe_envs/ACC-v2")
    with pytest.raises(ValueError, match=r"fallback_action.*last_certified"):
        CBFShield(env, on_invalid_state="fallback", fallback_action="last")


# ------------------------------------------------------------------ item: rows that overflow
class Scaled(CBFShield):
    """A shield whose row hook scales the rows by ``scale`` (1e154–1e300: finite state, rows overflow)."""

    def __init__(self, env, scale, **kw):
        super().__init__(env, **kw)
        self.scale = scale

    def adjust_constraints(self, A, b, x, p):
        return A * self.scale, b * self.scale


SCALES = [1e155, 1e200, 1e300, np.inf]


@pytest.mark.parametrize("scale", SCALES)
def test_overflowing_rows_raise_invalid_state_naming_env_rows_and_state(scale):
    env = Scaled(gym.make("safe_envs/ACC-v2"), scale)
    env.reset(seed=0)
    with pytest.raises(InvalidStateError, match=r"safe_envs/ACC-v2.*headway.*state_estimate"):
        env.step(env.action_space.high)


@pytest.mark.parametrize("scale", SCALES)
def test_overflowing_rows_take_the_fallback(scale):
    env = Scaled(gym.make("safe_envs/ACC-v2"), scale, on_invalid_state="fallback")
    env.reset(seed=0)
    with pytest.warns(RuntimeWarning, match="not finite or overflow"):
        _, _, _, _, info = env.step(env.action_space.high)
    assert info["shield_status"] == "invalid_input"
    np.testing.assert_array_equal(info["shield_applied"], env.action_space.low)


def test_rows_finite_threshold():
    A, b = np.ones((2, 1)), np.ones(2)
    assert rows_finite(A, b) and rows_finite(A * 1e150, b)
    assert not rows_finite(A * 1e155, b) and not rows_finite(A, b * 1e300)
    assert not rows_finite(A, np.array([1.0, np.nan])) and not rows_finite(
        np.full((40, 1), 1e200), np.ones(40)
    )
    assert rows_finite(np.ones((40, 1)), np.ones(40))


class HugeState(gym.Wrapper):
    """A finite but huge speed estimate (1e160 m/s): the braking barrier's rows overflow."""

    def _fix(self, info):
        x = np.array(info["state_estimate"], dtype=float)
        x[1] = 1e160
        return dict(info, state_estimate=x)

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        return obs, self._fix(info)

    def step(self, a):
        obs, r, te, tr, info = self.env.step(a)
        return obs, r, te, tr, self._fix(info)


def test_gp_shield_overflowing_rows_do_not_blame_a_missing_predictor():
    env = GPCBFShield(HugeState(gym.make("safe_envs/ACC-v2")), None)
    env.reset(seed=0)
    with pytest.raises(InvalidStateError, match="not finite or overflow") as err:
        env.step(env.action_space.high)
    assert "predictor" not in str(err.value)
    fb = GPCBFShield(HugeState(gym.make("safe_envs/ACC-v2")), None, on_invalid_state="fallback")
    fb.reset(seed=0)
    with pytest.warns(RuntimeWarning):
        _, _, _, _, info = fb.step(fb.action_space.high)
    assert info["shield_status"] == "invalid_input"


def test_mitigated_shield_overflowing_rows_take_the_fallback():
    env = MitigatedCBFShield(HugeState(gym.make("safe_envs/ACC-v2")), on_invalid_state="fallback")
    env.reset(seed=0)
    with pytest.warns(RuntimeWarning):
        _, _, _, _, info = env.step(env.action_space.high)
    assert info["shield_status"] == "invalid_input"
    raising = MitigatedCBFShield(HugeState(gym.make("safe_envs/ACC-v2")))
    raising.reset(seed=0)
    with pytest.raises(InvalidStateError, match="headway"):
        raising.step(raising.action_space.high)


def _vector_huge(cls, n=3, huge=1, **kw):
    def make(i):
        return lambda: HugeState(gym.make("safe_envs/ACC-v2")) if i == huge else gym.make("safe_envs/ACC-v2")

    return cls(gym.vector.SyncVectorEnv([make(i) for i in range(n)]), **kw)


@pytest.mark.parametrize("cls", [VectorCBFShield, lambda e, **kw: VectorGPCBFShield(e, None, **kw)])
def test_vector_overflowing_rows_are_per_sub_env(cls):
    venv = _vector_huge(cls)
    venv.reset(seed=0)
    with pytest.raises(InvalidStateError, match=r"sub-envs \[1\].*headway"):
        venv.step(np.ones((3, 1), dtype=np.float32))
    ref = _vector_huge(cls, huge=-1)
    fb = _vector_huge(cls, on_invalid_state="fallback")
    ref.reset(seed=0)
    fb.reset(seed=0)
    req = np.full((3, 1), 0.5, dtype=np.float32)
    with pytest.warns(RuntimeWarning):
        u, info = fb.filter_actions(req)
    u_ref, info_ref = ref.filter_actions(req)
    assert info["shield_status"].tolist() == ["optimal", "invalid_input", "optimal"]
    assert u[1, 0] == -1.0
    np.testing.assert_array_equal(u[[0, 2]], u_ref[[0, 2]])


def test_core_filter_action_overflow_without_wrapper():
    env = gym.make("safe_envs/ACC-v2")
    core = ShieldCore(env.unwrapped.safety_model, env.action_space, source="acc")
    _, info = env.reset(seed=0)
    x = np.array(info["state_estimate"], dtype=float)
    x[1] = 1e160
    with pytest.raises(InvalidStateError, match="acc: the constraint rows"):
        core.filter_action(np.ones(1), x, info["safety_params"])


def test_async_vector_shield_finds_the_backup_without_breaking_the_workers():
    make = lambda: gym.make("safe_envs/ACC-v2")  # noqa: E731
    venv = VectorCBFShield(gym.vector.AsyncVectorEnv([make, make]), on_invalid_state="fallback")
    try:
        assert venv.core.backup is not None
        venv.reset(seed=0)
        venv.step(np.zeros((2, 1), np.float32))
    finally:
        venv.close()
