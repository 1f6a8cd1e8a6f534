"""The stale-state guard: a shield refuses to filter at a state the env has already left.

A shield filters the next action at the ``state_estimate`` of the last ``info`` *it* saw. If the env is
reset or stepped without it — typically through ``env.unwrapped.step(u)`` or a reference to an inner
wrapper kept by the caller — that info describes a state the plant has left, and the certificate of the
QP is about the wrong state (a one-step-stale state can already be on the boundary's far side).

The guard reads a **step counter** the env exposes: ``env.unwrapped.step_index``, an ``int`` that grows by
one at every ``reset()`` and ``step()`` (for a natively batched vector env, an ``(N,)`` integer array,
one counter per sub-env). Every :class:`~safe_envs.core.env.SafeEnv` and
:class:`~safe_envs.core.vector.BatchedSafeEnv` has it. The shield records the counter right after each
``reset``/``step`` it forwards, and before it filters it compares: a different value means the env moved
behind its back, and the shield raises :class:`StaleStateError` (``on_invalid_state="raise"``) or takes
the declared invalid-data path (``"fallback"``: status ``invalid_input``, never ``optimal``).

What the guard cannot see: an env without ``step_index`` (a user's own env not built on the template),
and an ``AsyncVectorEnv`` (its sub-envs live in other processes); there it is off and the shield trusts
its last info, as before. It reads one attribute per sub-env and step (``SyncVectorEnv``: one per
sub-env), nothing else.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from shields.inputs import InvalidStateError

__all__ = ["StaleStateError", "StepCounter", "VectorStepCounter"]


class StaleStateError(InvalidStateError):
    """The env was reset or stepped since the shield last saw its info: the state estimate the shield
    holds is stale. A :class:`~shields.inputs.InvalidStateError`, so ``on_invalid_state="fallback"``
    handles it as any other invalid data."""


def _counter(obj: Any) -> Any:
    return getattr(obj, "step_index", None)


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


class StepCounter:
    """The guard of a single-env shield: ``env.unwrapped.step_index`` when it is an int, else off.

    ``seen()`` records the counter after a ``reset``/``step`` the shield forwarded; ``check(source)``
    raises :class:`StaleStateError` if it changed since.
    """

    __slots__ = ("base", "last")

    def __init__(self, env: gym.Env) -> None:
        base = env.unwrapped
        #: the env whose counter is read; ``None``: the env has no counter and the guard is off
        self.base: Any = base if _is_int(_counter(base)) else None
        self.last: Any = None

    @property
    def active(self) -> bool:
        """Whether the env exposes a step counter (the guard can see it step)."""
        return self.base is not None

    def seen(self) -> None:
        if self.base is not None:
            self.last = self.base.step_index

    def check(self, source: str) -> None:
        base = self.base
        if base is not None and base.step_index != self.last:
            raise StaleStateError(
                f"{source} was reset or stepped {base.step_index - (self.last or 0)} time(s) without the "
                "shield (e.g. through env.unwrapped): the state estimate of the shield's last info is stale "
                "and cannot be filtered; step and reset through the shield only"
            )


class VectorStepCounter:
    """The guard of a vector shield: one counter per sub-env, read from a natively batched env's
    ``step_index`` array or from each ``SyncVectorEnv`` sub-env's; off for anything else."""

    __slots__ = ("bases", "batched", "last")

    def __init__(self, env: gym.vector.VectorEnv, n: int) -> None:
        base = env.unwrapped
        self.batched: Any = None
        self.bases: list[Any] | None = None
        value = _counter(base)
        if isinstance(value, np.ndarray) and value.shape == (n,) and value.dtype.kind in "iu":
            self.batched = base
        elif isinstance(base, gym.vector.SyncVectorEnv):
            subs = [e.unwrapped for e in base.envs]
            if len(subs) == n and all(_is_int(_counter(e)) for e in subs):
                self.bases = subs
        self.last: np.ndarray | None = None

    @property
    def active(self) -> bool:
        """Whether the sub-envs expose step counters."""
        return self.batched is not None or self.bases is not None

    def current(self) -> np.ndarray | None:
        if self.batched is not None:
            return np.asarray(self.batched.step_index)
        if self.bases is not None:
            return np.array([e.step_index for e in self.bases])
        return None

    def seen(self) -> None:
        self.last = self.current()

    def stale(self) -> np.ndarray | None:
        """The ``(N,)`` mask of the sub-envs stepped or reset without the shield, or ``None`` if none was."""
        now = self.current()
        if now is None or self.last is None:
            return None
        moved = now != self.last
        return moved if moved.any() else None

    @staticmethod
    def error(source: str, stale: np.ndarray) -> StaleStateError:
        return StaleStateError(
            f"{source}: sub-envs {np.flatnonzero(stale).tolist()} were reset or stepped without the shield "
            "(e.g. through env.unwrapped): the state estimates of the shield's last infos are stale and "
            "cannot be filtered; step and reset through the shield only"
        )
