"""Train an SB3 agent under the CBF shield and evaluate it (SPEC §6).

Example::

    python -m scripts.train --env safe_envs/ACC-v0 --algo sac --steps 20000 --out results/train_acc

The wrapper stack is ``RecordSafetyStatistics(CBFShield(gym.make(env)))`` (``--no-shield`` drops the
shield); off-policy algorithms store the applied action (:func:`agents.rl.store_applied_actions`).
Prints the training episodes' violation and intervention rates and a final evaluation of the learned
policy with the shield on and off.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import safe_envs  # noqa: F401
from agents.rl import make_training_env, store_applied_actions

ALGOS = ("sac", "td3", "ppo")


@dataclass
class TrainConfig:
    """Training settings (STYLE.md 9)."""

    env: str = "safe_envs/ACC-v0"
    algo: str = "sac"
    steps: int = 20_000
    seed: int = 0
    shield: bool = True
    intervention_penalty: float = 0.0
    eval_episodes: int = 5
    torch_threads: int = (
        1  # tiny MLPs: 1 thread measured 0.66 ms vs 4.4 ms (2 threads) per 256x256 layer here
    )
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    out: str | None = None


def build_agent(cfg: TrainConfig, env):
    import stable_baselines3 as sb3
    import torch

    if cfg.torch_threads > 0:
        torch.set_num_threads(cfg.torch_threads)
    if cfg.algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {cfg.algo!r}")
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
    env = make_training_env(cfg.env, shield=shield, env_kwargs=cfg.env_kwargs)
    eps = []
    for k in range(cfg.eval_episodes):
        obs, _ = env.reset(seed=10_000 + k)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, term, trunc, info = env.step(action)
            done = term or trunc
        eps.append(info["episode"])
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
                if "episode" in info and "violated" in info["episode"]:
                    episodes.append(dict(info["episode"]))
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
    ap = argparse.ArgumentParser(description="Train an SB3 agent under the CBF shield")
    ap.add_argument("--env", default="safe_envs/ACC-v0")
    ap.add_argument("--algo", default="sac", choices=ALGOS)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-shield", action="store_true")
    ap.add_argument("--intervention-penalty", type=float, default=0.0)
    ap.add_argument("--eval-episodes", type=int, default=5)
    ap.add_argument("--torch-threads", type=int, default=1, help="torch threads (0: torch's default)")
    ap.add_argument("--env-kwargs", default="{}", help="JSON dict of constructor arguments")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    cfg = TrainConfig(
        env=args.env,
        algo=args.algo,
        steps=args.steps,
        seed=args.seed,
        shield=not args.no_shield,
        intervention_penalty=args.intervention_penalty,
        eval_episodes=args.eval_episodes,
        env_kwargs=json.loads(args.env_kwargs),
        out=args.out,
    )
    result = train(cfg)
    print(json.dumps({k: v for k, v in result.items() if k != "config"}, indent=2))


if __name__ == "__main__":
    main()
