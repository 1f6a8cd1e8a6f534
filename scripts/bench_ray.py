"""Serial vs Ray backend of the evaluation grid: wall times, speed-up, identical rows (docs/howto/ray.md).

Example::

    OMP_NUM_THREADS=1 python -m scripts.bench_ray --seeds 100 --num-cpus 2

Runs ``run_grid`` over ``envs × policies × shield × seeds`` once in this process and once as Ray tasks on a
local instance of ``num_cpus`` CPUs, and prints both wall times (the Ray one without and with the start
of the local instance), their ratio and whether the episode rows agree (all entries but the wall-clock
``t`` and ``mean_solve_time_s``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import safe_envs  # noqa: F401
from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.distributed import import_ray
from safe_envs.evaluation.runner import run_grid

TIMING = ("t", "mean_solve_time_s")


@dataclass(frozen=True)
class BenchRayConfig:
    """Grid and Ray settings."""

    envs: tuple[str, ...] = option(("safe_envs/ACC-v1",), "env ids")
    policies: tuple[str, ...] = option(("nominal", "max"), "policies")
    seeds: int = option(50, "episodes per (env, policy, shield) cell")
    seed0: int = option(100000, "first seed")
    num_cpus: int = option(2, "CPUs of the local Ray instance")
    chunk_size: int | None = option(None, "episodes per Ray task (default: about 4 tasks per CPU)")


def main(argv: list[str] | None = None) -> None:
    cfg = parse_config(BenchRayConfig, argv, description=__doc__)
    seeds = range(cfg.seed0, cfg.seed0 + cfg.seeds)
    grid = dict(envs=cfg.envs, policies=cfg.policies, shields=("off", "on"), seeds=seeds, progress=False)
    t0 = time.perf_counter()
    serial = run_grid(**grid)
    t_serial = time.perf_counter() - t0
    ray = import_ray()
    t0 = time.perf_counter()
    ray.init(num_cpus=cfg.num_cpus, include_dashboard=False, log_to_driver=False)
    t_init = time.perf_counter() - t0
    t0 = time.perf_counter()
    dist = run_grid(**grid, backend="ray", chunk_size=cfg.chunk_size)
    t_ray = time.perf_counter() - t0
    ray.shutdown()
    same = [{k: v for k, v in r.items() if k not in TIMING} for r in serial.rows] == [
        {k: v for k, v in r.items() if k not in TIMING} for r in dist.rows
    ]
    print(f"episodes: {len(serial.rows)} ({', '.join(cfg.envs)}; {', '.join(cfg.policies)}; shield off/on)")
    print(f"serial: {t_serial:.2f} s")
    print(f"ray ({cfg.num_cpus} CPUs): {t_ray:.2f} s, {t_ray + t_init:.2f} s with ray.init ({t_init:.2f} s)")
    print(f"speed-up: {t_serial / t_ray:.2f}x ({t_serial / (t_ray + t_init):.2f}x with ray.init)")
    print(f"identical rows: {same}")


if __name__ == "__main__":
    main()
