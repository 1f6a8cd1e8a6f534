"""Serial vs Ray backend of the evaluation grid: wall times, speed-up, identical rows (docs/howto/ray.md).

Example::

    OMP_NUM_THREADS=1 python -m scripts.bench_ray --seeds 100 --num-cpus 2

Runs ``run_grid`` over ``envs × policies × shield off/on × seeds`` once in this process and once as Ray
tasks on a local instance of ``num_cpus`` CPUs (:func:`safe_envs.evaluation.bench.compare_backends`),
and prints both wall times (the Ray one without and with the start-up of the local instance: ``ray.init``
and the workers' first import of ``safe_envs``), their ratio and whether the episode rows agree (all entries but the wall-clock ``t`` and ``mean_solve_time_s``).
``safe-envs-bench`` prints the same comparison as its last table.
"""

from __future__ import annotations

from dataclasses import dataclass

import safe_envs  # noqa: F401
from safe_envs.evaluation.bench import compare_backends
from safe_envs.evaluation.config import option, parse_config


@dataclass(frozen=True)
class BenchRayConfig:
    """Grid and Ray settings."""

    envs: tuple[str, ...] = option(("safe_envs/ACC-v2",), "env ids")
    policies: tuple[str, ...] = option(("nominal", "max"), "policies")
    seeds: int = option(50, "episodes per (env, policy, shield) cell")
    seed0: int = option(100000, "first seed")
    num_cpus: int = option(2, "CPUs of the local Ray instance")
    chunk_size: int | None = option(None, "episodes per Ray task (default: about 4 tasks per CPU)")


def main(argv: list[str] | None = None) -> None:
    cfg = parse_config(BenchRayConfig, argv, description=__doc__)
    seeds = range(cfg.seed0, cfg.seed0 + cfg.seeds)
    r = compare_backends(cfg.envs, cfg.policies, seeds, num_cpus=cfg.num_cpus, chunk_size=cfg.chunk_size)
    print(f"episodes: {r['episodes']} ({', '.join(cfg.envs)}; {', '.join(cfg.policies)}; shield off/on)")
    print(f"serial: {r['serial_s']:.2f} s")
    print(
        f"ray ({cfg.num_cpus} CPUs): {r['ray_s']:.2f} s, {r['ray_s'] + r['ray_init_s']:.2f} s with the start-up "
        f"({r['ray_init_s']:.2f} s: ray.init, workers importing safe_envs)"
    )
    print(f"speed-up: {r['speedup']:.2f}x ({r['speedup_with_init']:.2f}x with the start-up)")
    print(f"identical rows: {r['identical']}")


if __name__ == "__main__":
    main()
