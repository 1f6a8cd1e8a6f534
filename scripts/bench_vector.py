"""Env-steps per second: the natively batched envs vs a SyncVectorEnv of single envs.

Example::

    OMP_NUM_THREADS=1 python -m scripts.bench_vector --num-envs 1024 4096 --envs safe_envs/ACC-v2
    OMP_NUM_THREADS=1 python -m scripts.bench_vector --num-envs 1024 --envs safe_envs/TractorTrailerTurn-v2 \
        --no-nominal-info

For each env and ``N``: the batched env (the id's ``vector_entry_point``, :mod:`safe_envs.core.vector`)
and ``gym.make_vec(..., vectorization_mode="sync")`` (``N`` single envs), each bare and under
:class:`shields.VectorCBFShield` (one batched QP solve per step for both), stepped with random actions
after a reset and ``warmup`` steps; prints steps/s (``N`` × vector steps / wall time) and the ratio
(:func:`safe_envs.tools.throughput.vector_table`; ``safe-envs-bench`` prints the same table).
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym

import safe_envs  # noqa: F401
from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.summary import format_table
from safe_envs.tools.throughput import VECTOR_COLUMNS, has_native_vector, vector_table


def batched_ids() -> tuple[str, ...]:
    """The registered ``safe_envs`` ids with a natively batched env (shielded aliases excluded)."""
    return tuple(
        k for k in gym.registry if k.startswith("safe_envs/") and "Shielded" not in k and has_native_vector(k)
    )


@dataclass(frozen=True)
class BenchVectorConfig:
    """Batch sizes and step counts."""

    envs: tuple[str, ...] = option(batched_ids(), "env ids (default: every id with a batched env)")
    num_envs: tuple[int, ...] = option((1024, 4096), "batch sizes N")
    steps: int = option(50, "timed vector steps of the batched env")
    sync_steps: int = option(10, "timed vector steps of the SyncVectorEnv")
    warmup: int = option(3, "untimed steps after reset")
    seed: int = option(100000, "reset seed (sub-envs seed, seed + 1, ...)")
    nominal_info: bool = option(True, "put the nominal action in the envs' infos (RL training does not)")


def main(argv: list[str] | None = None) -> None:
    cfg = parse_config(BenchVectorConfig, argv, description=__doc__)
    rows = vector_table(
        cfg.envs,
        cfg.num_envs,
        steps=cfg.steps,
        sync_steps=cfg.sync_steps,
        warmup=cfg.warmup,
        seed=cfg.seed,
        env_kwargs={e: {"nominal_info": cfg.nominal_info} for e in cfg.envs},
        progress=lambda line: print(line, flush=True),
    )
    print(format_table(rows, VECTOR_COLUMNS))


if __name__ == "__main__":
    main()
