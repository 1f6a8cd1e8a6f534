"""Shared argument and action validators: errors name the argument, the value and what is allowed."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np

from safe_envs.typing import ArrayLike

__all__ = [
    "ActionCheck",
    "action_tolerance",
    "check_action",
    "check_bool",
    "check_choice",
    "check_finite",
    "check_nonnegative",
    "check_options",
    "check_positive",
    "check_positive_int",
    "clip_action",
    "replace_params",
]

_NUMERIC_KINDS = "fiu"  # float, signed and unsigned integers; not bool, complex, str, object, datetime


def check_action(space: gym.spaces.Box, action: ArrayLike, *, strict: bool = True) -> np.ndarray:
    """Validate an action against a Box space; return it as a float64 array clipped to the box.

    ``strict=True`` (the default of this function) refuses an action outside the box;
    ``strict=False`` clips it (:func:`clip_action`, which also says whether it did).

    Raises:
        TypeError: the action is not real-numeric (bool, complex, string, object or datetime arrays).
        ValueError: wrong shape, NaN/inf entries, or (``strict``) outside ``[low, high]`` beyond
            :func:`action_tolerance`.
    """
    return clip_action(space, action, strict=strict)[0]


def action_tolerance(space: gym.spaces.Box) -> np.ndarray:
    """``1e-6 · max(1, high − low)`` per entry (action units): how far outside the box an action may lie
    and still count as inside (rounding, a float32 cast); such an action is clipped silently."""
    return 1e-6 * np.maximum(1.0, np.abs(space.high - space.low))


def clip_action(space: gym.spaces.Box, action: ArrayLike, *, strict: bool = False) -> tuple[np.ndarray, bool]:
    """``(a, clipped)``: the action as a float64 array clipped to the box, and whether some entry lay
    outside ``[low, high]`` by more than :func:`action_tolerance` (what ``strict=True`` refuses).

    Finite out-of-box actions are clipped, as Gymnasium's continuous envs do (``Pendulum-v1``
    clips its torque), so that an unclipped Gaussian policy sample can be stepped.

    Raises:
        TypeError: the action is not real-numeric (bool, complex, string, object or datetime arrays).
        ValueError: wrong shape or NaN/inf entries (always), outside the box (``strict=True`` only).
    """
    raw = np.asarray(action)
    if raw.dtype.kind not in _NUMERIC_KINDS:
        raise TypeError(f"action must be a real numeric array, got dtype {raw.dtype} ({action!r})")
    a = raw.astype(np.float64, copy=False)
    if a.shape != space.shape:
        raise ValueError(f"action must have shape {space.shape}, got {a.shape} ({action!r})")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {action!r}")
    tol = action_tolerance(space)
    outside = bool(np.any(a < space.low - tol) or np.any(a > space.high + tol))
    if outside and strict:
        raise ValueError(
            f"action {a.tolist()} is outside the action space [{space.low.tolist()}, "
            f"{space.high.tolist()}] and strict_actions=True; clip it (gymnasium.wrappers.ClipAction), "
            f"shield it, or leave strict_actions=False to have the env clip it"
        )
    return np.clip(a, space.low, space.high), outside


_FAST_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
_FAST_SIZE = 16  # actions up to this many entries are checked in Python floats


class ActionCheck:
    """:func:`clip_action` for one ``Box``, with its bounds precomputed as Python floats.

    :meth:`clip` gives exactly what ``clip_action(space, action, strict=strict)`` gives (the same
    clipped float64 array and flag, or the same error), and calling the check gives its array (what
    ``check_action(space, action, strict=strict)`` gives): a float32/float64 array of the space's shape
    is checked entry by entry in Python floats against thresholds computed once with
    :func:`clip_action`'s own NumPy expressions (so the accept/reject/clip decisions and the clipped
    values are bit-identical); anything else, and every rejected action, goes to :func:`clip_action`.
    For a one-dimensional space of at most 16 entries this is about 5x cheaper than
    :func:`clip_action`. The space's bounds are read once: the check belongs to that space object
    (:attr:`space`) and assumes its ``low``/``high`` are not changed in place afterwards.
    """

    __slots__ = ("_bounds", "_fast", "shape", "space", "strict")

    def __init__(self, space: gym.spaces.Box, *, strict: bool = True) -> None:
        self.space = space
        self.shape = space.shape
        self.strict = bool(strict)
        tol = action_tolerance(space)
        self._fast = len(space.shape) == 1 and space.shape[0] <= _FAST_SIZE
        # (low − tol, high + tol, low, high) per entry, as clip_action computes them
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

    def __call__(self, action: ArrayLike) -> np.ndarray:
        return self.clip(action)[0]

    def clip(self, action: ArrayLike) -> tuple[np.ndarray, bool]:
        """``(a, clipped)`` as :func:`clip_action` with this check's ``strict``."""
        if not (
            self._fast
            and type(action) is np.ndarray
            and action.dtype in _FAST_DTYPES
            and action.shape == self.shape
        ):
            return clip_action(self.space, action, strict=self.strict)
        out = []
        outside = False
        for v, (lo_tol, hi_tol, lo, hi) in zip(action.tolist(), self._bounds, strict=False):  # shape checked
            if not (math.isfinite(v) and lo_tol <= v <= hi_tol):
                if self.strict or not math.isfinite(v):
                    return clip_action(self.space, action, strict=self.strict)  # raises the documented error
                outside = True
            out.append(lo if v < lo else hi if v > hi else v)  # np.clip: the value itself on a tie
        return np.array(out), outside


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


def check_options(owner: str, options: Any) -> dict[str, Any]:
    """``reset``'s ``options`` as a new dict: ``None`` gives ``{}``; anything but a ``dict`` (a string, a
    number, a list — even an empty one) raises ``TypeError`` naming ``owner``, the value and its type."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise TypeError(
            f"{owner}.reset: options must be a dict or None, got {options!r} ({type(options).__name__})"
        )
    return dict(options)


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
