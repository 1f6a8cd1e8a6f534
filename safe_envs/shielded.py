"""Shielded twins of every environment, reachable from an id alone.

For every id ``safe_envs/<Name>-v<k>`` the registry also holds ``safe_envs/<Name>Shielded-v<k>``:
the same environment wrapped as ``RecordSafetyStatistics(CBFShield(env))``, so a tool that only takes an
env id (CleanRL's ``--env-id``, rl-zoo3's ``--env``, SB3's ``make_vec_env``) trains and evaluates under
the shield with no code. Shield options travel as one ``shield=`` dict and statistics options as
``stats=``; every other keyword goes to the environment::

    >>> import gymnasium as gym, safe_envs
    >>> env = gym.make("safe_envs/ACCShielded-v1", shield={"solver": "daqp"}, duration_s=2.0)
    >>> type(env.unwrapped).__name__, env.spec.id
    ('ACCEnv', 'safe_envs/ACCShielded-v1')
    >>> again = gym.make(env.spec)  # the spec rebuilds the same shielded stack

The per-episode safety aggregates are in ``info["safety"]``; Gymnasium's ``RecordEpisodeStatistics``
and SB3's ``Monitor`` keep ``info["episode"]``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from safe_envs.registration import shielded_id
from shields import CBFShield, RecordSafetyStatistics

__all__ = ["make_shielded", "shielded_id"]


def make_shielded(
    *,
    base_entry_point: str,
    shield: dict[str, Any] | None = None,
    stats: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> gym.Env:
    """Entry point of the shielded twins: the base env under ``CBFShield(**shield)`` and statistics.

    Args:
        base_entry_point: ``"module:Class"`` of the environment (set by the registration).
        shield: keyword arguments of :class:`shields.CBFShield` (``solver``, ``margin``, …).
        stats: keyword arguments of :class:`shields.RecordSafetyStatistics` (``stats_key``).
        **env_kwargs: the environment's own constructor arguments.
    """
    for name, value in (("shield", shield), ("stats", stats)):
        if value is not None and not isinstance(value, dict):
            raise TypeError(f"{name} must be a dict of keyword arguments, got {value!r}")
    env = load_env_creator(base_entry_point)(**env_kwargs)
    if not isinstance(env, gym.Env):
        raise TypeError(f"{base_entry_point} made {type(env).__name__}, not a gymnasium.Env")
    return RecordSafetyStatistics(CBFShield(env, **(shield or {})), **(stats or {}))
