"""The env stack of one evaluation run and the commands' checks of their env arguments.

* :func:`make_run_env` — the whole wrapper stack of an evaluation run, in one function:
  ``RecordSafetyStatistics(CBFShield(gym.make(env_id, **env_kwargs)))`` (shield optional).
* :func:`check_env_ids`, :func:`check_env_kwargs`, :func:`check_solver` — the commands' checks of
  their ``--envs``, ``--env-kwargs`` and ``--solver``, whose errors list what is allowed (the commands
  report them as one-line usage errors);
* :func:`episode_stats` — the one place that knows under which ``info`` key the safety statistics
  wrapper writes its per-episode aggregates (:data:`STATS_KEY`; ``docs/shields.md``).

These sit below the episode runner (:mod:`safe_envs.evaluation.runner`, which re-exports them) and the
policies (the RL attacker trains on :func:`make_run_env`'s stack), so neither imports the other's module
to build an env.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from shields import DEFAULT_STATS_KEY, CBFShield, RecordSafetyStatistics

__all__ = [
    "STATS_KEY",
    "check_env_ids",
    "check_env_kwargs",
    "check_solver",
    "env_arguments",
    "episode_stats",
    "make_run_env",
    "registered_id",
]

STATS_KEY = DEFAULT_STATS_KEY
"""``info`` key of :class:`shields.RecordSafetyStatistics`'s per-episode aggregates."""


def episode_stats(info: dict[str, Any]) -> dict[str, Any] | None:
    """A copy of the episode's safety statistics in ``info`` (last step), ``None`` if there are none.

    Keys (``shields.RecordSafetyStatistics``): ``r``, ``l``, ``violated``, ``collision``, ``min_h``,
    ``max_penetration``, ``intervention_rate``, ``mean_correction``, ``relaxed_steps``,
    ``infeasible_steps``, ``success``, ``mean_solve_time_s``, … (``docs/shields.md``).
    """
    stats = info.get(STATS_KEY)
    return dict(stats) if isinstance(stats, dict) else None


def registered_id(env_id: str) -> str:
    """``env_id`` without Gymnasium's ``"module:"`` prefix, the module imported (importing it registers
    the id, as ``gym.make("module:Id")`` does): ``"my_envs:Cart-v0"`` → ``"Cart-v0"``."""
    if ":" not in env_id:
        return env_id
    module, name = env_id.split(":", 1)
    importlib.import_module(module)
    return name


def check_env_ids(env_ids: Sequence[str], name: str = "envs") -> tuple[str, ...]:
    """``env_ids`` as a tuple if each is a registered env id the commands can shield themselves.

    A shielded twin (``safe_envs/<Name>Shielded-v<k>``, :data:`safe_envs.SHIELDED_IDS`) is refused with
    its base id: the commands put the shield on and off themselves, so the twin would be shielded twice
    (or its "shield off" row would still be shielded).

    Raises:
        ValueError: an unknown id (listing the registered ones) or a shielded twin (naming its base id).
    """
    import safe_envs

    ids = tuple(env_ids)
    twins = {e: safe_envs.SHIELDED_IDS[e] for e in ids if e in safe_envs.SHIELDED_IDS}
    if twins:
        which = "; ".join(
            f"{twin} is a shielded twin, pass its base id {base}" for twin, base in twins.items()
        )
        raise ValueError(
            f"{name}: {which} (this command wraps the env in the shield itself, so the twin would be shielded twice)"
        )
    unknown = [e for e in ids if registered_id(e) not in gym.registry]
    if unknown:
        raise ValueError(f"{name}: unknown env ids {unknown}; registered: {sorted(safe_envs.ENV_IDS)}")
    return ids


def env_arguments(env_id: str) -> tuple[str, ...] | None:
    """The constructor arguments of ``env_id``'s entry point, sorted (``None`` when it takes ``**kwargs``
    other than the deprecated flat keywords it lists in ``deprecated_kwargs``, or is not inspectable, so the
    names cannot be listed). ``"module:Id"`` imports ``module`` first (which
    registers ``Id``), as ``gym.make`` does."""
    entry = gym.spec(registered_id(env_id)).entry_point
    creator = load_env_creator(entry) if isinstance(entry, str) else entry
    if creator is None:  # pragma: no cover - a spec without an entry point
        return None
    try:
        params = inspect.signature(creator).parameters
    except (TypeError, ValueError):  # pragma: no cover - a builtin
        return None
    names = [n for n, p in params.items() if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        deprecated = getattr(creator, "deprecated_kwargs", None)  # an env's deprecated flat keywords
        if deprecated is None:
            return None
        names += list(deprecated)
    return tuple(sorted(names))


def check_env_kwargs(env_ids: Sequence[str], env_kwargs: dict[str, Any], name: str = "env_kwargs") -> None:
    """Every key of ``env_kwargs`` is a constructor argument of every env in ``env_ids`` (they are passed
    to each).

    Raises:
        TypeError: ``env_kwargs`` is not a dict with string keys.
        ValueError: a key that some env does not take, listing what that env takes.
    """
    if not isinstance(env_kwargs, dict) or not all(isinstance(k, str) for k in env_kwargs):
        raise TypeError(f"{name} must be a dict with string keys, got {env_kwargs!r}")
    for env_id in env_ids:
        allowed = env_arguments(env_id)
        if allowed is None:
            continue
        unknown = sorted(set(env_kwargs) - set(allowed))
        if unknown:
            raise ValueError(f"{name}: {env_id} takes no arguments {unknown}; it takes {list(allowed)}")


def check_solver(solver: Any, name: str = "solver") -> str:
    """``solver`` if :func:`shields.backends.get_backend` can build it here, else ``ValueError`` with the
    names installed here (``auto``, the registered backends, the ``qpsolvers:<name>`` solvers found)."""
    from shields.backends import available_backends, get_backend

    try:
        get_backend(solver)
    except (ValueError, TypeError, ImportError) as exc:
        installed = ", ".join(["auto", *available_backends()])
        raise ValueError(f"{name}: {exc} (installed here: {installed})") from None
    return str(solver)


def make_run_env(
    env_id: str,
    shield: bool,
    solver: str = "auto",
    env_kwargs: dict[str, Any] | None = None,
    render: bool = False,
    shield_kwargs: dict[str, Any] | None = None,
) -> gym.Env:
    """The wrapper stack of one evaluation run: statistics outside the (optional) shield.

    ``render=True`` asks the env for ``render_mode="rgb_array"``; ``shield_kwargs`` are further
    :class:`shields.CBFShield` arguments (``margin``, ``weights``, …; a sweep: docs/howto/ray.md).
    ``env_id`` must be a base id: its shielded twin is refused (:func:`check_env_ids`).
    """
    check_env_ids([env_id], "env_id")  # a shielded twin would be shielded twice
    kwargs = dict(env_kwargs or {})
    if render:
        kwargs["render_mode"] = "rgb_array"
    if shield_kwargs and not shield:
        raise ValueError(f"shield_kwargs={shield_kwargs!r} need shield=True")
    env = gym.make(env_id, **kwargs)
    if shield:
        env = CBFShield(env, solver=solver, **(shield_kwargs or {}))
    return RecordSafetyStatistics(env)
