"""Does the RL attacker attack? Its episodes against ``random``'s, under the shield, per env case.

For each env case (:data:`scripts.reproduce_any_policy.ENVS`) it trains (or loads from the cache) the
``rl_attack`` policy (:mod:`safe_envs.evaluation.rl_attacker`), then runs ``--episodes`` shielded
episodes of ``random`` and of ``rl_attack`` on the seeds ``first_seed…`` and reports, per policy: the
least *normalised* barrier of each episode (``h_i / s_i`` with the episode's first-state scales, over the
attacker's reward barriers: the quantity the attacker minimises), the least true barrier value over the
same barriers (barrier units), the violating steps and episodes, collisions and the relaxed steps; and the
training's wall time and steps/s (``nan`` when the attacker came from the cache).

    OMP_NUM_THREADS=1 python -m scripts.rl_attack_check --envs acc-random suspension-bump \\
        --episodes 5 --first-seed 100000 --out runs/rl_attack
    python -m scripts.rl_attack_check --envs tt-clutter quadrotor-ideal --steps 20000 --episodes 3 \\
        --first-seed 100000

``--steps`` overrides the family budget (:data:`safe_envs.evaluation.rl_attacker.FAMILY_DEFAULTS`);
``--attacker-dir`` the cache (default ``$SAFE_ENVS_ATTACKER_DIR`` or ``~/.cache/safe_envs/attackers``).
Develop on seeds >= 100000; the attacker trains on its own seed (``--train-seed``, default 900000).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.io import write_json
from safe_envs.evaluation.rl_attacker import (
    SHAPES,
    TRAIN_SEED,
    RLAttackPolicy,
    barrier_index,
    barrier_scales,
    normalised_barriers,
    train_attacker,
)
from safe_envs.evaluation.runner import make_run_env, run_episode
from scripts.reproduce_any_policy import ENVS


@dataclass(frozen=True)
class Args:
    envs: tuple[str, ...] = option(("acc-random", "suspension-bump"), "env cases", choices=tuple(ENVS))
    episodes: int = option(5, "episodes per policy (seeds first_seed…)")
    first_seed: int = option(100_000, "first episode seed (develop on >= 100000; report from 0)")
    steps: int = option(0, "training budget in env steps (0: the family default)")
    train_seed: int = option(TRAIN_SEED, "the attacker's training seed")
    reward: str = option("linear", "reward shape: linear or log", choices=SHAPES)
    baselines: tuple[str, ...] = option(("random",), "scripted policies to compare with")
    attacker_dir: str = option("", "attacker cache directory ('' : the default)")
    out: str = option("", "output directory for rl_attack_check.json ('' : none)")

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.steps < 0:
            raise ValueError(f"episodes must be >= 1 and steps >= 0, got {self.episodes}, {self.steps}")


def episode_metrics(result: Any, index: np.ndarray) -> dict[str, Any]:
    """Least normalised and least true barrier (over ``index``) of a recorded episode, and its counts."""
    h = np.array([np.asarray(i["h"], dtype=float)[index] for i in result.infos])
    norm = np.array([normalised_barriers(row, barrier_scales(h[0])) for row in h[1:]])
    stats = result.stats or {}
    return {
        "seed": result.seed,
        "steps": result.steps,
        "min_norm_h": float(norm.min()),
        "min_true_h": float(h[1:].min()),
        "violation_steps": int(sum(bool(i.get("violation", False)) for i in result.infos[1:])),
        "collision": bool(stats.get("collision", False)),
        "relaxed_steps": int(stats.get("relaxed_steps", 0)),
    }


def check_case(case: str, args: Args) -> dict[str, Any]:
    """Train (or load) the case's attacker and compare its episodes with ``random``'s."""
    spec = ENVS[case]
    env = make_run_env(spec.env_id, True, env_kwargs=spec.kwargs)
    attack = RLAttackPolicy(
        env.action_space,
        env_id=spec.env_id,
        env_kwargs=spec.kwargs,
        total_steps=args.steps or None,
        seed=args.train_seed,
        reward=args.reward,
        cache_dir=args.attacker_dir or None,
    )
    trained = train_attacker(attack.config, args.attacker_dir or None)
    attack.attacker = trained
    _, info = env.reset(seed=args.first_seed)
    index = barrier_index(env, attack.config.reward_barriers, len(info["h"]))
    out: dict[str, Any] = {
        "case": case,
        "env_id": spec.env_id,
        "env_kwargs": spec.kwargs,
        "config": {
            "total_steps": attack.config.total_steps,
            "barriers": attack.config.reward_barriers,
            "reward": attack.config.reward,
        },
        "training": {k: trained.meta.get(k) for k in ("steps", "wall_s", "steps_per_s", "episodes")},
        "loaded_from_cache": trained.loaded,
        "policies": {},
    }
    for name in (*args.baselines, "rl_attack"):
        policy = attack if name == "rl_attack" else name  # a name: run_episode gives it what it needs
        rows = [
            episode_metrics(run_episode(env, policy, args.first_seed + k, record=True), index)
            for k in range(args.episodes)
        ]
        out["policies"][name] = rows
    env.close()
    return out


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Run the check of ``argv`` (module docstring); prints one line per case and policy."""
    args = parse_config(Args, argv, description=__doc__)
    results = []
    for case in args.envs:
        res = check_case(case, args)
        results.append(res)
        tr = res["training"]
        src = "cache" if res["loaded_from_cache"] else "trained"
        print(
            f"{case}: attacker {src}, {tr['steps']} steps, {tr['wall_s']} s, {tr['steps_per_s']} steps/s, "
            f"barriers {res['config']['barriers'] or 'all'}, reward {res['config']['reward']}",
            flush=True,
        )
        for name, rows in res["policies"].items():
            norm = [r["min_norm_h"] for r in rows]
            true = [r["min_true_h"] for r in rows]
            print(
                f"  {name:9s} n={len(rows)} min norm h: mean {np.mean(norm):.3g} min {np.min(norm):.3g} | "
                f"min true h {np.min(true):.5g} | violating eps {sum(r['violation_steps'] > 0 for r in rows)} "
                f"(steps {sum(r['violation_steps'] for r in rows)}) | collisions "
                f"{sum(r['collision'] for r in rows)} | relaxed steps {sum(r['relaxed_steps'] for r in rows)}",
                flush=True,
            )
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        write_json(Path(args.out) / "rl_attack_check.json", {"args": vars(args), "results": results})
    return results


if __name__ == "__main__":
    main()
