"""The one CBF-QP shield core behind every wrapper (single env, vector env, mitigated).

:class:`ShieldCore` knows nothing of Gymnasium's step API: it owns the safety model, the input box
(action space ∩ model bounds), the :class:`~shields.qp.QPFilter`, the robustness margin, the
intervention tolerance and penalty, and it turns a requested action and a state estimate into a safe
action and the ``shield_*`` info keys. The wrappers of :mod:`shields.wrappers` only read the state from
``info`` and call it. One filter step (rows of T eq. 4.37–4.40, the CBF-QP of T eq. 3.44 / 4.38)::

    validate u_req ─► rows (h, A, b) at (x, p), margin on b ─► adjust_rows hook ─► rows_finite
        ─► filter (QP, or the cone filter of a learned residual) ─► shield_* info

The filter stage is a strategy (:class:`~shields.filters.Filter`, set by :meth:`ShieldCore.use_filter`):
the QP by default, the GP cone filters of :mod:`shields.learning` for the learning shields; every other
stage, and every check, is the core's.

The same stages exist for a batch of ``N`` states (:meth:`ShieldCore.filter_actions`), built by one
native call and solved by :func:`shields.batch.solve_batch`.

Example:
    >>> import gymnasium as gym, numpy as np, safe_envs
    >>> from shields.core import ShieldCore
    >>> env = gym.make("safe_envs/ACC-v2")
    >>> core = ShieldCore(env.unwrapped.safety_model, env.action_space)
    >>> _, info = env.reset(seed=0)
    >>> u, sinfo = core.filter_action(np.ones(1), info["state_estimate"], info["safety_params"])
    >>> sinfo["shield_status"], u.dtype
    ('optimal', dtype('float32'))
"""

from __future__ import annotations

import math
import operator
import time
import warnings
from collections.abc import Callable
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from shields import info_keys as K
from shields.backends import Status
from shields.filters import Filter, QPFilter
from shields.inputs import (
    INVALID_STATE_MODES,
    InvalidStateError,
    all_finite,
    check_action_dtype,
    checked_fallback,
    no_vanished_row,
    read_state,
    read_states,
)
from shields.options import LAST_CERTIFIED, ShieldOptions, nonnegative
from shields.safety_model import SafetyModel
from shields.typing import ArrayLike, FloatArray

__all__ = [
    "INVALID_STATE_MODES",
    "LAST_CERTIFIED",
    "SHIELD_INFO_KEYS",
    "BackupPolicy",
    "InvalidStateError",
    "RowHook",
    "ShieldCore",
    "ShieldOptions",
    "check_kwargs",
    "get_backup_policy",
    "get_safety_model",
    "nonnegative",
    "rows_finite",
]

_OPTIMAL = Status.OPTIMAL
_FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))

#: The keys :meth:`ShieldCore.shield_info` adds to ``info`` (scalars for one env, ``(N,)`` arrays for N).
SHIELD_INFO_KEYS = tuple(key.name for key in K.SHIELD_KEYS)

#: ``adjust_rows(A, b, x, p) -> (A, b)``: the rows to enforce, given those built at ``(x, p)``.
RowHook = Callable[[np.ndarray, np.ndarray, np.ndarray, Any], tuple[np.ndarray, np.ndarray]]


#: ``backup(x, p, u_last, k) -> action (m,)``: an env's declared backup policy (see :func:`get_backup_policy`).
BackupPolicy = Callable[[np.ndarray | None, Any, np.ndarray, int], Any]


def get_backup_policy(env: Any) -> BackupPolicy | None:
    """The backup policy an environment declares (``env.unwrapped.backup_policy``), or ``None``.

    The shield finds it the way it finds ``safety_model``: a callable attribute ``backup_policy`` of
    the base env, ``backup_policy(x, p, u_last, k) -> action (m,)``, where ``(x, p)`` is the last *valid*
    state estimate (and parameters) the shield read (``None`` before the first), ``u_last`` the action
    the shield applied at that state (the box point nearest zero before the first) and ``k ≥ 1`` the
    number of control periods since ``x`` was read (the plant has since moved one period under
    ``u_last`` and ``k − 1`` under the backup's own actions). It must never look at invalid data (it is given none) and
    should keep the env's safe set invariant from any state the shield could last have certified;
    each env documents whether that is proven or measured. ``None`` attribute: no backup declared."""
    fn = getattr(getattr(env, "unwrapped", env), "backup_policy", None)
    if fn is not None and not callable(fn):
        raise TypeError(
            f"{type(getattr(env, 'unwrapped', env)).__name__}.backup_policy must be callable "
            f"(x, p, u_last, k) -> action or None, got {type(fn).__name__}"
        )
    return fn


