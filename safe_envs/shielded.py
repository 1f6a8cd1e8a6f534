"""Shielded twins of every environment, reachable from an id alone.

For every id ``safe_envs/<Name>-v<k>`` the registry also holds ``safe_envs/<Name>Shielded-v<k>``:
the same environment wrapped as ``RecordSafetyStatistics(CBFShield(env))``, so a tool that only takes an
env id (CleanRL's ``--env-id``, rl-zoo3's ``--env``, SB3's ``make_vec_env``) trains and evaluates under
the shield with no code. Shield options travel as one ``shield=`` dict and statistics options as
``stats=``; every other keyword goes to the environment::

    >>> import gymnasium as gym, safe_envs
    >>> env = gym.make("safe_envs/ACCShielded-v2", shield={"solver": "daqp"}, duration_s=2.0)
    >>> type(env.unwrapped).__name__, env.spec.id
    ('ACCEnv', 'safe_envs/ACCShielded-v2')
    >>> again = gym.make(env.spec)  # the spec rebuilds the same shielded stack

The per-episode safety aggregates are in ``info["safety"]``; Gymnasium's ``RecordEpisodeStatistics``
and SB3's ``Monitor`` keep ``info["episode"]``.

Where the base id has a natively batched env (a ``vector_entry_point``; all but ``ACCHighway-v0``), so
does its twin (:func:`make_shielded_vector`): ``gym.make_vec("safe_envs/ACCShielded-v2", 8)`` is the
batched env under ``VectorRecordSafetyStatistics(VectorCBFShield(...))``, taking the same ``shield=`` and
``stats=`` dicts, with one batched shield solve per step; its observations, rewards, flags and infos
equal those of the ``SyncVectorEnv`` of single twins (``vectorization_mode="sync"``) in both autoreset
modes (tests/safe_envs/test_shielded.py).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from safe_envs.registration import shielded_id
from shields import CBFShield, RecordSafetyStatistics, VectorCBFShield, VectorRecordSafetyStatistics

__all__ = ["make_shielded", "make_shielded_vector", "shielded_id"]


def _check_dicts(shield: Any, stats: Any) -> None:
    for name, value in (("shield", shield), ("stats", stats)):
        if value is not None and not isinstance(value, dict):
            raise TypeError(f"{name} must be a dict of keyword arguments, got {value!r}")


def make_shielded(
    *,
    base_entry_point: str,
    base_vector_entry_point: str | None = None,
    shield: dict[str, Any] | None = None,
    stats: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> gym.Env:
    """Entry point of the shielded twins: the base env under ``CBFShield(**shield)`` and statistics.

    Args:
        base_entry_point: ``"module:Class"`` of the environment (set by the registration).
        base_vector_entry_point: the batched env's ``"module:Class"``, for :func:`make_shielded_vector`
            (the registration puts it in the spec's kwargs, which both entry points receive); unused.
        shield: keyword arguments of :class:`shields.CBFShield` (``solver``, ``margin``, …).
        stats: keyword arguments of :class:`shields.RecordSafetyStatistics` (``stats_key``).
        **env_kwargs: the environment's own constructor arguments.
    """
    _check_dicts(shield, stats)
    env = load_env_creator(base_entry_point)(**env_kwargs)
    if not isinstance(env, gym.Env):
        raise TypeError(f"{base_entry_point} made {type(env).__name__}, not a gymnasium.Env")
    return RecordSafetyStatistics(CBFShield(env, **(shield or {})), **(stats or {}))


def make_shielded_vector(
    num_envs: int,
    *,
    base_vector_entry_point: str,
    base_entry_point: str | None = None,
    shield: dict[str, Any] | None = None,
    stats: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> gym.vector.VectorEnv:
    """Vector entry point of the shielded twins: the natively batched env of ``num_envs`` sub-envs under
    ``VectorRecordSafetyStatistics(VectorCBFShield(**shield), **stats)`` (Gymnasium 1.x).

    ``gym.make_vec(twin, n)`` calls it (the default ``vectorization_mode`` when a ``vector_entry_point``
    is registered, or ``"vector_entry_point"``); ``autoreset_mode=`` and the env arguments go to the
    batched env, ``vector_kwargs`` are Gymnasium's to refuse in this mode. ``vectorization_mode="sync"``
    or ``"async"`` instead gives single twins (:func:`make_shielded`) in a Gymnasium vector env.

    Args:
        num_envs: number of sub-envs (set by ``gym.make_vec``).
        base_vector_entry_point: ``"module:Class"`` of the batched env (set by the registration).
        base_entry_point: the single env's ``"module:Class"``, for :func:`make_shielded`; unused.
        shield: keyword arguments of :class:`shields.VectorCBFShield` (``solver``, ``margin``, …).
        stats: keyword arguments of :class:`shields.VectorRecordSafetyStatistics` (``stats_key``).
        **env_kwargs: the batched env's constructor arguments (the single env's, plus ``autoreset_mode``).
    """
    _check_dicts(shield, stats)
    venv = load_env_creator(base_vector_entry_point)(num_envs=num_envs, **env_kwargs)
    if not isinstance(venv, gym.vector.VectorEnv):
        raise TypeError(
            f"{base_vector_entry_point} made {type(venv).__name__}, not a gymnasium.vector.VectorEnv"
        )
    return VectorRecordSafetyStatistics(VectorCBFShield(venv, **(shield or {})), **(stats or {}))
