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

    safe_envs/ACCShielded-v2:
      n_timesteps: 20000
      policy: MlpPolicy
      callback: agents.rl.SafetyLoggerCallback

(run with ``python -m rl_zoo3.train --algo sac --env safe_envs/ACCShielded-v2 --gym-packages safe_envs``).

For scripts (``scripts/train.py``, ``scripts/bench_rl.py``; ``docs/rl_benchmark.md``):
:func:`make_agent` builds an SB3 agent sized to a run, :func:`learn_recording` trains it and keeps every
training episode's safety statistics and every step's shield intervention (:class:`TrainingLog`),
:func:`evaluate_agent` runs the deterministic policy (:class:`AgentPolicy`) on seeded episodes with or
without the shield.

Requires the ``rl`` extra: ``pip install 'safe-envs[rl]'``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.typing import ArrayLike
from shields import DEFAULT_STATS_KEY, CBFShield, RecordSafetyStatistics

__all__ = [  # noqa: F822 (SafetyLoggerCallback is built lazily)
    "ALGOS",
    "LOGGED_STATS",
    "AgentPolicy",
    "SafetyLoggerCallback",
    "TrainingLog",
    "evaluate_agent",
    "learn_recording",
    "make_agent",
    "make_training_env",
    "store_applied_actions",
    "training_env_kwargs",
]

ALGOS = ("sac", "td3", "ppo")
"""The SB3 algorithms :func:`make_agent` builds (``td3``/``sac`` off-policy, ``ppo`` on-policy)."""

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


def import_sb3():
    """The ``stable_baselines3`` module, or an ``ImportError`` naming the ``rl`` extra to install."""
    try:
        import stable_baselines3
    except ImportError as exc:  # pragma: no cover - depends on the extra
        raise ImportError(
            "RL training needs stable-baselines3 and torch: pip install 'safe-envs[rl]'"
        ) from exc
    return stable_baselines3


_sb3 = import_sb3  # this module's calls


