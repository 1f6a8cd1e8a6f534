"""The filter stage of the shield core as one strategy (:mod:`shields.filters`): the QP is the default,
the cone filters of the learning shields take its place, and every check of the core stays the core's."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from shields import CBFShield, VectorCBFShield
from shields.backends import Status
from shields.backends.base import request_box
from shields.core import SHIELD_INFO_KEYS, InvalidStateError, ShieldCore
from shields.filters import Filter, QPFilter
from shields.learning import GPCBFShield, VectorGPCBFShield
from shields.learning.cone import ConeFilter, ConeStep, stack_steps
from tests.shields.test_fallback_rows import HugeState
from tests.shields.test_integrity import CorruptInfo

ACC = "safe_envs/ACC-v2"


class Recording:
    """A filter that clips the request to its box and records what it was given."""

    info_keys = ("shield_seen",)

    def __init__(self, lo, hi):
        self.u_low, self.u_high = np.asarray(lo, float), np.asarray(hi, float)
        self.calls: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def filter(self, u_req, A, b, x, p):
        self.calls.append((np.array(x), np.array(A), np.array(b)))
        return ConeStep(np.clip(u_req, self.u_low, self.u_high), Status.OPTIMAL, 0.0, {"shield_seen": 1.0})

    def filter_batch(self, u_req, A, b, X, P):
        return stack_steps(
            [self.filter(u_req[i], A[i], b[i], X[i], None) for i in range(len(X))], len(self.u_low)
        )

    def step_info(self, result, n):
        return dict(result.info)

    def invalid_info(self, n):
        return {"shield_seen": np.nan if n is None else np.full(n, np.nan)}


def test_the_qp_is_the_default_filter_and_follows_the_protocol():
    env = CBFShield(gym.make(ACC))
    assert isinstance(env.core.filter, QPFilter) and env.core.filter is env.core.qp
    assert isinstance(env.core.filter, Filter) and env.core.info_keys == SHIELD_INFO_KEYS
    assert isinstance(GPCBFShield(gym.make(ACC), None).core.filter, ConeFilter)


def test_use_filter_checks_the_protocol_and_the_box():
    env = gym.make(ACC)
    core = ShieldCore(env.unwrapped.safety_model, env.action_space)
    with pytest.raises(TypeError, match=r"shields\.filters\.Filter"):
        core.use_filter(object())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="within the shield's box"):
        core.use_filter(Recording([-2.0], [1.0]))
    with pytest.raises(ValueError, match="1 entries"):
        core.use_filter(Recording([-1.0, -1.0], [1.0, 1.0]))
    core.use_filter(Recording([-0.5], [0.5]))
    assert core.info_keys == (*SHIELD_INFO_KEYS, "shield_seen")


def test_a_filter_sees_only_data_the_core_checked_and_gets_its_keys_on_every_path():
    env = CBFShield(HugeState(gym.make(ACC)), on_invalid_state="fallback")
    rec = Recording(env.core.qp.u_low, env.core.qp.u_high)
    env.core.use_filter(rec)
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        info = env.step(env.action_space.high)[4]
    assert info["shield_status"] == "invalid_input" and np.isnan(info["shield_seen"])
    assert rec.calls == []  # the overflowing rows never reached the filter
    ok = CBFShield(gym.make(ACC))
    ok.core.use_filter(rec)
    ok.reset(seed=0)
    with pytest.raises(TypeError):
        ok.step("0.5")
    assert rec.calls == []
    info = ok.step(np.array([0.5], dtype=np.float32))[4]
    assert info["shield_seen"] == 1.0 and len(rec.calls) == 1


def test_vector_overflow_and_masked_paths_merge_the_filters_keys():
    """Sub-env 1's rows overflow (the batch's overflow path), sub-env 2's estimate is NaN (the masked
    path of invalid states): both get the filter's invalid values, sub-env 0 its solved ones."""

    def make(i):
        if i == 1:
            return lambda: HugeState(gym.make(ACC))
        if i == 2:
            return lambda: CorruptInfo(gym.make(ACC), "state_estimate", np.nan)
        return lambda: gym.make(ACC)

    venv = VectorCBFShield(gym.vector.SyncVectorEnv([make(i) for i in range(3)]), on_invalid_state="fallback")
    venv.core.use_filter(Recording(venv.core.qp.u_low, venv.core.qp.u_high))
    venv.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        _, info = venv.filter_actions(np.full((3, 1), 0.5, dtype=np.float32))
    assert info["shield_status"].tolist() == ["optimal", "invalid_input", "invalid_input"]
    assert info["shield_seen"][0] == 1.0 and np.isnan(info["shield_seen"][1:]).all()


