"""Env-steps per second: the natively batched envs vs a SyncVectorEnv of single envs.

Example::

    OMP_NUM_THREADS=1 python -m scripts.bench_vector --num-envs 1024 4096 --envs quadrotor acc

For each env and ``N``: the batched env (:mod:`safe_envs.quadrotor.vector`, registered as QuadrotorVIO-v1's
``vector_entry_point``; :mod:`safe_envs.acc.vector`) and ``gym.make_vec(..., vectorization_mode="sync")``
(``N`` single envs), each bare and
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

ENVS = {"quadrotor": "safe_envs/QuadrotorVIO-v1", "acc": "safe_envs/ACC-v1"}


def make_batched(name: str, n: int) -> gym.vector.VectorEnv:
    if name == "acc":
        from safe_envs.acc.vector import ACCVectorEnv

        return ACCVectorEnv(n)
    return gym.make_vec(ENVS[name], num_envs=n, vectorization_mode="vector_entry_point")


@dataclass(frozen=True)
class BenchVectorConfig:
    """Batch sizes and step counts."""

    envs: tuple[str, ...] = option(("quadrotor",), "envs", choices=tuple(ENVS))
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
    m = env.single_action_space.shape[0]
    actions = rng.uniform(-1, 1, (warmup + steps, n, m)).astype(np.float32)
    for k in range(warmup):
        env.step(actions[k])
    t0 = time.perf_counter()
    for k in range(warmup, warmup + steps):
        env.step(actions[k])
    return n * steps / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> None:
    cfg = parse_config(BenchVectorConfig, argv, description=__doc__)
    print(f"{'env':>9} {'N':>6} {'shield':>6} {'batched steps/s':>16} {'sync steps/s':>13} {'ratio':>7}")
    for name in cfg.envs:
        for n in cfg.num_envs:
            for shield in (False, True):
                rates = []
                for batched, steps in ((True, cfg.steps), (False, cfg.sync_steps)):
                    env = (
                        make_batched(name, n)
                        if batched
                        else gym.make_vec(ENVS[name], num_envs=n, vectorization_mode="sync")
                    )
                    if shield:
                        env = VectorCBFShield(env)
                    rates.append(steps_per_second(env, steps, cfg.warmup, cfg.seed))
                    env.close()
                on = "on" if shield else "off"
                print(
                    f"{name:>9} {n:>6} {on:>6} {rates[0]:>16,.0f} {rates[1]:>13,.0f} {rates[0] / rates[1]:>6.1f}x",
                    flush=True,
                )


if __name__ == "__main__":
    main()
