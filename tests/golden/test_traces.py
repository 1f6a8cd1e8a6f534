"""Every env and shield reproduces its recorded trajectory (see ``traces.py``).

Discrete fields (episode flags, violation / success / collision, the shield's intervened flag and status, the
per-step sizes) must match exactly; floats within the cross-machine tolerances of :mod:`tests.tolerance`
(``|got − ref| ≤ 1e-12 + 1e-10·|ref|``, about 1000× the spread measured between machines). Set
``SAFE_ENVS_GOLDEN=exact`` to replay bit for bit instead (a local check on the machine that recorded them)::

    SAFE_ENVS_GOLDEN=exact .venv/bin/python -m pytest tests/golden
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from shields._compat import GYMNASIUM_1
from tests.compat import skip_without_extras
from tests.golden.traces import CASES, DATA, is_discrete, rollout
from tests.tolerance import assert_floats_close

EXACT = os.environ.get("SAFE_ENVS_GOLDEN", "") == "exact"


def assert_trace_matches(got: dict[str, np.ndarray], expected: dict[str, np.ndarray], name: str) -> None:
    """The comparison of one replayed case with its recording (exact where discrete or ``EXACT``)."""
    assert sorted(got) == sorted(expected), set(got) ^ set(expected)
    for key, value in expected.items():
        msg = f"{name}: {key}"
        if EXACT or is_discrete(key):
            np.testing.assert_array_equal(got[key], value, err_msg=msg)
        else:
            assert got[key].shape == value.shape, msg
            assert_floats_close(got[key], value, err_msg=msg)


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_trajectory_matches_recording(case):
    skip_without_extras(case.env_id)
    if case.num_envs and not GYMNASIUM_1:
        pytest.skip("vector cases were recorded with gymnasium 1.x's NEXT_STEP autoreset")
    with np.load(DATA / f"{case.name}.npz") as f:
        expected = dict(f)
    assert_trace_matches(rollout(case), expected, case.name)


def _reference() -> dict[str, np.ndarray]:
    with np.load(DATA / "acc_cbf.npz") as f:
        return dict(f)


def test_comparison_accepts_rounding_noise():
    """A few ulp on every float (what another CPU gives) passes."""
    ref = _reference()
    noisy = {k: v if is_discrete(k) else v * (1 + 4 * np.finfo(float).eps) for k, v in ref.items()}
    if not EXACT:
        assert_trace_matches(noisy, ref, "noisy")


@pytest.mark.parametrize(
    ("key", "change"),
    [
        ("obs", lambda v: v * (1 + 1e-8)),  # a behaviour change far below any plot's resolution
        ("shield_applied", lambda v: v + 1e-9),
        ("terminated", lambda v: np.where(np.arange(v.size) == v.size - 1, 1 - v, v)),  # one flag flipped
        ("shield_status", lambda v: np.where(np.arange(v.size) == 0, "relaxed", v)),
    ],
)
def test_comparison_catches_a_behaviour_change(key, change):
    ref = _reference()
    changed = {**ref, key: change(ref[key])}
    with pytest.raises(AssertionError, match=key):
        assert_trace_matches(changed, ref, "changed")