def test_gp_shield_with_several_inputs_filters_a_huge_request_as_the_box_face():
    """Two inputs (Clarabel): a request of 1e16 or 1e300 was ``solver_error`` with the box corner
    [−1, −1]; saturated to the request box it is the face's answer, as the QP's."""
    face = request_box(np.full(2, -1.0), np.full(2, 1.0))[1]

    def step(request):
        env = GPCBFShield(gym.make("safe_envs/QuadrotorVIO-v2", duration_s=1.0), None)
        env.reset(seed=0)
        info = env.step(request)[4]
        return info["shield_applied"], info["shield_status"]

    u_face, st_face = step(face)
    assert st_face == "optimal"
    for big in (1e16, 1e300):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # ‖u − u_req‖ of 1e300 overflows to inf
            u, st = step(np.full(2, big))
        assert st == "optimal"
        np.testing.assert_allclose(u, u_face, atol=1e-6)


def test_gp_shields_equal_the_qp_without_a_predictor():
    """No residual, β irrelevant: the cone filter is the CBF-QP (one input: both exact)."""
    rng = np.random.default_rng(100001)
    qp, gp = CBFShield(gym.make(ACC)), GPCBFShield(gym.make(ACC), None)
    qp.reset(seed=5)
    gp.reset(seed=5)
    for _ in range(40):
        a = rng.uniform(-2, 2, 1).astype(np.float32)
        iq, ig = qp.step(a)[4], gp.step(a)[4]
        np.testing.assert_allclose(ig["shield_applied"], iq["shield_applied"], atol=1e-6)
        assert ig["shield_status"] == iq["shield_status"]
    vq = VectorCBFShield(gym.vector.SyncVectorEnv([lambda: gym.make(ACC)] * 2))
    vg = VectorGPCBFShield(gym.vector.SyncVectorEnv([lambda: gym.make(ACC)] * 2), None)
    vq.reset(seed=7)
    vg.reset(seed=7)
    for _ in range(20):
        a = rng.uniform(-2, 2, (2, 1)).astype(np.float32)
        iq, ig = vq.step(a)[4], vg.step(a)[4]
        np.testing.assert_allclose(ig["shield_applied"], iq["shield_applied"], atol=1e-6)
        assert ig["shield_status"].tolist() == iq["shield_status"].tolist()
        assert ig["shield_residual_mean"].shape == (2, vg.safety_model.n_barriers)


def test_preview_matches_the_filter_and_raises_nothing_on_overflow():
    env = CBFShield(gym.make(ACC), on_invalid_state="fallback", fallback_action="last_certified")
    _, info = env.reset(seed=0)
    x, p = info["state_estimate"], info["safety_params"]
    last = env.core.last_certified.copy()
    u, status = env.core.preview(np.array([2.0]), x, p)
    np.testing.assert_array_equal(env.core.last_certified, last)
    u2, sinfo = env.filter_action(np.array([2.0]))
    np.testing.assert_array_equal(u, u2)
    assert status == sinfo["shield_status"]
    huge = np.array(x, dtype=float)
    huge[1] = 1e160
    u_bad, st_bad = env.core.preview(np.array([2.0]), huge, p)
    assert st_bad == Status.INVALID_INPUT and u_bad.tolist() == [0.0]
    raising = ShieldCore(env.safety_model, env.action_space)
    with pytest.raises(InvalidStateError):
        raising.filter_action(np.array([2.0]), huge, p)
