"""The single shield's request check: its fast path (a float32/float64 array of the input shape) gives
what the general path gives, and rejects what it rejects with the same error."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the envs)
from shields import CBFShield


@pytest.fixture(scope="module")
def core():
    return CBFShield(gym.make("safe_envs/ACC-v2").unwrapped).core


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fast_path_equals_the_general_path(core, dtype):
    for value in (-1.0, -0.3, 0.0, 0.7, 1.0, 3.5):
        fast = core.validate_action(np.array([value], dtype=dtype))
        general = core.validate_action([np.asarray(value, dtype=dtype)])  # a list: the general path
        assert fast.dtype == np.float64 and fast.shape == (1,)
        assert fast.tolist() == general.tolist()


def test_float64_request_is_returned_as_given(core):
    # astype(copy=False) on both paths: the request in the info is the caller's array
    a = np.array([0.25])
    assert core.validate_action(a) is a
    assert core.validate_action(a.astype(np.float32)) is not a


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fast_path_rejects_non_finite_requests(core, bad, dtype):
    with pytest.raises(ValueError, match="action must be finite"):
        core.validate_action(np.array([bad], dtype=dtype))


def test_other_requests_keep_the_general_checks(core):
    assert core.validate_action(np.array([[0.5]])).shape == (1,)  # (1, 1): reshaped
    assert core.validate_action(np.array([1], dtype=np.int64)).tolist() == [1.0]
    with pytest.raises(ValueError, match=r"shape \(1,\)"):
        core.validate_action(np.zeros(2))
    with pytest.raises(TypeError, match="numeric real"):
        core.validate_action(np.array([True]))
