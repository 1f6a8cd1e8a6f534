"""Env throughput: single step, ``SyncVectorEnv`` and natively batched env, bare and shielded, in one run.

What ``safe-envs-bench`` prints after the shield tables (``docs/howto/benchmarks.md``):

* **single step** — µs per ``env.step`` of ``gym.make(id)`` and of ``CBFShield(gym.make(id))``, next to
  ``gym.make("Pendulum-v1")`` (Gymnasium's cheapest classic-control env, the same wrappers from
  ``gym.make``) timed in the same process, alternating, several repeats, medians
  (:func:`~safe_envs.tools.step_bench.step_times`);
* **vector** — env-steps/s (``N`` × vector steps / wall time) of ``gym.make_vec(id, N, "sync")`` (``N``
  single envs) and of the natively batched env (``vectorization_mode="vector_entry_point"``, where the id
  registers one; :mod:`safe_envs.core.vector`), each bare and under :class:`shields.VectorCBFShield`
  (one batched constraint build and QP solve per step for both), and the batched/sync ratio.

The vector envs step uniform random actions in the action box (seeded) and autoreset; timing starts
after a warm-up. Wall-clock numbers on a shared machine are noisy: medians of
alternating repeats, the reference timed beside ours.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.core.validation import check_positive_int
from safe_envs.evaluation.summary import Column, format_table
from safe_envs.tools.step_bench import BASELINE, step_times
from shields import VectorCBFShield

__all__ = [
    "DEFAULT_ENVS",
    "REFERENCE",
    "SINGLE_COLUMNS",
    "VECTOR_COLUMNS",
    "has_native_vector",
    "make_vector",
    "print_tables",
    "single_step_table",
    "steps_per_second",
    "vector_table",
]

REFERENCE = BASELINE
DEFAULT_ENVS = (
    "safe_envs/ACC-v2",
    "safe_envs/ACCSwitching-v1",
    "safe_envs/ActiveSuspension-v2",
    "safe_envs/QuadrotorVIO-v2",
    "safe_envs/TractorTrailerTurn-v2",
)
"""One env per family (``ACCHighway-v0`` needs the ``highway`` extra and is not batched). The
tractor-trailer runs the thesis's turn: one fixed course, so a reset costs little; ``Course-v1`` steps at
the same cost but draws a course per sub-env at every reset (about 80 ms each, its reference is an RK4
rollout), which would dominate a short benchmark."""


def _box_actions(space: gym.spaces.Space, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(f"the throughput benchmark needs a Box action space, got {space!r}")
    low, high = np.broadcast_to(space.low, space.shape), np.broadcast_to(space.high, space.shape)
    return rng.uniform(low, high, (*shape, *space.shape)).astype(space.dtype)


def single_step_table(
    env_ids: Sequence[str], *, steps: int = 2000, repeats: int = 7, seed: int = 100000
) -> list[dict[str, Any]]:
    """Per env: median µs per step bare and shielded, Pendulum-v1's, and the ratios to it, from
    :func:`~safe_envs.tools.step_bench.step_times` (alternating blocks of ``steps`` steps,
    ``repeats`` rounds after a warm-up round, medians)."""
    check_positive_int("steps", steps)
    check_positive_int("repeats", repeats)
    rows = step_times(env_ids, steps, repeats, seed)
    ref = rows[0]["us_per_step"]
    by = {(r["env_id"], r["shielded"]): r["us_per_step"] for r in rows[1:]}
    out = []
    for env_id in env_ids:
        off, on = by[env_id, False], by[env_id, True]
        out.append(
            {
                "env": env_id.removeprefix("safe_envs/"),
                "reference_us": ref,
                "bare_us": off,
                "shielded_us": on,
                "bare_ratio": off / ref,
                "shielded_ratio": on / ref,
            }
        )
    return out


def has_native_vector(env_id: str) -> bool:
    """Whether ``env_id`` registers a natively batched env (``vector_entry_point``)."""
    return gym.spec(env_id).vector_entry_point is not None


def make_vector(env_id: str, n: int, native: bool, shield: bool, **kwargs: Any) -> gym.vector.VectorEnv:
    """``gym.make_vec(env_id, n)``: the natively batched env (``native``) or a ``SyncVectorEnv``,
    optionally under :class:`shields.VectorCBFShield`."""
    mode = "vector_entry_point" if native else "sync"
    env = gym.make_vec(env_id, num_envs=n, vectorization_mode=mode, **kwargs)
    return VectorCBFShield(env) if shield else env


def steps_per_second(env: gym.vector.VectorEnv, steps: int, warmup: int, seed: int) -> float:
    """``num_envs × steps / wall time`` of ``steps`` random-action vector steps after ``warmup`` ones."""
    rng = np.random.default_rng(seed)
    n = env.num_envs
    env.reset(seed=seed)
    actions = _box_actions(env.single_action_space, (warmup + steps, n), rng)
    for k in range(warmup):
        env.step(actions[k])
    t0 = time.perf_counter()
    for k in range(warmup, warmup + steps):
        env.step(actions[k])
    return n * steps / (time.perf_counter() - t0)


def vector_table(
    env_ids: Sequence[str],
    sizes: Sequence[int] = (1024,),
    *,
    steps: int = 30,
    sync_steps: int = 5,
    warmup: int = 2,
    seed: int = 100000,
    env_kwargs: dict[str, dict[str, Any]] | None = None,
    progress: Callable[[str], None] | None = None,
    sync_max_envs: int | None = 256,
) -> list[dict[str, Any]]:
    """Per env and ``N`` in ``sizes``: env-steps/s of the ``SyncVectorEnv`` (``sync_bare``,
    ``sync_shielded``) and of the natively batched env (``native_*``, absent where the id registers
    none), and the ratios batched/sync (``ratio_*``). The ``SyncVectorEnv`` runs ``sync_N = min(N,
    sync_max_envs)`` sub-envs (``None``: ``N``): its env-steps/s do not depend on ``N`` beyond noise (it
    steps its sub-envs one after the other), while building thousands of single envs (an MPC each, for
    the tractor-trailer) would take minutes."""
    check_positive_int("steps", steps)
    check_positive_int("sync_steps", sync_steps)
    kwargs = env_kwargs or {}
    rows = []
    for env_id in env_ids:
        syncs: dict[int, gym.vector.VectorEnv] = {}  # one SyncVectorEnv per size, reused across N
        for n in sizes:
            check_positive_int("num_envs", n)
            n_sync = int(n) if sync_max_envs is None else min(int(n), sync_max_envs)
            row: dict[str, Any] = {"env": env_id.removeprefix("safe_envs/"), "N": int(n), "sync_N": n_sync}
            for native, k in ((False, sync_steps), (True, steps)):
                if native and not has_native_vector(env_id):
                    continue  # no batched env: no entry ("-" in the table)
                if native:
                    base = make_vector(env_id, n, True, False, **kwargs.get(env_id, {}))
                else:
                    if n_sync not in syncs:
                        syncs[n_sync] = make_vector(env_id, n_sync, False, False, **kwargs.get(env_id, {}))
                    base = syncs[n_sync]
                for shield in (False, True):  # the same env, bare and under the vector shield
                    env = VectorCBFShield(base) if shield else base
                    row[f"{'native' if native else 'sync'}_{'shielded' if shield else 'bare'}"] = (
                        steps_per_second(env, k, warmup, seed)
                    )
                if native:
                    base.close()
            for tag in ("bare", "shielded"):
                if f"native_{tag}" in row:
                    row[f"ratio_{tag}"] = row[f"native_{tag}"] / row[f"sync_{tag}"]
            rows.append(row)
            if progress is not None:
                progress(f"  {row['env']} N={n}: done")
        for env in syncs.values():
            env.close()
    return rows


SINGLE_COLUMNS = (
    Column("env", "env", "{:<24}"),
    Column("bare_us", "bare µs", "{:>8.1f}"),
    Column("shielded_us", "shielded µs", "{:>11.1f}"),
    Column("reference_us", REFERENCE + " µs", "{:>14.1f}"),
    Column("bare_ratio", "bare ×ref", "{:>8.1f}x", width=9),
    Column("shielded_ratio", "shielded ×ref", "{:>12.1f}x", width=13),
)
VECTOR_COLUMNS = (
    Column("env", "env", "{:<24}"),
    Column("N", "N", "{:>5}"),
    Column("sync_N", "sync N", "{:>6}"),
    Column("sync_bare", "sync bare /s", "{:>12,.0f}"),
    Column("native_bare", "native bare /s", "{:>14,.0f}"),
    Column("ratio_bare", "ratio", "{:>6.0f}x", width=7),
    Column("sync_shielded", "sync shielded /s", "{:>16,.0f}"),
    Column("native_shielded", "native shielded /s", "{:>18,.0f}"),
    Column("ratio_shielded", "ratio", "{:>6.0f}x", width=7),
)


def print_tables(single: list[dict[str, Any]], vector: list[dict[str, Any]]) -> None:
    """Print both tables (``-`` where an id has no batched env)."""
    if single:
        print("\nsingle env step (gym.make; medians of alternating repeats, same run):")
        print(format_table(single, SINGLE_COLUMNS))
    if vector:
        print("\nvector envs, env-steps/s (N × vector steps / wall time; random actions):")
        print(format_table(vector, VECTOR_COLUMNS))
