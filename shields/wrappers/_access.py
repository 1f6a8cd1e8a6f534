"""What the single and vector shield wrappers share: building their :class:`~shields.core.ShieldCore`
from the constructor arguments (recorded once for ``env.spec``) and read-only views of it."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from shields.core import BackupPolicy, RowHook, ShieldCore
from shields.qp import QPFilter
from shields.safety_model import SafetyModel


def env_name(env: Any) -> str:
    """How errors name an env: its registered id, else its class name."""
    spec = getattr(env, "spec", None)
    return spec.id if spec is not None and getattr(spec, "id", None) else type(env.unwrapped).__name__


def check_action_path(env: gym.Env, shield: str) -> None:
    """``ValueError`` if the actions a shield on ``env`` hands down are transformed before they reach
    ``env.unwrapped``: an ``ActionWrapper`` (other than another shield) in between, or an action space
    that differs from the base env's. The safety model's rows are in the base env's units (its inputs),
    so a shield above a transformation would filter in the wrong units."""
    base = env.unwrapped
    layer: Any = env
    while layer is not base:
        if isinstance(layer, gym.ActionWrapper) and not isinstance(layer, ShieldAccess):  # another shield
            raise ValueError(
                f"{shield}: {type(layer).__name__} sits between the shield and {env_name(env)} and "
                "transforms the actions, but the safety model's constraints are in the base env's action "
                f"units; put the shield directly on the env ({shield}(env)) and transform outside it "
                f"(e.g. {type(layer).__name__}({shield}(env), ...))"
            )
        layer = getattr(layer, "env", base)
    if not _same_box(env.action_space, base.action_space):
        raise ValueError(
            f"{shield}: the action space the shield sees ({env.action_space}) differs from that of "
            f"{env_name(env)} ({base.action_space}): a wrapper in between transforms the actions; put the "
            "shield directly on the env and transform outside it"
        )


def _same_box(a: gym.Space, b: gym.Space) -> bool:
    if isinstance(a, spaces.Box) and isinstance(b, spaces.Box):
        return a.shape == b.shape and bool(np.array_equal(a.low, b.low) and np.array_equal(a.high, b.high))
    return a == b


class ShieldAccess(gym.utils.RecordConstructorArgs):
    """Mixin: ``_build_core`` records the shield arguments and composes the core; properties read it."""

    core: ShieldCore

    def _build_core(
        self,
        safety_model: SafetyModel,
        action_space: gym.Space,
        adjust_rows: RowHook | None,
        space_name: str,
        source: str,
        backup: BackupPolicy | None = None,
        **options: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, **options)
        self.core = ShieldCore(
            safety_model,
            action_space,
            backup=backup,
            adjust_rows=adjust_rows,
            space_name=space_name,
            source=source,
            **options,
        )

    @property
    def on_invalid_state(self) -> str:
        """``"raise"`` or ``"fallback"``: what the shield does with an invalid state estimate."""
        return self.core.on_invalid_state

    @property
    def safety_model(self) -> SafetyModel:
        """The safety model the shield enforces."""
        return self.core.safety_model

    @property
    def filter(self) -> QPFilter:
        """The QP (box = action space ∩ model bounds, weights, solver)."""
        return self.core.qp

    @property
    def margin(self) -> float:
        """The robustness margin on ``b``, action units."""
        return self.core.margin

    @property
    def intervention_tol(self) -> float:
        """``shield_intervened`` is ``‖applied − requested‖ >`` this."""
        return self.core.intervention_tol

    @property
    def intervention_penalty(self) -> float:
        """Reward penalty per unit of ``‖applied − requested‖``."""
        return self.core.intervention_penalty

    @property
    def record_time(self) -> bool:
        """Whether ``shield_solve_time_s`` holds the wall time (else 0.0)."""
        return self.core.record_time


def shield_record_time(env: Any, record_time: bool | None) -> bool:
    """The statistics wrappers' ``record_time``: the value given, else (``None``) that of the first
    shield below ``env`` (its public ``record_time``), else ``True``. A shield built with
    ``record_time=False`` then gives wall-time-free, deterministic episode statistics too."""
    if record_time is not None:
        if not isinstance(record_time, bool | np.bool_):
            raise TypeError(f"record_time must be True, False or None, got {record_time!r}")
        return bool(record_time)
    layer: Any = env
    while layer is not None:
        if isinstance(layer, ShieldAccess):
            return layer.record_time
        layer = getattr(layer, "env", None)
    return True
