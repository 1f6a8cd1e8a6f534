"""Train an SB3 agent under the CBF shield and evaluate it (``docs/shields.md``).

Example::

    python -m scripts.train --env safe_envs/ACC-v1 --algo sac --steps 20000 --out results/train_acc

The wrapper stack is ``RecordSafetyStatistics(CBFShield(gym.make(env)))`` (``--no-shield`` drops the
shield); off-policy algorithms store the applied action (:func:`agents.rl.store_applied_actions`).
Prints the training episodes' violation and intervention rates and a final evaluation of the learned
policy with the shield on and off.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import safe_envs  # noqa: F401
from agents.rl import make_training_env, store_applied_actions
from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.runner import episode_stats, run_episode

ALGOS = ("sac", "td3", "ppo")


@dataclass(frozen=True)
class TrainConfig:
    """Training settings."""

    env: str = option("safe_envs/ACC-v1", "env id")
    algo: str = option("sac", "SB3 algorithm", choices=ALGOS)
    steps: int = option(20_000, "training steps")
    seed: int = option(0, "seed of the agent and the env")
    shield: bool = option(True, "train under the CBF shield")
    intervention_penalty: float = option(0.0, "reward penalty per unit of shield correction")
    eval_episodes: int = option(5, "evaluation episodes (seeds 10000…) with the shield on and off")
    # tiny MLPs: 1 thread measured 0.66 ms vs 4.4 ms (2 threads) per 256x256 layer here
    torch_threads: int = option(1, "torch threads (0: torch's default)")
    env_kwargs: dict[str, Any] = field(
        default_factory=dict, metadata={"help": "JSON dict of constructor arguments"}
    )
    out: str | None = option(None, "directory for the model and result.json")

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")


class AgentPolicy:
    """An SB3 model as a :class:`safe_envs.evaluation.policies.Policy` (deterministic actions)."""

    name = "agent"

    def __init__(self, model) -> None:
        self.model = model

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset (deterministic)."""

    def __call__(self, observation, info: dict) -> np.ndarray:
        return self.model.predict(observation, deterministic=True)[0]


def build_agent(cfg: TrainConfig, env):
    import stable_baselines3 as sb3
    import torch

    if cfg.torch_threads > 0:
        torch.set_num_threads(cfg.torch_threads)
    cls = {"sac": sb3.SAC, "td3": sb3.TD3, "ppo": sb3.PPO}[cfg.algo]
    if cfg.algo != "ppo" and cfg.shield:
        cls = store_applied_actions(cls)
    kwargs: dict[str, Any] = {"seed": cfg.seed, "verbose": 0}
    if cfg.algo != "ppo":
        kwargs["learning_starts"] = min(1000, max(cfg.steps // 10, 10))
    else:
        kwargs["n_steps"] = min(2048, max(cfg.steps // 4, 64))
        kwargs["batch_size"] = min(64, kwargs["n_steps"])
    return cls("MlpPolicy", env, **kwargs)


def evaluate_policy_safety(model, cfg: TrainConfig, shield: bool) -> dict[str, float]:
    """Mean violation rate, intervention rate, return and success rate of the deterministic policy."""
    env = make_training_env(cfg.env, shield=shield, env_kwargs=cfg.env_kwargs)
    eps = [run_episode(env, AgentPolicy(model), 10_000 + k).stats for k in range(cfg.eval_episodes)]
    env.close()
    return {
        "violation_rate": float(np.mean([e["violated"] for e in eps])),
        "intervention_rate": float(np.mean([e["intervention_rate"] for e in eps])),
        "return": float(np.mean([e["r"] for e in eps])),
        "success_rate": float(np.mean([e["success"] for e in eps])),
    }


def train(cfg: TrainConfig) -> dict[str, Any]:
    from stable_baselines3.common.callbacks import BaseCallback

    env = make_training_env(
        cfg.env, shield=cfg.shield, intervention_penalty=cfg.intervention_penalty, env_kwargs=cfg.env_kwargs
    )
    episodes: list[dict] = []

    class Collect(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                stats = episode_stats(info)
                if stats is not None and "violated" in stats:
                    episodes.append(stats)
            return True

    model = build_agent(cfg, env)
    model.learn(total_timesteps=cfg.steps, callback=Collect(), progress_bar=False)
    result = {
        "config": asdict(cfg),
        "training_episodes": len(episodes),
        "training_violation_rate": float(np.mean([e["violated"] for e in episodes]))
        if episodes
        else float("nan"),
        "training_intervention_rate": float(np.mean([e["intervention_rate"] for e in episodes]))
        if episodes
        else float("nan"),
        "eval_shield_on": evaluate_policy_safety(model, cfg, True),
        "eval_shield_off": evaluate_policy_safety(model, cfg, False),
    }
    if cfg.out:
        out = Path(cfg.out)
        out.mkdir(parents=True, exist_ok=True)
        model.save(out / "model")
        (out / "result.json").write_text(json.dumps(result, indent=2))
    return result


def main(argv: list[str] | None = None) -> None:
    cfg = parse_config(TrainConfig, argv, description="Train an SB3 agent under the CBF shield")
    result = train(cfg)
    print(json.dumps({k: v for k, v in result.items() if k != "config"}, indent=2))


if __name__ == "__main__":
    main()