def rows_finite(A: np.ndarray, b: np.ndarray) -> bool:
    """Whether the rows ``A``, ``b`` (one state or a batch) can be solved in floating point: every
    entry finite and the sum of all squared entries below the float range (≈ 1.8e308), so no row norm
    and no product the QP forms overflows. One test: ``Σ A² + Σ b²`` is finite. Rows of magnitude
    beyond ≈ 1e154 fail it (finite, but their squares overflow in the normalisation of the QP)."""
    if A.size + b.size <= 32:  # Python floats: ~0.8 µs, and an overflow gives inf without a warning
        values = A.ravel().tolist() + b.ravel().tolist()
        return math.isfinite(sum(map(operator.mul, values, values)))
    a, c = A.reshape(-1), b.reshape(-1)
    with np.errstate(over="ignore", invalid="ignore"):
        return math.isfinite(float(np.dot(a, a)) + float(np.dot(c, c)))


def _sub_envs(rows: np.ndarray | None, n: int) -> np.ndarray:
    """The sub-env indices of a batch: all ``n`` when ``rows`` is ``None``, else where the mask ``rows`` is set."""
    return np.arange(n) if rows is None else np.flatnonzero(rows)


def get_safety_model(env: gym.Env) -> SafetyModel:
    """The :class:`SafetyModel` an environment provides (``env.unwrapped.safety_model``)."""
    model = getattr(env.unwrapped, "safety_model", None)
    if not isinstance(model, SafetyModel):
        raise TypeError(
            f"{env.unwrapped.__class__.__name__} provides no safety model: give it an attribute "
            "`safety_model` (a shields.SafetyModel) and put `state_estimate` in the info of reset() "
            "and step() (the info contract of docs/design.md), or pass safety_model=... to the shield"
        )
    return model


def check_kwargs(owner: str, kwargs: dict[str, Any]) -> None:
    """``TypeError`` naming ``owner`` if ``kwargs`` (the unknown keyword arguments) is not empty."""
    if kwargs:
        raise TypeError(f"{owner} got unknown keyword arguments: {sorted(kwargs)}")


def _check_box(space: gym.Space, model: SafetyModel, what: str) -> spaces.Box:
    if not isinstance(space, spaces.Box):
        raise TypeError(f"{what} must be a gymnasium.spaces.Box, got {type(space).__name__}")
    if space.shape != (model.input_dim,):
        raise TypeError(
            f"{what} has shape {space.shape}, but the safety model {model.name!r} has "
            f"{model.input_dim} inputs; expected shape ({model.input_dim},)"
        )
    return space


def _bounds(space: spaces.Box, model: SafetyModel) -> tuple[np.ndarray, np.ndarray]:
    lo = np.maximum(space.low.astype(float), model.u_low)
    hi = np.minimum(space.high.astype(float), model.u_high)
    if np.any(lo > hi):
        raise ValueError(
            f"action space [{space.low}, {space.high}] and safety-model bounds "
            f"[{model.u_low}, {model.u_high}] do not intersect"
        )
    return lo, hi


