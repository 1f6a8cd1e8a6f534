"""The options of a CBF-QP shield, in one place: :class:`ShieldOptions`.

:class:`~shields.core.ShieldCore`, :class:`~shields.wrappers.CBFShield`,
:class:`~shields.wrappers.VectorCBFShield`, :class:`~shields.wrappers.MitigatedCBFShield` and the
learning shields of :mod:`shields.learning` take ``options=ShieldOptions(...)``; they still accept the
same names as flat keywords (``CBFShield(env, margin=0.1)``), which replace the fields of ``options``
(:meth:`ShieldOptions.merged`); any other keyword raises ``TypeError`` naming it and the allowed ones.
The defaults, the checks (errors name the argument, the value and what is allowed) and the
documentation of each option live here only.

Example:
    >>> import gymnasium as gym, safe_envs
    >>> from shields import CBFShield, ShieldOptions
    >>> opts = ShieldOptions(margin=0.1, record_time=False)
    >>> env = CBFShield(gym.make("safe_envs/ACC-v2"), options=opts)
    >>> env.margin, env.record_time
    (0.1, False)
    >>> ShieldOptions(on_invalid_state="ignore")
    Traceback (most recent call last):
    ...
    ValueError: on_invalid_state must be one of ('raise', 'fallback'), got 'ignore'
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from shields.inputs import INVALID_STATE_MODES

__all__ = ["LAST_CERTIFIED", "ShieldOptions", "nonnegative", "take_options"]

_T = TypeVar("_T")

#: ``fallback_action=LAST_CERTIFIED``: re-apply the last action applied with status ``optimal``.
LAST_CERTIFIED = "last_certified"


def nonnegative(name: str, value: Any) -> float:
    """``value`` as a float; ``ValueError`` naming ``name`` unless it is a finite number ``>= 0``."""
    try:
        v = float(value) if not isinstance(value, str | bytes | bool) else math.nan
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


@dataclass(frozen=True, eq=False)
class ShieldOptions:
    """The options of one CBF-QP shield (T eq. 3.44 / 4.38: ``min ‖u − u_req‖²_W s.t. A u ≤ b``, box).

    Frozen and checked at construction; :func:`dataclasses.replace` (or :meth:`merged`) makes a changed
    copy. Checks that need the safety model (the shape of ``weights`` and of an action
    ``fallback_action``) are made by the shield that uses the options.

    Attributes:
        solver: the QP solver: a backend name (``"auto"``, default: ``"native"`` with a C compiler, else
            ``"daqp"``; ``"daqp"``, ``"quadprog"``, ``"proxsuite"``, ``"qpsolvers:<name>"``, …, the
            registry of :mod:`shields.backends`) or a configured :class:`~shields.backends.QPBackend`.
        solver_options: options of that backend (validated by it; unknown keys raise), e.g.
            ``{"max_iter": 1000}`` for proxsuite; ``None``: its defaults.
        weights: ``W`` of ``‖u − u_req‖²_W``, a vector ``(m,)`` or a matrix ``(m, m)`` (action units);
            ``None``: the safety model's ``input_weights`` if it suggests some, else identity.
        slack_penalty: weight ``ρ`` of ``‖s‖²`` when the QP must be relaxed (finite, ``> 0``).
        margin: robustness margin subtracted from every barrier row's ``b`` times ``‖A_i‖``, in action
            units (``>= 0``): a worst-case robust CBF for a matched residual of that norm.
        intervention_tol: ``shield_intervened`` is ``‖applied − requested‖ > intervention_tol`` (``>= 0``).
        intervention_penalty: subtracted from the reward times ``‖applied − requested‖`` (``>= 0``).
        record_time: put the wall time in ``shield_solve_time_s``; ``False`` writes 0.0, which makes the
            info deterministic (Gymnasium's ``check_env`` compares infos of equal-seed steps).
        on_invalid_state: what to do when the ``state_estimate`` or ``safety_params`` read from ``info``
            are missing, non-finite, not real or of the wrong shape (:mod:`shields.inputs`): ``"raise"``
            (default) an :class:`~shields.inputs.InvalidStateError` naming the key, the env and the
            value; ``"fallback"`` apply ``fallback_action`` with status ``invalid_input`` (warned once,
            counted in the episode statistics). Valid data is filtered the same in both modes. Rows that
            cannot be solved (:func:`~shields.core.rows_finite`: NaN, inf or beyond ≈ 1e154 after the
            margin and the ``adjust_rows`` hook) take the same path (per sub-env for a batch).
        fallback_action: what ``on_invalid_state="fallback"`` applies: an action ``(m,)`` (``(N, m)``
            for a batch); a callable ``(last_info) -> action`` (for a batch: ``(infos) -> (N, m)`` or
            ``(m,)``); ``"last_certified"`` (:data:`LAST_CERTIFIED`): the last action applied with
            status ``optimal`` (per sub-env for a batch; the box point nearest zero before the first) —
            *not* safe in general (an action certified at one state re-applied for many periods); or
            ``None`` (default): the env's declared backup policy (:func:`~shields.core.get_backup_policy`).
            Without a backup the default is the box's point nearest zero, with a one-time
            ``RuntimeWarning`` naming how to declare one; it is applied rather than ``"fallback"``
            refused because refusing would turn a recoverable sensor dropout into an exception in envs
            that worked before, while the warning says that nothing certifies it. Every fallback is
            clipped to the box and none is certified at the invalid state (nothing can be).
    """

    solver: Any = "auto"
    solver_options: Mapping[str, Any] | None = None
    weights: Any = None
    slack_penalty: float = 1e6
    margin: float = 0.0
    intervention_tol: float = 1e-6
    intervention_penalty: float = 0.0
    record_time: bool = True
    on_invalid_state: str = "raise"
    fallback_action: Any = field(default=None)

    def __post_init__(self) -> None:
        from shields.backends.base import QPBackend

        if not isinstance(self.solver, str | QPBackend):
            raise TypeError(
                f"solver must be a backend name (str) or a shields.backends.QPBackend, got {self.solver!r}"
            )
        if self.solver_options is not None:
            if not isinstance(self.solver_options, Mapping):
                raise TypeError(
                    f"solver_options must be a dict or None, got {type(self.solver_options).__name__}"
                )
            object.__setattr__(self, "solver_options", dict(self.solver_options))
        sp = self.slack_penalty
        if isinstance(sp, bool) or not isinstance(sp, int | float | np.integer | np.floating):
            raise TypeError(f"slack_penalty must be a number, got {sp!r}")
        if not (math.isfinite(float(sp)) and float(sp) > 0):
            raise ValueError(f"slack_penalty must be a finite number > 0, got {sp!r}")
        object.__setattr__(self, "slack_penalty", float(sp))
        for name in ("margin", "intervention_tol", "intervention_penalty"):
            object.__setattr__(self, name, nonnegative(name, getattr(self, name)))
        if not isinstance(self.record_time, bool | np.bool_):
            raise TypeError(f"record_time must be True or False, got {self.record_time!r}")
        object.__setattr__(self, "record_time", bool(self.record_time))
        if self.on_invalid_state not in INVALID_STATE_MODES:
            raise ValueError(
                f"on_invalid_state must be one of {INVALID_STATE_MODES}, got {self.on_invalid_state!r}"
            )
        fb = self.fallback_action
        if isinstance(fb, str) and fb != LAST_CERTIFIED:
            raise ValueError(
                f"fallback_action must be an action, a callable, {LAST_CERTIFIED!r} or None, got {fb!r}"
            )

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The option names, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    def merged(self, owner: str, flat: Mapping[str, Any]) -> ShieldOptions:
        """A copy with the flat keywords ``flat`` replacing fields; ``TypeError`` naming ``owner``, the
        unknown keys and the allowed names if ``flat`` holds any other key."""
        unknown = sorted(set(flat) - set(self.names()))
        if unknown:
            raise TypeError(
                f"{owner} got unknown keyword arguments: {unknown}; the shield options are "
                f"{list(self.names())} (shields.ShieldOptions)"
            )
        return dataclasses.replace(self, **flat) if flat else self

    @classmethod
    def resolve(cls, owner: str, options: ShieldOptions | None, flat: Mapping[str, Any]) -> ShieldOptions:
        """``options`` (default :class:`ShieldOptions()`) with the flat keywords ``flat`` merged in
        (:meth:`merged`); ``TypeError`` naming ``owner`` unless ``options`` is a ``ShieldOptions``."""
        if options is None:
            options = cls()
        elif not isinstance(options, ShieldOptions):
            raise TypeError(f"{owner}: options must be a shields.ShieldOptions, got {type(options).__name__}")
        return options.merged(owner, flat)

    def changed(self) -> dict[str, Any]:
        """The fields that differ from the defaults (by identity or ``==``), e.g. to record them."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value, default = getattr(self, f.name), f.default
            if value is default:
                continue
            if isinstance(value, np.ndarray) or isinstance(default, np.ndarray):
                out[f.name] = value
                continue
            try:
                same = bool(value == default)
            except Exception:
                same = False
            if not same:
                out[f.name] = value
        return out

    def as_dict(self) -> dict[str, Any]:
        """Every field by name (shallow: the values themselves)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def take_options(cls: type[_T], owner: str, given: _T | None, flat: dict[str, Any]) -> _T:
    """The options object of dataclass ``cls`` a shield was given (``given``, default ``cls()``) with the
    flat keywords among ``flat`` that name its fields popped from ``flat`` and merged in (so a shield
    can take one options object per concern and still the flat keywords: what is left in ``flat`` goes
    to the next concern). ``TypeError`` naming ``owner`` unless ``given`` is a ``cls`` or ``None``."""
    if given is None:
        given = cls()
    elif not isinstance(given, cls):
        raise TypeError(f"{owner}: expected a {cls.__name__} or None, got {type(given).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    mine = {k: flat.pop(k) for k in list(flat) if k in names}
    return dataclasses.replace(given, **mine) if mine else given  # type: ignore[type-var]
