"""What a shield reads, checked: requests (numeric real arrays only) and the state in ``info``.

A CBF shield is only as good as the rows it builds, and a row built at a NaN, infinite or
mis-shaped state (or with missing safety parameters) means nothing; a solver may even count a NaN
row as satisfied. These helpers decide whether the data a shield is about to use is trustworthy:
:func:`read_state` / :func:`read_states` for ``info["state_estimate"]`` and ``info["safety_params"]``
(the info contract of ``docs/design.md``), :func:`check_action_dtype` for requests. What the shield
does with invalid data (raise, or apply a declared fallback with status ``invalid_input``) is the
``on_invalid_state`` option of :class:`~shields.core.ShieldCore`.

Example:
    >>> import numpy as np
    >>> finite_real(np.array([1.0, 2.0]), (2,)) is not None, finite_real([1.0, np.nan], (2,))
    (True, None)
    >>> finite_real([1.0, None], (2,)), finite_real(np.array([1 + 0j, 2]), (2,))
    (None, None)
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from shields import info_keys as K
from shields.safety_model import SafetyModel
from shields.typing import ArrayLike

__all__ = [
    "INVALID_STATE_MODES",
    "InvalidStateError",
    "all_finite",
    "check_action_dtype",
    "checked_fallback",
    "finite_real",
    "no_vanished_row",
    "read_state",
    "read_states",
]

#: What a shield does when the state estimate or parameters it reads are invalid: ``"raise"`` an
#: :class:`InvalidStateError`, or apply the declared ``fallback_action`` with status ``invalid_input``.
INVALID_STATE_MODES = ("raise", "fallback")

#: dtype kinds a numeric real array may have (signed, unsigned integers and floats; no bool).
_REAL_KINDS = frozenset("iuf")
_F8 = np.dtype(np.float64)


class InvalidStateError(ValueError):
    """The ``state_estimate`` or ``safety_params`` a shield read is missing, non-finite, not real or
    of the wrong shape: no constraint row can be trusted at such a state."""


def finite_real(value: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    """``value`` as an array if it is a finite, real, numeric array of ``shape``, else ``None``.

    Integers and floats of any width pass (the array is returned as read, not converted); bool,
    complex, str, object (``None`` entries) and datetime arrays do not. Small vectors are tested with
    :func:`all_finite`, which keeps the per-step cost below a microsecond.
    """
    try:
        a = value if type(value) is np.ndarray else np.asarray(value)
    except (TypeError, ValueError):  # ragged sequences
        return None
    if a.dtype.kind not in _REAL_KINDS or a.shape != shape:
        return None
    return a if all_finite(a) else None


def all_finite(a: np.ndarray) -> bool:
    """Whether every entry of the numeric array ``a`` is finite: integers are; a small array is tested
    with one Python sum, a larger one with one NumPy sum (NaN and ±inf propagate; an overflow to inf
    falls back to the element-wise test). Well under a microsecond for the shield's arrays."""
    if a.dtype.kind in "iu":
        return True
    if a.size <= 16:
        if math.isfinite(sum(a.tolist() if a.ndim == 1 else a.ravel().tolist())):
            return True
    elif math.isfinite(a.sum()):
        return True
    return bool(np.isfinite(a).all())


def no_vanished_row(A: np.ndarray) -> bool:
    """``True`` when every row of one state's ``A (k, m)`` has an entry of magnitude ``≥ 1e-12``, tested
    in Python floats (~5x cheaper than NumPy for a few rows). ``False``: a row may be small, or a NaN
    came first (Python's ``min``/``max`` skip a NaN only after a number); the caller then asks NumPy."""
    if A.shape[1] == 1:
        least = min(map(abs, A.ravel().tolist()), default=1.0)
    else:
        least = min((max(map(abs, row)) for row in A.tolist()), default=1.0)
    return least >= 1e-12


def check_action_dtype(action: ArrayLike, what: str = "action") -> np.ndarray:
    """``action`` as an array; ``TypeError`` unless it is numeric and real (integers or floats).

    Rejects bool, complex, str, bytes, object and datetime values, which ``np.asarray(.., float)``
    would either convert silently ("0.5", ``True``, the real part of a complex) or fail on obscurely.
    """
    try:
        a = action if type(action) is np.ndarray else np.asarray(action)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{what} must be a numeric real array, got {action!r} ({exc})") from None
    if a.dtype.kind not in _REAL_KINDS:
        raise TypeError(
            f"{what} must be a numeric real array (integer or float dtype), got dtype {a.dtype} "
            f"({action!r}); bool, complex, str, object and datetime values are not actions"
        )
    return a


def _present(infos: dict[str, Any], key: str) -> bool:
    """Whether every sub-env of a vector ``infos`` holds ``key`` (Gymnasium's ``_key`` mask)."""
    if key not in infos:
        return False
    mask = infos.get(f"_{key}")
    if mask is None:
        return True
    mask = np.asarray(mask)
    return all(mask.tolist()) if mask.size <= 16 else np.count_nonzero(mask) == mask.size