class ShieldCore:
    """One CBF-QP shield: validation, constraint rows, the row hook, the QP and the info keys.

    Args:
        safety_model: the nominal model and barriers (``A u ≤ b`` of T eq. 3.44 / 4.38).
        action_space: the (single-env) action ``Box``; the QP box is its intersection with the
            model's ``u_low``/``u_high``, and filtered actions are cast to its dtype.
        options: the shield options (:class:`~shields.options.ShieldOptions`: solver, solver_options,
            weights, slack_penalty, margin, intervention_tol, intervention_penalty, record_time,
            on_invalid_state, fallback_action; their defaults, checks and meaning are documented there).
            For a batch, ``fallback_action`` may also be ``(N, m)`` and a callable gets the stacked
            infos; ``"last_certified"`` is kept per sub-env.
        **flat: the same options as flat keywords (``margin=0.1``), replacing the fields of ``options``;
            any other keyword raises ``TypeError``.
        backup: the env's backup policy ``(x, p, u_last, k) -> action`` (:func:`get_backup_policy`):
            given the last valid state the shield read, the action applied there and the periods since;
            the wrappers find it as ``env.unwrapped.backup_policy``.
        adjust_rows: hook ``(A, b, x, p) -> (A, b)`` run between the rows and the QP (robust margins,
            learned residuals, the mitigations of :mod:`shields.mitigations`). It receives what the
            filter call built: ``(k, m)``, ``(k,)`` and one state for :meth:`filter_action`;
            ``(N, k, m)``, ``(N, k)`` and ``(N, n)`` states for :meth:`filter_actions`.
        space_name: how errors name ``action_space``.
        source: how errors name the env whose info is read.
    """

    def __init__(
        self,
        safety_model: SafetyModel,
        action_space: gym.Space,
        options: ShieldOptions | None = None,
        *,
        adjust_rows: RowHook | None = None,
        space_name: str = "the env's action space",
        source: str = "the env",
        backup: BackupPolicy | None = None,
        **flat: Any,
    ) -> None:
        opts = ShieldOptions.resolve(type(self).__name__, options, flat)
        #: the validated options this core was built with (:class:`~shields.options.ShieldOptions`)
        self.options = opts
        weights = opts.weights
        fallback_action = opts.fallback_action
        if not isinstance(safety_model, SafetyModel):
            raise TypeError(f"safety_model must be a shields.SafetyModel, got {type(safety_model).__name__}")
        space = _check_box(action_space, safety_model, space_name)
        self.safety_model = safety_model
        lo, hi = _bounds(space, safety_model)
        if weights is None:
            weights = safety_model.input_weights
        #: the QP (box = action space ∩ model bounds, weights, backend): the default filter, and the
        #: box and weights another filter (:meth:`use_filter`) is built from
        self.qp = QPFilter(
            lo,
            hi,
            weights=weights,
            solver=opts.solver,
            slack_penalty=opts.slack_penalty,
            solver_options=None if opts.solver_options is None else dict(opts.solver_options),
            priorities=safety_model.priorities,
        )
        #: the filter stage (:mod:`shields.filters`): the QP unless :meth:`use_filter` set another
        self.filter: Filter = self.qp
        self._extra: tuple[str, ...] = ()
        self.margin = opts.margin
        self.intervention_tol = opts.intervention_tol
        self.intervention_penalty = opts.intervention_penalty
        self.record_time = opts.record_time
        self.adjust_rows = adjust_rows
        self.dtype = space.dtype
        self._u_shape = (safety_model.input_dim,)  # a request's shape (validate_action's fast path)
        self.on_invalid_state = opts.on_invalid_state
        if (
            fallback_action is not None
            and not callable(fallback_action)
            and not isinstance(fallback_action, str)
        ):
            fallback_action = checked_fallback(
                self.safety_model.input_dim, fallback_action, (safety_model.input_dim,)
            )
        self.fallback_action = fallback_action
        self.source = source
        #: the last action applied with status ``optimal``: ``(m,)`` (single) or ``(N, m)`` (batch)
        self.last_certified: np.ndarray = np.clip(np.zeros(safety_model.input_dim), lo, hi)
        if backup is not None and not callable(backup):
            raise TypeError(f"backup must be callable (x, p, u_last, k) -> action or None, got {backup!r}")
        self.backup = backup
        self._warned_invalid = False
        self._warned_no_backup = False
        self._warned_rows: set[int] = set()
        # what a backup may use (fallback mode): the last valid (x, p) read, the last applied action,
        # the periods since; a batch keeps (N, ...) arrays, created at its first step
        self._track = opts.on_invalid_state == "fallback"
        self._last_x: Any = None
        self._last_p: Any = None
        self._last_u: np.ndarray = self.last_certified
        self._since: Any = 0  # int (single) or (N,) ints (batch)
        self._have: np.ndarray | None = None

    # ----------------------------------------------------------------- the filter strategy
    def use_filter(self, filter: Filter) -> None:
        """Solve with ``filter`` (a :class:`~shields.filters.Filter`) instead of the QP; every other stage
        of the pipeline (validation, rows, the invalid-data path, records, info keys) stays the core's.

        ``TypeError`` unless ``filter`` follows the protocol; ``ValueError`` unless its box lies within
        the core's (action space ∩ model bounds) and has the model's input dimension."""
        if not isinstance(filter, Filter):
            raise TypeError(
                "filter must follow shields.filters.Filter (u_low, u_high, info_keys, filter, filter_batch, "
                f"step_info, invalid_info), got {type(filter).__name__}"
            )
        m = self.safety_model.input_dim
        lo, hi = np.asarray(filter.u_low, dtype=float), np.asarray(filter.u_high, dtype=float)
        if lo.shape != (m,) or hi.shape != (m,) or np.any(lo < self.qp.u_low) or np.any(hi > self.qp.u_high):
            raise ValueError(
                f"filter box [{lo}, {hi}] must have {m} entries and lie within the shield's box "
                f"[{self.qp.u_low}, {self.qp.u_high}]"
            )
        self.filter = filter
        self._extra = tuple(filter.info_keys)

    @property
    def info_keys(self) -> tuple[str, ...]:
        """Every info key a filtered step adds: :data:`SHIELD_INFO_KEYS` and the filter's own."""
        return SHIELD_INFO_KEYS + self._extra

    # ----------------------------------------------------------------- inputs
    def validate_action(self, action: ArrayLike) -> np.ndarray:
        """The request as a float array of shape ``(m,)``; ``TypeError`` for a non-numeric or
        non-real dtype (:func:`shields.inputs.check_action_dtype`), ``ValueError`` for NaN/inf or a wrong shape."""
        if type(action) is np.ndarray and action.dtype in _FLOAT_DTYPES and action.shape == self._u_shape:
            u = action.astype(float, copy=False)  # the common request: what the general path gives it
            if all_finite(u):
                return u
            raise ValueError(f"action must be finite, got {action!r}")
        u = check_action_dtype(action).astype(float, copy=False)
        m = self.safety_model.input_dim
        if u.shape != (m,):
            if u.size == m and u.ndim <= 2:
                u = u.reshape(m)
            else:
                raise ValueError(f"action must have shape ({m},), got {np.shape(action)}")
        if not all_finite(u):
            raise ValueError(f"action must be finite, got {action!r}")
        return u

    def validate_actions(self, actions: ArrayLike, n: int) -> np.ndarray:
        """A batch of requests as a float array ``(n, m)``; ``ValueError`` for NaN/inf or a wrong shape."""
        m = self.safety_model.input_dim
        u = check_action_dtype(actions, "actions").astype(float, copy=False)
        if u.shape != (n, m):
            raise ValueError(f"actions must have shape ({n}, {m}), got {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ValueError("actions must be finite (found NaN or inf)")
        return u

    # ----------------------------------------------------------------- the state read from info
    def read_state(self, info: dict[str, Any]) -> tuple[np.ndarray, Any]:
        """``(x, p)`` from one env's ``info``, validated (:func:`shields.inputs.read_state`)."""
        return read_state(info, self.safety_model, self.source)

    def read_states(self, infos: dict[str, Any], n: int) -> tuple[np.ndarray, Any, np.ndarray | None]:
        """``(X, P, bad)`` from a vector env's ``infos`` (:func:`shields.inputs.read_states`);
        :class:`InvalidStateError` naming every invalid sub-env in ``"raise"`` mode."""
        X, P, bad, errors = read_states(infos, n, self.safety_model, self.source)
        if bad is not None and self.on_invalid_state == "raise":
            raise InvalidStateError("; ".join(errors))
        return X, P, bad

    def on_invalid(
        self, u_req: np.ndarray, info: Any, exc: InvalidStateError, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Re-raise ``exc`` (``"raise"`` mode), or apply the fallback action to the request ``u_req``
        (``(m,)``, or ``(k, m)`` for the sub-envs ``rows`` of a batch) with status ``invalid_input``."""
        if self.on_invalid_state == "raise":
            raise exc
        if not self._warned_invalid:
            self._warned_invalid = True
            warnings.warn(
                f"invalid shield input, applying the declared fallback action (status 'invalid_input'; "
                f"further cases are counted, not warned): {exc}",
                RuntimeWarning,
                stacklevel=4,
            )
        u = self.fallback(u_req.shape, info, rows)
        self._note_fallback(u, rows)
        nb = self.safety_model.n_barriers
        if u.ndim == 1:
            sinfo = self.shield_info(u_req, u, Status.INVALID_INPUT, 0.0, 0.0, np.full(nb, np.nan))
            if self._extra:
                sinfo.update(self.filter.invalid_info(None))
            return u, sinfo
        k = u.shape[0]
        status = np.full(k, Status.INVALID_INPUT.value)
        sinfo = self.shield_info(u_req, u, status, np.zeros(k), np.zeros(k), np.full((k, nb), np.nan))
        if self._extra:
            sinfo.update(self.filter.invalid_info(k))
        return u, sinfo

    def fallback(self, shape: tuple[int, ...], info: Any, rows: np.ndarray | None = None) -> np.ndarray:
        """The declared fallback action of ``shape`` (``(m,)``, or ``(k, m)`` for the sub-envs ``rows``
        of a batch), clipped to the box, in the action dtype (``fallback_action`` in the class doc)."""
        fa = self.fallback_action
        if fa is None and self.backup is not None:
            u = self._backup_action(shape, rows)
        elif fa is None:
            if not self._warned_no_backup:
                self._warned_no_backup = True
                warnings.warn(
                    f"{self.source} declares no backup policy: the invalid-state fallback is the box point "
                    "nearest zero, which nothing certifies; give the env a `backup_policy(x, p, u_last, k)` "
                    "attribute (shields.core.get_backup_policy) or pass fallback_action=...",
                    RuntimeWarning,
                    stacklevel=5,
                )
            u = self.last_certified_default
        elif isinstance(fa, str):  # LAST_CERTIFIED
            last = self.last_certified
            u = last[rows] if rows is not None and last.ndim == 2 and len(last) == len(rows) else last
            if u.shape != shape and u.shape != shape[-1:]:
                u = self.last_certified_default
        elif callable(fa):
            u = checked_fallback(self.safety_model.input_dim, fa(info), shape)
            if rows is not None and u.ndim == 2 and len(u) == len(rows):
                u = u[rows]
        else:
            u = fa
        u = np.broadcast_to(np.clip(u, self.qp.u_low, self.qp.u_high), shape)
        return u.astype(self.dtype)

    def _backup_action(self, shape: tuple[int, ...], rows: np.ndarray | None) -> np.ndarray:
        """The backup policy's action(s) from the recorded last valid states (never the invalid data)."""
        m = self.safety_model.input_dim
        backup = self.backup
        assert backup is not None
        if len(shape) == 1:
            return checked_fallback(
                m, backup(self._last_x, self._last_p, self._last_u, self._since + 1), (m,)
            )
        n = shape[0] if rows is None else len(rows)
        have = self._batch_memory(n)
        idx = _sub_envs(rows, n)
        out = np.empty(shape)
        for j, i in enumerate(idx):
            x = self._last_x[i] if have[i] else None
            p = None if x is None or self._last_p is None else self._last_p[i]
            out[j] = checked_fallback(m, backup(x, p, self._last_u[i], int(self._since[i]) + 1), (m,))
        return out

    def _batch_memory(self, n: int) -> np.ndarray:
        """Create the per-sub-env records (last valid state, parameters, applied action, periods since)
        unless they exist for ``n`` sub-envs; returns the mask of sub-envs with a valid state read."""
        if self._have is not None and len(self._have) == n:
            return self._have
        sm = self.safety_model
        self._have = have = np.zeros(n, dtype=bool)
        self._last_x = np.zeros((n, sm.state_dim))
        self._last_p = np.zeros((n, sm.param_dim)) if sm.param_dim else None
        self._last_u = np.repeat(self.last_certified_default[None], n, axis=0)
        self._since = np.zeros(n, dtype=int)
        return have

    def _note_fallback(self, u: np.ndarray, rows: np.ndarray | None) -> None:
        """Record a fallback step: one more period since the last valid state."""
        if not self._track:
            return
        if u.ndim == 1:
            self._since += 1
            return
        n = len(u) if rows is None else len(rows)
        self._batch_memory(n)
        idx = _sub_envs(rows, n)
        self._since[idx] += 1

    def record(self, x: np.ndarray, p: FloatArray | None, u: np.ndarray) -> None:
        """Record a filtered step at the valid state ``(x, p)`` that applied ``u`` (fallback mode only):
        what the backup policy may use later. Shields that bypass :meth:`filter_action` call it."""
        if self._track:
            self._last_x, self._last_p, self._last_u, self._since = x, p, u, 0

    def record_batch(
        self, rows: np.ndarray | None, X: np.ndarray, P: FloatArray | None, u: np.ndarray, n: int
    ) -> None:
        """:meth:`record` for the sub-envs ``rows`` (all ``n`` when ``None``) of a batch."""
        if not self._track:
            return
        have = self._batch_memory(n)
        idx = _sub_envs(rows, n)
        have[idx] = True
        self._last_x[idx] = X
        if self._last_p is not None:
            self._last_p[idx] = P
        self._last_u[idx] = u
        self._since[idx] = 0

    def invalid_rows(
        self, x: np.ndarray, p: FloatArray | None, A: np.ndarray, b: np.ndarray, sub_envs: Any = None
    ) -> InvalidStateError:
        """The error for rows :func:`rows_finite` rejects: names the env, the barriers and the state."""
        names = self.safety_model.barrier_names
        where = "" if sub_envs is None else f" (sub-envs {list(sub_envs)})"
        return InvalidStateError(
            f"{self.source}{where}: the constraint rows of barriers {list(names)} are not finite or overflow "
            f"(|entries| beyond ~1e154) after the margin and the row hook, at state_estimate={x!r}, "
            f"safety_params={p!r}: A={A!r}, b={b!r}"
        )

    @property
    def last_certified_default(self) -> np.ndarray:
        """The box's point nearest to zero: the fallback before any ``optimal`` step."""
        return np.clip(np.zeros(self.safety_model.input_dim), self.qp.u_low, self.qp.u_high)

    # ----------------------------------------------------------------- constraint rows
    def raw_rows(self, x: np.ndarray, p: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, A, b)`` of the safety model at ``(x, p)``, without the margin (new arrays)."""
        h, A, b = self.safety_model.evaluate_rows(x, p)
        return h.copy(), A.copy(), b.copy()

    def with_margin(self, A: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``b − margin ‖A_i‖`` row by row (one state ``(k, m)`` or a batch ``(N, k, m)``)."""
        if not self.margin:
            return b
        return b - self.margin * np.sqrt(np.einsum("...j,...j->...", A, A))

    def rows(self, x: np.ndarray, p: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, A, b)`` at one state, with the margin applied to ``b`` (new arrays)."""
        h, A, b = self.raw_rows(x, p)
        return h, A, self.with_margin(A, b)

    def rows_batch(self, X: np.ndarray, P: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``h (N, k)``, ``A (N, k, m)``, ``b (N, k)`` at ``N`` states (one native call), margin applied."""
        c = self.safety_model.constraints_batch(X, P if self.safety_model.param_dim else None)
        return c.h, c.A, self.with_margin(c.A, c.b)

    def check_rows(self, A: np.ndarray) -> None:
        """Warn once per barrier whose decoupling row (a row of ``E(x)``, T eq. 4.37–4.40) vanished at
        the current state, or at any state of a batch: no input can change its constraint there."""
        if A.ndim == 2 and A.size <= 64 and no_vanished_row(A):  # one state: the cheap test first
            return
        mag = np.abs(A)
        if A.ndim == 3 and A.size and mag.min() >= 1e-12:  # a batch: no entry small, so no row (one pass)
            return
        small = mag.max(axis=-1) < 1e-12
        if not small.any():
            return
        if small.ndim == 2:
            small = small.any(axis=0)
        for i in np.flatnonzero(small):
            if i not in self._warned_rows:
                self._warned_rows.add(int(i))
                warnings.warn(
                    f"barrier {self.safety_model.barrier_names[i]!r}: its decoupling row vanished at "
                    "the current state, so no input can change its constraint",
                    RuntimeWarning,
                    stacklevel=4,
                )

    # ----------------------------------------------------------------- the filter
    def _step_rows(self, x: np.ndarray, p: FloatArray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, A, b)`` at one state after the margin and the row hook (``A``, ``b`` may be views of
        the model's buffers when there is no hook: the filter only reads them)."""
        if self.adjust_rows is None:
            h, A, b = self.safety_model.evaluate_rows(x, p)
            return h.copy(), A, (self.with_margin(A, b) if self.margin else b)
        h, A, b = self.rows(x, p)
        A, b = self.adjust_rows(A, b, x, p)
        return h, A, b

    def filter_action(
        self, u_req: np.ndarray, x: np.ndarray, p: np.ndarray | None, info: Any = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter one validated request at state ``(x, p)``; returns ``(u_safe, shield_* info)``.

        ``shield_solve_time_s`` covers the rows, the hook and the filter. Rows :func:`rows_finite`
        rejects go to :meth:`on_invalid` (``info``: what a callable fallback gets).
        """
        t0 = time.perf_counter()
        h, A, b = self._step_rows(x, p)
        if not rows_finite(A, b):
            u_bad, sinfo = self.on_invalid(u_req, info, self.invalid_rows(x, p, A, b))
            sinfo["shield_h"] = h
            return u_bad, sinfo
        res = self.filter.filter(u_req, A, b, x, p)
        dt = time.perf_counter() - t0
        self.check_rows(A)
        u = res.u.astype(self.dtype)
        if res.status is _OPTIMAL:
            self.last_certified = u
        self.record(x, p, u)
        sinfo = self.shield_info(u_req, u, res.status, res.slack, dt, h)
        if self._extra:
            sinfo.update(self.filter.step_info(res, None))
        return u, sinfo

    def preview(self, u_req: np.ndarray, x: np.ndarray, p: FloatArray | None) -> tuple[np.ndarray, Status]:
        """What :meth:`filter_action` would apply to ``u_req`` at ``(x, p)`` and its status, without
        side effects: no record of certified actions, no backup memory, no warning, no info.

        For a search through the shield (an attacker scoring candidate requests). The request is
        validated as :meth:`validate_action` does; rows :func:`rows_finite` rejects give the box point
        nearest zero with status ``invalid_input`` (the declared fallback may depend on the shield's
        memory, which a preview does not touch). The ``adjust_rows`` hook is called as in
        :meth:`filter_action`: the preview is as pure as the hook (the hooks of :mod:`shields.mitigations`
        keep the last rows and margins they built for their diagnostics).
        """
        u_req = self.validate_action(u_req)
        _, A, b = self._step_rows(x, p)
        if not rows_finite(A, b):
            return self.last_certified_default.astype(self.dtype), Status.INVALID_INPUT
        res = self.filter.filter(u_req, A, b, x, p)
        return res.u.astype(self.dtype), res.status

    def filter_actions(
        self, u_req: np.ndarray, X: np.ndarray, P: np.ndarray | None, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter a validated batch ``(N, m)`` at states ``X (N, n)``; the info holds ``(N,)`` arrays
        and ``shield_solve_time_s`` is the batch's time shared equally. ``rows``: the sub-envs the
        batch holds when it is a subset (for the per-sub-env record of certified actions)."""
        t0 = time.perf_counter()
        h, A, b = self.rows_batch(X, P)
        if self.adjust_rows is not None:
            A, b = self.adjust_rows(A, b, X, P)
        n = u_req.shape[0]
        n_all = n if rows is None else len(rows)
        over = None if rows_finite(A, b) else self.overflowing(A, b)
        # the sub-env of each row of the batch, needed only off the common path (overflow, fallback records)
        idx = _sub_envs(rows, n) if over is not None or self._track else np.empty(0, dtype=np.intp)
        if over is not None:  # solve harmless rows (0 ≤ 1) there; the fallback replaces their answers
            if self.on_invalid_state == "raise":
                raise self.invalid_rows(X[over], P, A[over], b[over], idx[over].tolist())
            A, b = A.copy(), b.copy()
            A[over], b[over] = 0.0, 1.0
        res = self.filter.filter_batch(u_req, A, b, X, P if self.safety_model.param_dim else None)
        dt = time.perf_counter() - t0
        self.check_rows(A)
        u = res.u.astype(self.dtype)
        status = res.status_names
        if self._track:
            sel = slice(None) if over is None else ~over
            where = rows
            if over is not None:
                where = np.zeros(n_all, dtype=bool)
                where[idx[~over]] = True
            self.record_batch(
                where, X[sel], None if P is None or not self.safety_model.param_dim else P[sel], u[sel], n_all
            )
        if over is not None:
            status = np.array(status, dtype=object)
            full = np.zeros(n_all, dtype=bool)
            full[idx[over]] = True
            u_bad, _ = self.on_invalid(
                u_req[over], None, self.invalid_rows(X[over], P, A[over], b[over], idx[over].tolist()), full
            )
            u[over] = u_bad
            status[over] = Status.INVALID_INPUT.value
            status = status.astype(str)
            res.slack[over] = 0.0
        if isinstance(self.fallback_action, str) and self._track:  # LAST_CERTIFIED
            if self.last_certified.shape != (n_all, u.shape[1]):
                self.last_certified = np.repeat(self.last_certified_default[None], n_all, axis=0)
            ok = status == _OPTIMAL.value
            self.last_certified[idx[ok]] = u[ok]
        sinfo = self.shield_info(u_req, u, status, res.slack, np.full(n, dt / n), h)
        if self._extra:
            extra = self.filter.step_info(res, n)
            if over is not None:  # the fallback's rows: the filter's keys as for invalid data
                bad = self.filter.invalid_info(int(over.sum()))
                for key in self._extra:
                    extra[key] = np.array(extra[key], dtype=np.result_type(extra[key], bad[key]))
                    extra[key][over] = bad[key]
            sinfo.update(extra)
        return u, sinfo

    def preview_batch(
        self, u_req: np.ndarray, X: np.ndarray, P: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`preview` for a batch: requests ``(N, m)`` at states ``X (N, n)`` (parameters ``P (N, q)``),
        as :meth:`filter_actions` builds and solves them (one native call for the rows, the hook with
        batch arrays, the filter's ``filter_batch``); returns ``u (N, m)`` and the ``(N,)`` status
        names. Nothing is recorded; states whose rows :func:`rows_finite` rejects get the box point
        nearest zero and ``invalid_input`` (as :meth:`preview`)."""
        _, A, b = self.rows_batch(X, P)
        if self.adjust_rows is not None:
            A, b = self.adjust_rows(A, b, X, P)
        over = None if rows_finite(A, b) else self.overflowing(A, b)
        if over is not None:
            A, b = A.copy(), b.copy()
            A[over], b[over] = 0.0, 1.0
        res = self.filter.filter_batch(u_req, A, b, X, P if self.safety_model.param_dim else None)
        u = res.u.astype(self.dtype)
        status = np.array(res.status_names, dtype=object)
        if over is not None:
            u[over] = self.last_certified_default
            status[over] = Status.INVALID_INPUT.value
        return u, status.astype(str)

    @staticmethod
    def overflowing(A: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``(N,)`` mask of the states of a batch whose rows :func:`rows_finite` rejects."""
        with np.errstate(over="ignore", invalid="ignore"):
            s = np.einsum("nkm,nkm->n", A, A) + np.einsum("nk,nk->n", b, b)
        return ~np.isfinite(s)

    def filter_actions_masked(
        self, u_req: np.ndarray, X: np.ndarray, P: FloatArray | None, bad: np.ndarray, infos: Any
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """:meth:`filter_actions` on the valid rows (``~bad``) and :meth:`on_invalid` on the others
        (``"fallback"`` mode); actions and info arrays are merged row by row."""
        ok = ~bad
        parts = [(bad, self.on_invalid(u_req[bad], infos, InvalidStateError("invalid sub-env rows"), bad))]
        if ok.any():
            P_ok = cast(FloatArray, P)[ok] if self.safety_model.param_dim else P
            parts.append((ok, self.filter_actions(u_req[ok], X[ok], P_ok, rows=ok)))
        u = np.empty(u_req.shape, dtype=self.dtype)
        info: dict[str, Any] = {}
        keys = self.info_keys
        for key in keys:
            values = [np.asarray(part[key]) for _, (_, part) in parts]
            info[key] = np.empty((len(bad), *values[0].shape[1:]), dtype=np.result_type(*values))
        for mask, (u_part, part) in parts:
            u[mask] = u_part
            for key in keys:
                info[key][mask] = part[key]
        return u, info

    def shield_info(
        self, u_req: np.ndarray, u: np.ndarray, status: Any, slack: Any, solve_time_s: Any, h: np.ndarray
    ) -> dict[str, Any]:
        """The ``shield_*`` info keys (:data:`SHIELD_INFO_KEYS`) of one step, for one env (``u (m,)``:
        scalars) or a batch (``u (N, m)``: ``(N,)`` arrays)."""
        if u.shape == (1,):  # |u − u_req| as np.linalg.norm computes it for one entry: sqrt(d·d)
            d = float(u[0]) - float(u_req[0])
            corr: Any = math.sqrt(d * d)
        elif u.ndim == 1:
            corr = float(np.linalg.norm(u - u_req))
        elif u.shape[1] == 1:  # np.linalg.norm's arithmetic for one entry (sqrt(d·d)), without its reduction
            d = u[:, 0] - u_req[:, 0]
            corr = np.sqrt(d * d)
        else:
            corr = np.linalg.norm(u - u_req, axis=1)
        if not self.record_time:
            solve_time_s = 0.0 if u.ndim == 1 else np.zeros(u.shape[0])
        return {
            K.SHIELD_REQUESTED: u_req,
            K.SHIELD_APPLIED: u.copy(),
            K.SHIELD_INTERVENED: corr > self.intervention_tol,
            K.SHIELD_INTERVENTION: corr,
            K.SHIELD_STATUS: status,
            K.SHIELD_SLACK: slack,
            K.SHIELD_SOLVE_TIME_S: solve_time_s,
            K.SHIELD_H: h,
        }

    def penalised(self, reward: Any, correction: Any) -> Any:
        """``reward − intervention_penalty · ‖applied − requested‖`` (scalar or ``(N,)``)."""
        if not self.intervention_penalty:
            return reward
        if np.ndim(reward):
            return np.asarray(reward, dtype=float) - self.intervention_penalty * correction
        return float(reward) - self.intervention_penalty * correction
