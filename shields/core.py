"""The one CBF-QP shield core behind every wrapper (single env, vector env, mitigated).

:class:`ShieldCore` knows nothing of Gymnasium's step API: it owns the safety model, the input box
(action space ∩ model bounds), the :class:`~shields.qp.QPFilter`, the robustness margin, the
intervention tolerance and penalty, and it turns a requested action and a state estimate into a safe
action and the ``shield_*`` info keys. The wrappers of :mod:`shields.wrappers` only read the state from
``info`` and call it. One filter step (rows of T eq. 4.37–4.40, the CBF-QP of T eq. 3.44 / 4.38)::

    validate u_req ─► rows (h, A, b) at (x, p), margin on b ─► adjust_rows hook ─► QP ─► shield_* info

The same stages exist for a batch of ``N`` states (:meth:`ShieldCore.filter_actions`), built by one
native call and solved by :func:`shields.batch.solve_batch`.

Example:
    >>> import gymnasium as gym, numpy as np, safe_envs
    >>> from shields.core import ShieldCore
    >>> env = gym.make("safe_envs/ACC-v1")
    >>> core = ShieldCore(env.unwrapped.safety_model, env.action_space)
    >>> _, info = env.reset(seed=0)
    >>> u, sinfo = core.filter_action(np.ones(1), info["state_estimate"], info["safety_params"])
    >>> sinfo["shield_status"], u.dtype
    ('optimal', dtype('float32'))
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from shields.backends import Status
from shields.batch import solve_batch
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
from shields.qp import QPFilter
from shields.safety_model import SafetyModel

__all__ = [
    "INVALID_STATE_MODES",
    "SHIELD_INFO_KEYS",
    "InvalidStateError",
    "RowHook",
    "ShieldCore",
    "check_kwargs",
    "get_safety_model",
    "nonnegative",
]

_OPTIMAL = Status.OPTIMAL

#: The keys :meth:`ShieldCore.shield_info` adds to ``info`` (scalars for one env, ``(N,)`` arrays for N).
SHIELD_INFO_KEYS = (
    "shield_requested",
    "shield_applied",
    "shield_intervened",
    "shield_intervention",
    "shield_status",
    "shield_slack",
    "shield_solve_time_s",
    "shield_h",
)

#: ``adjust_rows(A, b, x, p) -> (A, b)``: the rows to enforce, given those built at ``(x, p)``.
RowHook = Callable[[np.ndarray, np.ndarray, np.ndarray, Any], tuple[np.ndarray, np.ndarray]]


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


def nonnegative(name: str, value: Any) -> float:
    """``value`` as a float; ``ValueError`` naming ``name`` unless it is a finite number ``>= 0``."""
    try:
        v = float(value) if not isinstance(value, str | bytes | bool) else math.nan
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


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
        solver: QP backend name (``"auto"``, ``"native"``, ``"daqp"``, …; the registry of
            :mod:`shields.backends`).
        solver_options: options for that backend (validated by it; unknown keys raise), e.g.
            ``{"max_iter": 1000}`` for proxsuite.
        weights: ``W`` of ``‖u − u_req‖²_W`` (vector or matrix, action units); ``None``: the safety
            model's ``input_weights`` if it suggests some, else identity.
        slack_penalty: weight of the slack when the QP must be relaxed.
        margin: robustness margin subtracted from every barrier row's ``b`` times ``‖A_i‖``, in action
            units: a worst-case robust CBF for a matched residual of that norm.
        intervention_tol: ``shield_intervened`` is ``‖applied − requested‖ > intervention_tol``.
        intervention_penalty: reward penalty per unit of ``‖applied − requested‖`` (used by the
            wrappers).
        record_time: report the wall time in ``shield_solve_time_s``; ``False`` reports 0.0, which
            makes the info deterministic.
        on_invalid_state: what to do when the ``state_estimate`` or ``safety_params`` read from
            ``info`` are missing, non-finite, not real or of the wrong shape (:mod:`shields.inputs`):
            ``"raise"`` (default) an :class:`InvalidStateError` naming the key, the env and the
            value; ``"fallback"`` apply ``fallback_action`` with status ``invalid_input`` (warned
            once, counted in the episode statistics). Valid data is filtered the same in both modes.
        fallback_action: the declared fallback of ``on_invalid_state="fallback"``: an action
            ``(m,)``, or a callable ``(last_info) -> action`` (for a batch: ``(infos) -> (N, m)``
            or ``(m,)``); ``None`` (default): the last action the shield applied with status
            ``optimal`` (per sub-env for a batch), and before the first one the box's point nearest
            to zero. It is clipped to the box. It is *not* certified at the invalid state (nothing
            can be): declare the model's braking / backup action where one exists.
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
        *,
        solver: str = "auto",
        solver_options: dict[str, Any] | None = None,
        weights: Any = None,
        slack_penalty: float = 1e6,
        margin: float = 0.0,
        intervention_tol: float = 1e-6,
        intervention_penalty: float = 0.0,
        record_time: bool = True,
        on_invalid_state: str = "raise",
        fallback_action: Any = None,
        adjust_rows: RowHook | None = None,
        space_name: str = "the env's action space",
        source: str = "the env",
    ) -> None:
        if not isinstance(safety_model, SafetyModel):
            raise TypeError(f"safety_model must be a shields.SafetyModel, got {type(safety_model).__name__}")
        space = _check_box(action_space, safety_model, space_name)
        self.safety_model = safety_model
        lo, hi = _bounds(space, safety_model)
        if weights is None:
            weights = safety_model.input_weights
        self.qp = QPFilter(
            lo,
            hi,
            weights=weights,
            solver=solver,
            slack_penalty=slack_penalty,
            solver_options=solver_options,
            priorities=safety_model.priorities,
        )
        self.margin = nonnegative("margin", margin)
        self.intervention_tol = nonnegative("intervention_tol", intervention_tol)
        self.intervention_penalty = nonnegative("intervention_penalty", intervention_penalty)
        self.record_time = bool(record_time)
        self.adjust_rows = adjust_rows
        self.dtype = space.dtype
        if on_invalid_state not in INVALID_STATE_MODES:
            raise ValueError(
                f"on_invalid_state must be one of {INVALID_STATE_MODES}, got {on_invalid_state!r}"
            )
        self.on_invalid_state = on_invalid_state
        if fallback_action is not None and not callable(fallback_action):
            fallback_action = checked_fallback(
                self.safety_model.input_dim, fallback_action, (safety_model.input_dim,)
            )
        self.fallback_action = fallback_action
        self.source = source
        #: the last action applied with status ``optimal``: ``(m,)`` (single) or ``(N, m)`` (batch)
        self.last_certified: np.ndarray = np.clip(np.zeros(safety_model.input_dim), lo, hi)
        self._warned_invalid = False
        self._warned_rows: set[int] = set()

    # ----------------------------------------------------------------- inputs
    def validate_action(self, action: Any) -> np.ndarray:
        """The request as a float array of shape ``(m,)``; ``TypeError`` for a non-numeric or
        non-real dtype (:func:`shields.inputs.check_action_dtype`), ``ValueError`` for NaN/inf or a wrong shape."""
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

    def validate_actions(self, actions: Any, n: int) -> np.ndarray:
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
        nb = self.safety_model.n_barriers
        if u.ndim == 1:
            return u, self.shield_info(u_req, u, Status.INVALID_INPUT, 0.0, 0.0, np.full(nb, np.nan))
        k = u.shape[0]
        status = np.full(k, Status.INVALID_INPUT.value)
        return u, self.shield_info(u_req, u, status, np.zeros(k), np.zeros(k), np.full((k, nb), np.nan))

    def fallback(self, shape: tuple[int, ...], info: Any, rows: np.ndarray | None = None) -> np.ndarray:
        """The declared fallback action of ``shape`` (``(m,)``, or ``(k, m)`` for the sub-envs ``rows``
        of a batch), clipped to the box, in the action dtype."""
        fa = self.fallback_action
        if fa is None:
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
        small = np.abs(A).max(axis=-1) < 1e-12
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
    def filter_action(
        self, u_req: np.ndarray, x: np.ndarray, p: np.ndarray | None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter one validated request at state ``(x, p)``; returns ``(u_safe, shield_* info)``.

        ``shield_solve_time_s`` covers the rows, the hook and the QP.
        """
        t0 = time.perf_counter()
        if self.adjust_rows is None:  # the rows go to the QP as they are: A, b may be the buffer's views
            h, A, b = self.safety_model.evaluate_rows(x, p)
            h, b = h.copy(), (self.with_margin(A, b) if self.margin else b)
        else:
            h, A, b = self.rows(x, p)
            A, b = self.adjust_rows(A, b, x, p)
        res = self.qp.solve(u_req, A, b)
        dt = time.perf_counter() - t0
        self.check_rows(A)
        u = res.u.astype(self.dtype)
        if res.status is _OPTIMAL:
            self.last_certified = u
        return u, self.shield_info(u_req, u, res.status, res.slack, dt, h)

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
        res = solve_batch(self.qp, u_req, A, b)
        dt = time.perf_counter() - t0
        self.check_rows(A)
        u = res.u.astype(self.dtype)
        n = u_req.shape[0]
        status = res.status_names
        if self.fallback_action is None and self.on_invalid_state == "fallback":
            n_all = n if rows is None else len(rows)
            if self.last_certified.shape != (n_all, u.shape[1]):
                self.last_certified = np.repeat(self.last_certified_default[None], n_all, axis=0)
            idx = np.arange(n_all) if rows is None else np.flatnonzero(rows)
            ok = status == _OPTIMAL.value
            self.last_certified[idx[ok]] = u[ok]
        return u, self.shield_info(u_req, u, status, res.slack, np.full(n, dt / n), h)

    def filter_actions_masked(
        self, u_req: np.ndarray, X: np.ndarray, P: Any, bad: np.ndarray, infos: Any
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """:meth:`filter_actions` on the valid rows (``~bad``) and :meth:`on_invalid` on the others
        (``"fallback"`` mode); actions and info arrays are merged row by row."""
        ok = ~bad
        parts = [(bad, self.on_invalid(u_req[bad], infos, InvalidStateError("invalid sub-env rows"), bad))]
        if ok.any():
            P_ok = P[ok] if self.safety_model.param_dim else P
            parts.append((ok, self.filter_actions(u_req[ok], X[ok], P_ok, rows=ok)))
        u = np.empty(u_req.shape, dtype=self.dtype)
        info: dict[str, Any] = {}
        for key in SHIELD_INFO_KEYS:
            values = [np.asarray(part[key]) for _, (_, part) in parts]
            info[key] = np.empty((len(bad), *values[0].shape[1:]), dtype=np.result_type(*values))
        for mask, (u_part, part) in parts:
            u[mask] = u_part
            for key in SHIELD_INFO_KEYS:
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
        else:
            corr = np.linalg.norm(u - u_req, axis=1)
        if not self.record_time:
            solve_time_s = 0.0 if u.ndim == 1 else np.zeros(u.shape[0])
        return {
            "shield_requested": u_req,
            "shield_applied": u.copy(),
            "shield_intervened": corr > self.intervention_tol,
            "shield_intervention": corr,
            "shield_status": status,
            "shield_slack": slack,
            "shield_solve_time_s": solve_time_s,
            "shield_h": h,
        }

    def penalised(self, reward: Any, correction: Any) -> Any:
        """``reward − intervention_penalty · ‖applied − requested‖`` (scalar or ``(N,)``)."""
        if not self.intervention_penalty:
            return reward
        if np.ndim(reward):
            return np.asarray(reward, dtype=float) - self.intervention_penalty * correction
        return float(reward) - self.intervention_penalty * correction
