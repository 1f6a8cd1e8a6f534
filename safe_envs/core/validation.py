"""Shared argument and action validators: errors name the argument, the value and what is allowed."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np

__all__ = [
    "ActionCheck",
    "check_action",
    "check_bool",
    "check_choice",
    "check_finite",
    "check_nonnegative",
    "check_positive",
    "check_positive_int",
    "replace_params",
]

_NUMERIC_KINDS = "fiu"  # float, signed and unsigned integers; not bool, complex, str, object, datetime


def check_action(space: gym.spaces.Box, action: Any) -> np.ndarray:
    """Validate an action against a Box space; return it as a float64 array clipped to the box.

    Raises:
        TypeError: the action is not real-numeric (bool, complex, string, object or datetime arrays).
        ValueError: wrong shape, NaN/inf entries, or outside ``[low, high]`` (beyond 1e-6 relative).
    """
    raw = np.asarray(action)
    if raw.dtype.kind not in _NUMERIC_KINDS:
        raise TypeError(f"action must be a real numeric array, got dtype {raw.dtype} ({action!r})")
    a = raw.astype(np.float64, copy=False)
    if a.shape != space.shape:
        raise ValueError(f"action must have shape {space.shape}, got {a.shape} ({action!r})")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {action!r}")
    tol = 1e-6 * np.maximum(1.0, np.abs(space.high - space.low))
    if np.any(a < space.low - tol) or np.any(a > space.high + tol):
        raise ValueError(
            f"action {a.tolist()} is outside the action space [{space.low.tolist()}, "
            f"{space.high.tolist()}]; clip it (gymnasium.wrappers.ClipAction) or shield it"
        )
    return np.clip(a, space.low, space.high)


_FAST_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
_FAST_SIZE = 16  # actions up to this many entries are checked in Python floats


class ActionCheck:
    """:func:`check_action` for one ``Box``, with its bounds precomputed as Python floats.

    Calling it gives exactly what ``check_action(space, action)`` gives (the same clipped float64
    array, or the same error): a float32/float64 array of the space's shape is checked entry by entry
    in Python floats against thresholds computed once with :func:`check_action`'s own NumPy
    expressions (so the accept/reject decisions and the clipped values are bit-identical); anything
    else, and every rejected action, goes to :func:`check_action`. For a one-dimensional space of at
    most 16 entries this is about 5x cheaper than :func:`check_action`. The space's bounds are read
    once: the check belongs to that space object (:attr:`space`) and assumes its ``low``/``high``
    are not changed in place afterwards.
    """

    __slots__ = ("_bounds", "_fast", "shape", "space")

    def __init__(self, space: gym.spaces.Box) -> None:
        self.space = space
        self.shape = space.shape
        tol = 1e-6 * np.maximum(1.0, np.abs(space.high - space.low))
        self._fast = len(space.shape) == 1 and space.shape[0] <= _FAST_SIZE
        # (low − tol, high + tol, low, high) per entry, as check_action computes them
        self._bounds = (
            tuple(
                zip(
                    (space.low - tol).tolist(),
                    (space.high + tol).tolist(),
                    np.asarray(space.low, dtype=np.float64).tolist(),
                    np.asarray(space.high, dtype=np.float64).tolist(),
                    strict=True,
                )
            )
            if self._fast
            else ()
        )

    def __call__(self, action: Any) -> np.ndarray:
        if not (
            self._fast
            and type(action) is np.ndarray
            and action.dtype in _FAST_DTYPES
            and action.shape == self.shape
        ):
            return check_action(self.space, action)
        out = []
        for v, (lo_tol, hi_tol, lo, hi) in zip(action.tolist(), self._bounds, strict=False):  # shape checked
            if not (math.isfinite(v) and lo_tol <= v <= hi_tol):
                return check_action(self.space, action)  # raises the documented error
            out.append(lo if v < lo else hi if v > hi else v)  # np.clip: the value itself on a tie
        return np.array(out)


def _real(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    return float(value)


def check_finite(name: str, value: Any) -> float:
    """``value`` as a finite float; ``TypeError`` for non-numbers, ``ValueError`` for NaN/inf."""
    v = _real(name, value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def check_positive(name: str, value: Any) -> float:
    """``value`` as a float ``> 0`` (finite)."""
    v = check_finite(name, value)
    if v <= 0.0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return v


def check_positive_int(name: str, value: Any) -> int:
    """``value`` as an int ``≥ 1`` (a Python or NumPy integer, not a bool): counts, sizes, repeats."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    return int(value)


def check_nonnegative(name: str, value: Any) -> float:
    """``value`` as a float ``≥ 0`` (finite)."""
    v = check_finite(name, value)
    if v < 0.0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def check_bool(name: str, value: Any) -> bool:
    """``value`` if it is a bool (Python or numpy); a string such as ``"no"`` is rejected, not truthy."""
    if not isinstance(value, bool | np.bool_):
        raise TypeError(f"{name} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


def check_choice(name: str, value: Any, allowed: Iterable[Any]) -> Any:
    """``value`` if it is one of ``allowed``, else ``ValueError`` listing them."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    return value


P = TypeVar("P")


def replace_params(params: P, overrides: dict[str, Any], *, where: str) -> P:
    """``dataclasses.replace(params, **overrides)``; unknown keys raise ``TypeError`` naming the allowed ones.

    Args:
        params: a (frozen) dataclass instance, e.g. an env's parameter set.
        overrides: field values to change.
        where: what the keys are for (``"QuadrotorVIOEnv"``), used in the error message.
    """
    names = {f.name for f in dataclasses.fields(params)}  # type: ignore[arg-type]
    unknown = set(overrides) - names
    if unknown:
        raise TypeError(f"{where} got unknown parameters {sorted(unknown)}; allowed: {sorted(names)}")
    return dataclasses.replace(params, **overrides)  # type: ignore[type-var]