def training_env_kwargs(env_id: str, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """``env_kwargs`` for training: with ``nominal_info=False`` added when ``env_id``'s constructor takes
    it and the caller did not set it, so the env does not run its nominal controller on every step for
    an agent that never reads ``info["nominal_action"]`` (the tractor-trailer's LTV-MPC is ~80 % of its
    step; :attr:`safe_envs.core.SafeEnv.nominal_info`). Pass ``nominal_info=True`` to keep it."""
    from safe_envs.evaluation.runner import env_arguments

    kwargs = dict(env_kwargs or {})
    names = env_arguments(env_id)
    if "nominal_info" not in kwargs and names is not None and "nominal_info" in names:
        kwargs["nominal_info"] = False
    return kwargs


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
    does not add another one outermost. The env is built without the nominal controller in its info
    (:func:`training_env_kwargs`) unless ``env_kwargs`` sets ``nominal_info``.
    """
    from stable_baselines3.common.monitor import Monitor

    env = gym.make(env_id, **training_env_kwargs(env_id, env_kwargs))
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

    class Shielded(algorithm_cls):
        def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):
            buffer_action = np.array(buffer_action, copy=True)
            for i, info in enumerate(infos):
                applied = info.get("shield_applied")
                if applied is not None:
                    buffer_action[i] = self.policy.scale_action(np.asarray(applied, dtype=np.float32))
            super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    Shielded.__name__ = Shielded.__qualname__ = f"Shielded{algorithm_cls.__name__}"
    return Shielded


def make_agent(
    algo: str,
    env: gym.Env,
    *,
    steps: int,
    seed: int,
    shield: bool,
    torch_threads: int = 1,
    **kwargs: Any,
) -> Any:
    """An SB3 ``MlpPolicy`` agent of ``algo`` (:data:`ALGOS`) on ``env``, for a run of ``steps`` steps.

    Under the shield an off-policy algorithm stores the applied action (:func:`store_applied_actions`).
    Defaults sized to the run: off-policy ``learning_starts = min(1000, max(steps // 10, 10))``; PPO
    ``n_steps = min(2048, max(steps // 4, 64))``, ``batch_size = min(64, n_steps)``. ``kwargs`` go to
    the algorithm's constructor and override these (``policy_kwargs``, ``train_freq``, …).
    ``torch_threads > 0`` sets ``torch.set_num_threads`` (tiny MLPs ran faster on one thread than on two
    on the 2-core development machine; no command here times it); 0 keeps torch's default.
    """
    sb3 = _sb3()
    import torch

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    if torch_threads > 0:
        torch.set_num_threads(torch_threads)
    cls = {"sac": sb3.SAC, "td3": sb3.TD3, "ppo": sb3.PPO}[algo]
    if algo != "ppo" and shield:
        cls = store_applied_actions(cls)
    defaults: dict[str, Any] = {"seed": seed, "verbose": 0}
    if algo != "ppo":
        defaults["learning_starts"] = min(1000, max(steps // 10, 10))
    else:
        defaults["n_steps"] = min(2048, max(steps // 4, 64))
        defaults["batch_size"] = min(64, defaults["n_steps"])
    return cls("MlpPolicy", env, **{**defaults, **kwargs})


@dataclass
class TrainingLog:
    """What :func:`learn_recording` saw during training.

    Attributes:
        episodes: one dict per finished training episode: the safety statistics
            (``shields.RecordSafetyStatistics``: ``r``, ``l``, ``violated``, ``violation_steps``, …)
            and ``step``, the agent's env-step count at the episode's end.
        steps: env steps taken.
        shielded_steps: steps whose info carried the shield's keys.
        intervened_steps: steps on which the shield changed the action (``info["shield_intervened"]``).
        wall_s: wall time of ``learn`` (s).
    """

    episodes: list[dict[str, Any]] = field(default_factory=list)
    steps: int = 0
    shielded_steps: int = 0
    intervened_steps: int = 0
    wall_s: float = 0.0

    @property
    def intervention_rate(self) -> float:
        """Fraction of all training steps on which the shield changed the action (0 without a shield)."""
        return self.intervened_steps / self.steps if self.steps else float("nan")

    def totals(self) -> dict[str, Any]:
        """``episodes``, ``violation_episodes`` and ``violation_steps`` of the finished episodes."""
        return {
            "episodes": len(self.episodes),
            "violation_episodes": int(sum(bool(e["violated"]) for e in self.episodes)),
            "violation_steps": int(sum(int(e["violation_steps"]) for e in self.episodes)),
        }


def learn_recording(model: Any, steps: int, stats_key: str = DEFAULT_STATS_KEY) -> TrainingLog:
    """``model.learn(steps)`` while recording every finished episode's safety statistics
    (``info[stats_key]``) and every step's shield intervention; returns the :class:`TrainingLog`."""
    import time

    from stable_baselines3.common.callbacks import BaseCallback

    log = TrainingLog()

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                log.steps += 1
                if "shield_intervened" in info:
                    log.shielded_steps += 1
                    log.intervened_steps += int(bool(info["shield_intervened"]))
                stats = info.get(stats_key)
                if isinstance(stats, dict):
                    log.episodes.append({**stats, "step": int(self.num_timesteps)})
            return True

    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, callback=Record(), progress_bar=False)
    log.wall_s = time.perf_counter() - t0
    return log


class AgentPolicy:
    """An SB3 model as a :class:`safe_envs.evaluation.policies.Policy` (deterministic actions)."""

    name = "agent"

    def __init__(self, model: Any) -> None:
        self.model = model

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset (deterministic)."""

    def __call__(self, observation: ArrayLike, info: dict[str, Any]) -> np.ndarray:
        return self.model.predict(observation, deterministic=True)[0]


def evaluate_agent(
    model: Any,
    env_id: str,
    seeds: Sequence[int],
    *,
    shield: bool,
    solver: str = "auto",
    env_kwargs: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """The deterministic policy of ``model`` on one episode per seed, with or without the shield: one
    row of safety statistics per episode (``r`` is the env's own return: no intervention penalty)."""
    from safe_envs.evaluation.runner import make_run_env, run_episode

    env = make_run_env(env_id, shield, solver, env_kwargs)
    try:
        rows = []
        for seed in seeds:
            stats = run_episode(env, AgentPolicy(model), seed).stats
            if stats is None:  # pragma: no cover - make_run_env always records
                raise RuntimeError(f"no episode statistics from {env_id} (seed {seed})")
            rows.append({"seed": int(seed), **stats})
    finally:
        env.close()
    return rows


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
