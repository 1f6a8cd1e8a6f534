"""Sweep a shield setting with Ray Tune and write a table (docs/howto/ray.md).

Example::

    python -m scripts.tune_shield --margins 0 0.05 0.1 0.2 --seeds 20 --out results/tune_acc

One Tune trial per ``margin`` (the :class:`shields.CBFShield` robustness margin, action units × ‖A_i‖):
each trial runs ``policies × seeds`` shielded episodes of ``env`` (seeds ``seed0…``, the same in every
trial, so trials differ by the setting only) and reports the violation rate, the mean intervention
rate, the mean minimum barrier value and the mean return. The table is printed and, with ``--out``,
written as ``tune.csv``. Needs the ``tune`` extra (``pip install -e ".[tune]"``: Ray Tune).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.io import write_csv
from safe_envs.evaluation.summary import Column, format_table

COLUMNS = (
    Column("margin", "margin", "{:>8.3f}"),
    Column("violation_rate", "viol.", "{:>6.2f}"),
    Column("intervention_rate", "interv.", "{:>8.3f}"),
    Column("min_h", "min h", "{:>9.3g}"),
    Column("return", "return", "{:>9.1f}"),
)


@dataclass(frozen=True)
class TuneConfig:
    """Sweep settings."""

    env: str = option("safe_envs/ACC-v2", "env id")
    policies: tuple[str, ...] = option(("max", "random"), "policies")
    margins: tuple[float, ...] = option((0.0, 0.05, 0.1, 0.2), "shield margins (one trial each)")
    seeds: int = option(10, "episodes per policy and trial")
    seed0: int = option(100000, "first seed")
    num_cpus: int | None = option(None, "CPUs of the local Ray instance (default: all)")
    env_kwargs: dict[str, Any] = field(
        default_factory=dict, metadata={"help": "JSON dict of constructor arguments for the env"}
    )
    out: str | None = option(None, "directory for tune.csv")


def trial(config: dict[str, Any]) -> dict[str, float]:
    """One Tune trial: shielded episodes at ``config["margin"]``; the aggregates Tune records."""
    import safe_envs  # noqa: F401  (registers the ids in this worker)
    from safe_envs.evaluation.runner import make_run_env, run_episode

    env = make_run_env(
        config["env"], True, env_kwargs=config["env_kwargs"], shield_kwargs={"margin": config["margin"]}
    )
    stats = [
        run_episode(env, policy, seed).stats
        for policy in config["policies"]
        for seed in range(config["seed0"], config["seed0"] + config["seeds"])
    ]
    env.close()
    return {
        "violation_rate": float(np.mean([s["violated"] for s in stats])),
        "intervention_rate": float(np.mean([s["intervention_rate"] for s in stats])),
        "min_h": float(np.mean([s["min_h"] for s in stats])),
        "return": float(np.mean([s["r"] for s in stats])),
    }


def sweep(cfg: TuneConfig) -> list[dict[str, Any]]:
    """Run the Tune sweep; one row per margin, in the order given."""
    try:
        import ray
        from ray import tune
    except ImportError as exc:  # ray[tune] pulls pandas and pyarrow beside Ray core
        raise ImportError(
            f"scripts.tune_shield needs Ray Tune ({exc}): pip install -e '.[tune]' (ray[tune])"
        ) from exc

    if not ray.is_initialized():
        ray.init(num_cpus=cfg.num_cpus, include_dashboard=False, log_to_driver=False)
    space = {
        "margin": tune.grid_search(list(cfg.margins)),
        "env": cfg.env,
        "policies": list(cfg.policies),
        "seeds": cfg.seeds,
        "seed0": cfg.seed0,
        "env_kwargs": dict(cfg.env_kwargs),
    }
    resources = tune.with_resources(trial, {"cpu": 1})
    results = tune.Tuner(resources, param_space=space).fit()
    keys = ("violation_rate", "intervention_rate", "min_h", "return")
    rows = [{"margin": r.config["margin"], **{k: r.metrics[k] for k in keys}} for r in results]
    return sorted(rows, key=lambda row: list(cfg.margins).index(row["margin"]))


def main(argv: list[str] | None = None) -> None:
    cfg = parse_config(TuneConfig, argv, description=__doc__)
    rows = sweep(cfg)
    print(format_table(rows, COLUMNS))
    if cfg.out is not None:
        out = Path(cfg.out)
        out.mkdir(parents=True, exist_ok=True)
        write_csv(out / "tune.csv", rows)
        print(f"\nwrote {out / 'tune.csv'}")


if __name__ == "__main__":
    main()
