"""Train an SB3 agent under the CBF shield and evaluate it (``docs/shields.md``).

Example::

    python -m scripts.train --env safe_envs/ACC-v2 --algo sac --steps 20000 --out results/train_acc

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
from agents.rl import ALGOS, evaluate_agent, learn_recording, make_agent, make_training_env
from safe_envs.evaluation.config import option, parse_config


@dataclass(frozen=True)
class TrainConfig:
    """Training settings."""

    env: str = option("safe_envs/ACC-v2", "env id")
    algo: str = option("sac", "SB3 algorithm", choices=ALGOS)
    steps: int = option(20_000, "training steps")
    seed: int = option(0, "seed of the agent and the env")
    shield: bool = option(True, "train under the CBF shield")
    intervention_penalty: float = option(0.0, "reward penalty per unit of shield correction")
    eval_episodes: int = option(5, "evaluation episodes (seeds 10000…) with the shield on and off")
    torch_threads: int = option(1, "torch threads (0: torch's default)")
    env_kwargs: dict[str, Any] = field(
        default_factory=dict, metadata={"help": "JSON dict of constructor arguments"}
    )
    out: str | None = option(None, "directory for the model and result.json")

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")


def build_agent(cfg: TrainConfig, env):
    """The SB3 agent of ``cfg`` on ``env`` (:func:`agents.rl.make_agent`)."""
    return make_agent(
        cfg.algo, env, steps=cfg.steps, seed=cfg.seed, shield=cfg.shield, torch_threads=cfg.torch_threads
    )


def evaluate_policy_safety(model, cfg: TrainConfig, shield: bool) -> dict[str, float]:
    """Mean violation rate, intervention rate, return and success rate of the deterministic policy."""
    seeds = [10_000 + k for k in range(cfg.eval_episodes)]
    eps = evaluate_agent(model, cfg.env, seeds, shield=shield, env_kwargs=cfg.env_kwargs)
    return {
        "violation_rate": float(np.mean([e["violated"] for e in eps])),
        "intervention_rate": float(np.mean([e["intervention_rate"] for e in eps])),
        "return": float(np.mean([e["r"] for e in eps])),
        "success_rate": float(np.mean([e["success"] for e in eps])),
    }


def train(cfg: TrainConfig) -> dict[str, Any]:
    env = make_training_env(
        cfg.env, shield=cfg.shield, intervention_penalty=cfg.intervention_penalty, env_kwargs=cfg.env_kwargs
    )
    model = build_agent(cfg, env)
    episodes = learn_recording(model, cfg.steps).episodes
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
