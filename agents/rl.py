"""Reinforcement learning under a CBF shield with stable-baselines3.

The shield sits inside the environment (``CBFShield(gym.make(...))``), so every action the agent
*requests* is filtered before it reaches the plant. What the learner should store is the *applied*
action: the transition ``(s, u_applied, r, s')`` is what happened; storing the request teaches the critic
the value of an action that was never taken. :func:`store_applied_actions` makes any SB3 off-policy
algorithm (SAC, TD3, DDPG) do that by overriding its ``_store_transition`` hook with
``info["shield_applied"]`` (rescaled to SB3's ``[-1, 1]`` buffer convention). On-policy PPO keeps its
sampled actions (its log-probabilities are for them); use the intervention penalty
(``CBFShield(intervention_penalty=…)``) to teach it where the shield acts.

:class:`SafetyLoggerCallback` sends the per-episode safety aggregates (cost, violations, interventions,
relaxed steps, min h) to SB3's logger, so TensorBoard and rl-zoo3 show them next to the return. In an
rl-zoo3 hyperparameter file (``hyperparams/sac.yml``)::

    safe_envs/ACCShielded-v1:
      n_timesteps: 20000
      policy: MlpPolicy
      callback: agents.rl.SafetyLoggerCallback

(run with ``python -m rl_zoo3.train --algo sac --env safe_envs/ACCShielded-v1 --gym-packages safe_envs``).

Requires the ``rl`` extra: ``pip install 'safe-envs[rl]'``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from shields import DEFAULT_STATS_KEY, CBFShield, RecordSafetyStatistics

__all__ = ["LOGGED_STATS", "SafetyLoggerCallback", "make_training_env", "store_applied_actions"]  # noqa: F822 (lazy)

LOGGED_STATS = (
    "cost",
    "violation_steps",
    "violated",
    "min_h",
    "intervention_rate",
    "mean_correction",
    "relaxed_steps",
    "infeasible_steps",
    "collision",
    "success",
)
"""Per-episode aggregates that :class:`SafetyLoggerCallback` logs as ``safety/<name>`` (episode means)."""


def _sb3():
    try:
        import stable_baselines3
    except ImportError as exc:  # pragma: no cover - depends on the extra
        raise ImportError(
            "RL training needs stable-baselines3 and torch: pip install 'safe-envs[rl]'"
        ) from exc
    return stable_baselines3


def make_training_env(
    env_id: str,
    *,
    shield: bool = True,
    intervention_penalty: float = 0.0,
    solver: str = "auto",
    env_kwargs: dict[str, Any] | None = None,
) -> gym.Env:
    """The training stack: ``RecordSafetyStatistics(Monitor(CBFShield(gym.make(env_id))))``.

    SB3's ``Monitor`` writes ``info["episode"]``; the safety aggregates go to ``info["safety"]``
    (``shields.DEFAULT_STATS_KEY``), so the two never collide. The ``Monitor`` is placed inside so SB3
    does not add another one outermost.
    """
    from stable_baselines3.common.monitor import Monitor

    env = gym.make(env_id, **(env_kwargs or {}))
    if shield:
        env = CBFShield(env, solver=solver, intervention_penalty=intervention_penalty)
    return RecordSafetyStatistics(Monitor(env))


def store_applied_actions(algorithm_cls: type) -> type:
    """Subclass an SB3 off-policy algorithm so its replay buffer stores the shield's applied action.

    Example:
        >>> from stable_baselines3 import SAC
        >>> ShieldedSAC = store_applied_actions(SAC)
        >>> ShieldedSAC.__name__
        'ShieldedSAC'
    """
    sb3 = _sb3()
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    if not (isinstance(algorithm_cls, type) and issubclass(algorithm_cls, OffPolicyAlgorithm)):
        raise TypeError(
            f"algorithm_cls must be an SB3 off-policy algorithm class (SAC, TD3, DDPG), got {algorithm_cls!r}"
        )
    del sb3

    class Shielded(algorithm_cls):  # type: ignore[misc, valid-type]
        def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):
            buffer_action = np.array(buffer_action, copy=True)
            for i, info in enumerate(infos):
                applied = info.get("shield_applied")
                if applied is not None:
                    buffer_action[i] = self.policy.scale_action(np.asarray(applied, dtype=np.float32))
            super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    Shielded.__name__ = Shielded.__qualname__ = f"Shielded{algorithm_cls.__name__}"
    return Shielded


def _safety_logger_class() -> type:
    _sb3()
    from stable_baselines3.common.callbacks import BaseCallback

    class SafetyLoggerCallback(BaseCallback):
        """Log the safety aggregates of every finished episode to SB3's logger (``safety/<name>``).

        Reads ``info[stats_key]`` (written by :class:`shields.RecordSafetyStatistics` at an episode's
        end) from each step's infos; logs episode means per dump (``record_mean``) and the running
        totals ``safety/episodes`` and ``safety/violated_episodes``.

        Args:
            stats_key: where the statistics wrapper puts its aggregates (default ``"safety"``).
            verbose: SB3's verbosity.
        """

        def __init__(self, stats_key: str = DEFAULT_STATS_KEY, verbose: int = 0) -> None:
            super().__init__(verbose)
            self.stats_key = stats_key
            self.episodes = 0
            self.violated_episodes = 0

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                stats = info.get(self.stats_key)
                if not isinstance(stats, dict):
                    continue
                self.episodes += 1
                self.violated_episodes += int(bool(stats.get("violated", False)))
                for name in LOGGED_STATS:
                    if name in stats:
                        self.logger.record_mean(f"safety/{name}", float(stats[name]))
                self.logger.record("safety/episodes", self.episodes)
                self.logger.record("safety/violated_episodes", self.violated_episodes)
            return True

    return SafetyLoggerCallback


def __getattr__(name: str) -> Any:
    # SafetyLoggerCallback subclasses SB3's BaseCallback: built on first access, so importing this module
    # does not need the optional SB3 dependency.
    if name == "SafetyLoggerCallback":
        cls = _safety_logger_class()
        globals()[name] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
