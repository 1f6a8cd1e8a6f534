"""Float comparisons that hold on any machine, and exact comparisons for everything discrete.

Results computed on two machines (or under two SIMD / libm code paths) differ in the last bits: another CPU
takes other vector kernels in NumPy and another ``libm`` in ``exp``/``sin``, and a C compiler may contract
``a*b + c`` into one FMA. The recorded golden traces differ between the recording machine and two others (an
AMD EPYC with AVX2 + FMA, and this project's 2-core CI VM, with and without NumPy's AVX2 kernels) by at most
4.4e-15 absolute, with every discrete field equal (``python -m tests.golden.traces --spread``). Relative to
the entry the spread is at most 3.1e-15 on entries above 1, 1.7e-12 above 1e-3, and up to 7.4e-10 only on
entries of about 1e-6 that are differences of much larger numbers (rewards near zero), which the absolute term
covers.

With ``|got − ref| ≤ ATOL + RTOL·|ref|`` below, the largest measured difference uses 0.26 % of the tolerance
(a margin of about 380×), while a change of behaviour (a changed parameter, gain, solver tolerance or branch)
moves some recorded quantity by far more than 1e-10 relative: a float that passes is the same result, and a
float that fails is a real change.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

#: Relative tolerance of cross-machine float comparisons: ``|got − ref| ≤ ATOL + RTOL·|ref|``.
RTOL = 1e-10
#: Absolute tolerance of cross-machine float comparisons (entries whose size is rounding noise, e.g. a
#: reward or a correction that is zero up to 1e-16).
ATOL = 1e-12


def assert_floats_close(got: Any, ref: Any, err_msg: str = "") -> None:
    """``got`` equals ``ref`` within ``ATOL + RTOL·|ref|`` entry-wise; NaN only where ``ref`` is NaN,
    infinities exactly."""
    np.testing.assert_allclose(
        np.asarray(got, dtype=np.float64),
        np.asarray(ref, dtype=np.float64),
        rtol=RTOL,
        atol=ATOL,
        equal_nan=True,
        err_msg=err_msg,
    )


def _is_float(value: Any) -> bool:
    return isinstance(value, float | np.floating) or (
        isinstance(value, np.ndarray) and value.dtype.kind in "fc"
    )


def assert_records_close(got: Iterable[Mapping[str, Any]], ref: Iterable[Mapping[str, Any]]) -> None:
    """Two lists of result rows (dicts) agree: the same keys, floats within the tolerances above,
    everything else (strings, ints, bools, statuses, counts) exactly."""
    got, ref = list(got), list(ref)
    assert len(got) == len(ref), f"{len(got)} rows vs {len(ref)}"
    for i, (a, b) in enumerate(zip(got, ref, strict=True)):
        assert sorted(a) == sorted(b), f"row {i}: keys differ: {set(a) ^ set(b)}"
        for key, value in b.items():
            if _is_float(value) or _is_float(a[key]):
                assert_floats_close(a[key], value, err_msg=f"row {i}: {key}")
            else:
                assert a[key] == value, f"row {i}: {key}: {a[key]!r} != {value!r}"
