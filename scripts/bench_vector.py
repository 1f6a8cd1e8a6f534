"""Env-steps per second: the natively batched QuadrotorVIO vs a SyncVectorEnv of single envs.

Example::

    OMP_NUM_THREADS=1 python -m scripts.bench_vector --num-envs 1024 4096

For each ``N``: ``gym.make_vec(..., vectorization_mode="vector_entry_point")`` (the batched env,
:mod:`safe_envs.quadrotor.vector`) and ``vectorization_mode="sync"`` (``N`` single envs), each bare and
under :class:`shields.VectorCBFShield` (one batched QP solve per step for both), stepped with random
actions after a reset and ``warmup`` steps; prints steps/s (``N`` × vector steps / wall time) and the ratio.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401
from safe_envs.evaluation.config import option, parse_config
from shields import VectorCBFShield

QUAD = "safe_envs/QuadrotorVIO-v0"


@dataclass(frozen=True)
class BenchVectorConfig:
    """Batch sizes and step counts."""

    num_envs: tuple[int, ...] = option((1024, 4096), "batch sizes N")
    steps: int = option(50, "timed vector steps of the batched env")
    sync_steps: int = option(10, "timed vector steps of the SyncVectorEnv")
    warmup: int = option(3, "untimed steps after reset")
    seed: int = option(100000, "reset seed (sub-envs seed, seed + 1, ...)")


def steps_per_second(env: gym.vector.VectorEnv, steps: int, warmup: int, seed: int) -> float:
    """``num_envs × steps / wall time`` of ``steps`` random-action steps after ``warmup`` ones."""
    rng = np.random.default_rng(seed)
    n = env.num_envs
    env.reset(seed=seed)
    actions = rng.uniform(-1, 1, (warmup + steps, n, 2)).astype(np.float32)
    for k in range(warmup):
        env.step(actions[k])
    t0 = time.perf_counter()
    for k in range(warmup, warmup + steps):
        env.step(actions[k])
    return n * steps / (time.perf_counter() - t0)


def main() -> None:
    cfg = parse_config(BenchVectorConfig, description=__doc__)
    print(f"{'N':>6} {'shield':>6} {'batched steps/s':>16} {'sync steps/s':>13} {'ratio':>7}")
    for n in cfg.num_envs:
        for shield in (False, True):
            rates = []
            for mode, steps in (("vector_entry_point", cfg.steps), ("sync", cfg.sync_steps)):
                env = gym.make_vec(QUAD, num_envs=n, vectorization_mode=mode)
                if shield:
                    env = VectorCBFShield(env)
                rates.append(steps_per_second(env, steps, cfg.warmup, cfg.seed))
                env.close()
            on = "on" if shield else "off"
            print(f"{n:>6} {on:>6} {rates[0]:>16,.0f} {rates[1]:>13,.0f} {rates[0] / rates[1]:>6.1f}x")


if __name__ == "__main__":
    main()