def _sub_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """The ``state_estimate`` and ``safety_params`` of sub-env ``i`` of a vector env's ``infos``
    (absent where Gymnasium's ``_key`` mask is false or the value cannot be indexed)."""
    out: dict[str, Any] = {}
    for key in (K.STATE_ESTIMATE, K.SAFETY_PARAMS):
        if key not in infos:
            continue
        mask = np.asarray(infos.get(f"_{key}", True))
        if mask.ndim and not (i < mask.size and mask[i]):
            continue
        try:
            out[key] = _real_object_row(infos[key][i])
        except (TypeError, IndexError, KeyError):
            out[key] = None
    return out


def _real_object_row(value: Any) -> Any:
    """A sub-env's row of an ``object`` stack as float64 when every entry is a real number (not bool).

    Gymnasium's merge of the sub-envs' infos takes its dtype from the first sub-env, so one sub-env whose
    estimate holds a ``None`` (or a str) makes the whole ``(N, n)`` stack ``object``: the rows of the
    other sub-envs are still real numbers and are read as such, so only the bad sub-env gets the
    fallback. Anything else is returned unchanged (and rejected by :func:`finite_real`).
    """
    if type(value) is not np.ndarray or value.dtype != object:
        return value
    entries = value.ravel().tolist()
    if all(
        isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool) for v in entries
    ):
        return np.array(entries, dtype=float).reshape(value.shape)
    return value


def read_state(info: dict[str, Any], model: SafetyModel, source: str) -> tuple[np.ndarray, Any]:
    """``(x, p)`` from one env's ``info``; :class:`InvalidStateError` naming the key, ``source`` (the
    env) and the value unless ``state_estimate`` is ``(state_dim,)`` finite reals and, when ``model``
    has parameters, ``safety_params`` is ``(param_dim,)`` finite reals. Valid values are returned as
    read (``p`` too when the model has no parameters: it is not used)."""
    # the common case in one test: float64 arrays of the model's shapes whose entries sum to a finite
    # number, so every entry is finite (a NaN or ±inf anywhere makes the sum non-finite; an overflow
    # only sends valid data to the entry-wise tests below)
    raw, p, npar = info.get(K.STATE_ESTIMATE), info.get(K.SAFETY_PARAMS), model.param_dim
    if type(raw) is np.ndarray and raw.dtype is _F8 and raw.shape == (model.state_dim,):
        if not npar:
            if math.isfinite(sum(raw.tolist())):
                return raw, p
        elif type(p) is np.ndarray and p.dtype is _F8 and p.shape == (npar,):
            if math.isfinite(sum(raw.tolist()) + sum(p.tolist())):
                return raw, p
    if K.STATE_ESTIMATE not in info:
        raise InvalidStateError(
            f"{source}: info has no 'state_estimate'; a shielded env must put it in the info of reset() "
            "and step()"
        )
    raw = info[K.STATE_ESTIMATE]
    x = finite_real(raw, (model.state_dim,))
    if x is None:
        raise InvalidStateError(
            f"{source}: info['state_estimate'] must be {model.state_dim} finite real numbers, got {raw!r}"
        )
    p = info.get(K.SAFETY_PARAMS)
    if model.param_dim:
        pa = None if p is None else finite_real(p, (model.param_dim,))
        if pa is None:
            raise InvalidStateError(
                f"{source}: info['safety_params'] must be {model.param_dim} finite real numbers "
                f"(safety model {model.name!r} has parameters), got "
                + ("no such key" if K.SAFETY_PARAMS not in info else repr(p))
            )
        return x, pa
    return x, p


def read_states(
    infos: dict[str, Any], n: int, model: SafetyModel, source: str
) -> tuple[np.ndarray, Any, np.ndarray | None, list[str]]:
    """``(X (n, state_dim), P, bad, errors)`` from a vector env's ``infos``.

    ``bad`` is ``None`` when every sub-env's data is valid (the fast path: one test of the stacked
    arrays), else the ``(n,)`` mask of the sub-envs whose state or parameters are invalid (their rows
    of ``X``/``P`` are zeros) and ``errors`` the :func:`read_state` message of each.
    """
    raw_x, raw_p = infos.get(K.STATE_ESTIMATE), infos.get(K.SAFETY_PARAMS)
    x_ok = _present(infos, K.STATE_ESTIMATE) and finite_real(raw_x, (n, model.state_dim)) is not None
    p_ok = not model.param_dim or (
        _present(infos, K.SAFETY_PARAMS) and finite_real(raw_p, (n, model.param_dim)) is not None
    )
    if x_ok and p_ok:
        return np.asarray(raw_x, dtype=float), raw_p, None, []
    X, P = np.zeros((n, model.state_dim)), np.zeros((n, model.param_dim))
    bad = np.zeros(n, dtype=bool)
    errors = []
    for i in range(n):
        try:
            x, p = read_state(_sub_info(infos, i), model, source)
        except InvalidStateError as exc:
            bad[i] = True
            errors.append(f"sub-env {i}: {exc}")
            continue
        X[i] = x
        if model.param_dim:
            P[i] = p
    return X, (P if model.param_dim else raw_p), (bad if bad.any() else None), errors


def checked_fallback(m: int, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """A declared fallback action as floats: ``(m,)`` or ``(k, m)`` finite reals, else ``ValueError``."""
    u = finite_real(value, np.shape(value))
    if u is None or (u.shape != (m,) and (u.ndim != 2 or u.shape[1] != m)):
        raise ValueError(
            f"fallback_action must give {m} finite real numbers (or an array of shape {shape}), got {value!r}"
        )
    return u.astype(float)
