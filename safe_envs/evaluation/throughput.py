"""Env throughput: single step, ``SyncVectorEnv`` and natively batched env, bare and shielded, in one run.

What ``safe-envs-bench`` prints after the shield tables (``docs/howto/benchmarks.md``):

* **single step** — µs per ``env.step`` of ``gym.make(id)`` and of ``CBFShield(gym.make(id))``, next to
  ``gym.make("Pendulum-v1")`` (Gymnasium's cheapest classic-control env, the same wrappers from
  ``gym.make``) timed in the same process, alternating, several repeats, medians;
* **vector** — env-steps/s (``N`` × vector steps / wall time) of ``gym.make_vec(id, N, "sync")`` (``N``
  single envs) and of the natively batched env (``vectorization_mode="vector_entry_point"``, where the id
  registers one; :mod:`safe_envs.core.vector`), each bare and under :class:`shields.VectorCBFShield`
  (one batched constraint build and QP solve per step for both), and the batched/sync ratio.

Actions are uniform random in the action box (seeded), a finished episode is reset (the vector envs
autoreset), timing starts after a warm-up. Wall-clock numbers on a shared machine are noisy: medians of
alternating repeats, the reference timed beside ours.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.evaluation.summary import Column, format_table
from shields import CBFShield, VectorCBFShield

__all__ = [
    "DEFAULT_ENVS",
    "REFERENCE",
    "SINGLE_COLUMNS",
    "VECTOR_COLUMNS",
    "has_native_vector",
    "make_vector",
    "print_tables",
    "single_step_table",
    "single_step_us",
    "steps_per_second",
    "vector_table",
]

REFERENCE = "Pendulum-v1"
DEFAULT_ENVS = (
    "safe_envs/ACC-v1",
    "safe_envs/ACCSwitching-v0",
    "safe_envs/ActiveSuspension-v1",
    "safe_envs/QuadrotorVIO-v1",
    "safe_envs/TractorTrailerCourse-v1",
)
"""One env per family (``ACCHighway-v0`` needs the ``highway`` extra and is not batched)."""


def _box_actions(space: gym.spaces.Space, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(f"the throughput benchmark needs a Box action space, got {space!r}")
    low, high = np.broadcast_to(space.low, space.shape), np.broadcast_to(space.high, space.shape)
    return rng.uniform(low, high, (*shape, *space.shape)).astype(space.dtype)


def single_step_us(env: gym.Env, steps: int, seed: int) -> float:
    """Mean µs per ``env.step`` over ``steps`` random-action steps (resets on episode ends not counted)."""
    rng = np.random.default_rng(seed)
    actions = _box_actions(env.action_space, (steps,), rng)
    env.reset(seed=seed)
    total = 0.0
    for a in actions:
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(a)
        total += time.perf_counter() - t0
        if term or trunc:
            env.reset()
    return total / steps * 1e6


def _check_positive(**values: int) -> None:
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"{name} must be an int >= 1, got {value!r}")


def single_step_table(
    env_ids: Sequence[str],
    *,
    steps: int = 2000,
    repeats: int = 5,
    seed: int = 100000,
    env_kwargs: dict[str, dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Per env: median µs per step bare and shielded, and Pendulum-v1's, over ``repeats`` alternating
    rounds of ``steps`` steps each (after one warm-up round of ``steps // 4``); ratios to Pendulum."""
    _check_positive(steps=steps, repeats=repeats)
    kwargs = env_kwargs or {}
    envs: dict[str, gym.Env] = {REFERENCE: gym.make(REFERENCE)}
    for env_id in env_ids:
        kw = kwargs.get(env_id, {})
        envs[f"{env_id}|off"] = gym.make(env_id, **kw)
        envs[f"{env_id}|on"] = CBFShield(gym.make(env_id, **kw))
    times: dict[str, list[float]] = {name: [] for name in envs}
    for env in envs.values():  # warm-up: compilation, caches
        single_step_us(env, max(steps // 4, 1), seed)
    for r in range(repeats):
        for name, env in envs.items():
            times[name].append(single_step_us(env, steps, seed + r))
    for env in envs.values():
        env.close()
    ref = float(np.median(times[REFERENCE]))
    rows = []
    for env_id in env_ids:
        off, on = float(np.median(times[f"{env_id}|off"])), float(np.median(times[f"{env_id}|on"]))
        rows.append(
            {
                "env": env_id.removeprefix("safe_envs/"),
                "reference_us": ref,
                "bare_us": off,
                "shielded_us": on,
                "bare_ratio": off / ref,
                "shielded_ratio": on / ref,
            }
        )
    return rows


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
) -> list[dict[str, Any]]:
    """Per env and ``N`` in ``sizes``: env-steps/s of the ``SyncVectorEnv`` (``sync_bare``,
    ``sync_shielded``) and of the natively batched env (``native_*``, absent where the id registers
    none), and the ratios batched/sync (``ratio_*``)."""
    _check_positive(steps=steps, sync_steps=sync_steps)
    kwargs = env_kwargs or {}
    rows = []
    for env_id in env_ids:
        for n in sizes:
            _check_positive(num_envs=n)
            row: dict[str, Any] = {"env": env_id.removeprefix("safe_envs/"), "N": int(n)}
            for shield in (False, True):
                tag = "shielded" if shield else "bare"
                for native, k in ((False, sync_steps), (True, steps)):
                    key = f"{'native' if native else 'sync'}_{tag}"
                    if native and not has_native_vector(env_id):
                        continue  # no batched env: no entry ("-" in the table)
                    env = make_vector(env_id, n, native, shield, **kwargs.get(env_id, {}))
                    row[key] = steps_per_second(env, k, warmup, seed)
                    env.close()
                if f"native_{tag}" in row:
                    row[f"ratio_{tag}"] = row[f"native_{tag}"] / row[f"sync_{tag}"]
            rows.append(row)
            if progress is not None:
                progress(f"  {row['env']} N={n}: done")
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
