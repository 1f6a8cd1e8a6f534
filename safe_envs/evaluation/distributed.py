"""The evaluation grid as Ray tasks: :func:`run_grid_ray` (``run_grid(..., backend="ray")``).

The grid's runs (:func:`~safe_envs.evaluation.runner.grid_runs`) are cut into chunks of at most
``chunk_size`` consecutive episodes of one cell ``(env, policy, shield)``; each chunk is one Ray task that
calls the serial code it is handed, :func:`~safe_envs.evaluation.runner.run_episodes` (this module is
the executor below the runner: it imports nothing of it, the runner passes its function in). Every
episode is reset with its own seed (env and policy), so the rows are those of the serial backend, in
the same order (``tests/safe_envs/evaluation/test_distributed.py`` compares them); only the wall-clock
entries ``t`` and ``mean_solve_time_s`` differ.

In a worker:

* BLAS and OpenMP are pinned to one thread (``OMP_NUM_THREADS=1`` and friends: in the job's
  ``runtime_env`` of a local instance started here, else in each task's): one task per CPU, no
  oversubscription;
* the task imports :mod:`safe_envs` (Gymnasium's registry is per process: a fresh worker knows no
  ``safe_envs/...`` id until the package registers them).

Connection (``ray.init``): an already initialised Ray is used as it is; otherwise ``address`` (the
``--ray-address`` option), else the ``RAY_ADDRESS`` environment variable, connects to an existing cluster
unchanged (its nodes need ``safe-envs`` installed); with neither, a local instance is started with
``num_cpus`` CPUs (all by default), which puts this checkout on the workers' ``PYTHONPATH`` and is shut
down again at the end. Needs the ``ray`` extra: ``pip install 'safe-envs[ray]'`` (docs/howto/ray.md).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm.auto import tqdm

from safe_envs.core.validation import check_positive_int

if TYPE_CHECKING:
    from safe_envs.evaluation.runner import EpisodeResult, Run

    RunEpisodes = Callable[..., list[tuple[dict[str, Any], EpisodeResult | None]]]

__all__ = ["THREAD_VARS", "chunk_runs", "import_ray", "init_ray", "run_grid_ray", "warm_up"]

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")
"""Environment variables set to ``"1"`` in every worker (one BLAS/OpenMP thread per task)."""

TASKS_PER_CPU = 4
"""Default chunking: about this many tasks per cluster CPU (load balance against per-task overhead)."""


def import_ray() -> Any:
    """The ``ray`` module, or an :class:`ImportError` naming the extra to install."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError(
            "backend='ray' needs Ray: pip install 'safe-envs[ray]' (or pip install ray)"
        ) from exc
    return ray


def chunk_runs(runs: Sequence[Run], chunk_size: int) -> list[list[Run]]:
    """Consecutive runs of one cell ``(env, policy, shield)``, at most ``chunk_size`` per chunk, in order.

    Example:
        >>> runs = [("A", "max", "on", k) for k in range(5)] + [("A", "max", "off", 0)]
        >>> [[r[3] for r in c] for c in chunk_runs(runs, 2)]
        [[0, 1], [2, 3], [4], [0]]
    """
    check_positive_int("chunk_size", chunk_size)
    chunks: list[list[Run]] = []
    for run in runs:
        if chunks and len(chunks[-1]) < chunk_size and chunks[-1][-1][:3] == run[:3]:
            chunks[-1].append(run)
        else:
            chunks.append([run])
    return chunks


def _run_chunk(
    run_episodes: RunEpisodes,
    runs: list[Run],
    solver: str,
    env_kwargs: dict[str, Any] | None,
    record: list[Run],
) -> list[tuple[dict[str, Any], EpisodeResult | None]]:
    """The body of one Ray task: register the envs in this worker, then the serial runner."""
    import safe_envs  # noqa: F401  (registers the safe_envs/... ids in this worker's Gymnasium registry)

    return run_episodes(runs, solver, env_kwargs, record, progress=False)


def init_ray(ray: Any, address: str | None, num_cpus: int | None) -> bool:
    """Connect or start Ray (module docstring: an initialised Ray as it is, else ``address``, else
    ``RAY_ADDRESS``, else a local instance of ``num_cpus`` CPUs); ``True`` when this call started (and so
    must stop) a local instance."""
    if ray.is_initialized():
        return False
    if address is None and not os.environ.get("RAY_ADDRESS"):
        root = str(Path(__file__).resolve().parents[2])  # the checkout holding safe_envs/
        path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
        env_vars = {"PYTHONPATH": path, **dict.fromkeys(THREAD_VARS, "1")}
        ray.init(
            num_cpus=num_cpus,
            include_dashboard=False,
            log_to_driver=False,
            logging_level=logging.WARNING,
            runtime_env={"env_vars": env_vars},
        )
        return True
    ray.init(address=address, log_to_driver=False)
    return False


def _task_runtime_env(ray: Any) -> dict[str, Any]:
    """The task option pinning BLAS to one thread, unless the job's runtime env already does: a task
    ``runtime_env`` that differs from the job's makes Ray start dedicated workers for it (a process
    start and a fresh import per worker), so a local instance started here sets the variables once,
    for the whole job."""
    job = ray.get_runtime_context().runtime_env or {}
    env_vars = job.get("env_vars") or {}
    if all(env_vars.get(k) == "1" for k in THREAD_VARS):
        return {}
    return {"runtime_env": {"env_vars": dict.fromkeys(THREAD_VARS, "1")}}


def run_grid_ray(
    run_episodes: RunEpisodes,
    runs: Sequence[Run],
    solver: str = "auto",
    env_kwargs: dict[str, Any] | None = None,
    record: Sequence[Run] = (),
    progress: bool = True,
    address: str | None = None,
    chunk_size: int | None = None,
    num_cpus: int | None = None,
) -> list[tuple[dict[str, Any], EpisodeResult | None]]:
    """``run_episodes`` of ``runs``, as Ray tasks; same output, same order.

    Args:
        run_episodes: the serial runner each task calls on its chunk,
            :func:`~safe_envs.evaluation.runner.run_episodes` (a module-level function: Ray ships it to
            the workers by reference).
        runs: ``(env, policy, shield, seed)`` tuples (:func:`~safe_envs.evaluation.runner.grid_runs`).
        solver, env_kwargs, record: as in :func:`~safe_envs.evaluation.runner.run_grid`.
        progress: a tqdm bar over finished episodes.
        address: Ray cluster address (``None``: ``RAY_ADDRESS``, else a local instance; module docstring).
        chunk_size: episodes per task; ``None``: ``ceil(len(runs) / (4 · cluster CPUs))``.
        num_cpus: CPUs of a local instance started here (``None``: all); ignored when connecting.
    """
    ray = import_ray()
    started = init_ray(ray, address, num_cpus)
    try:
        if chunk_size is None:
            cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
            chunk_size = max(1, math.ceil(len(runs) / (TASKS_PER_CPU * cpus)))
        chunks = chunk_runs(runs, chunk_size)
        task = ray.remote(num_cpus=1, **_task_runtime_env(ray))(_run_chunk)
        keep = set(record)
        refs = [task.remote(run_episodes, c, solver, env_kwargs, [r for r in c if r in keep]) for c in chunks]
        sizes = {ref: len(c) for ref, c in zip(refs, chunks, strict=True)}
        with tqdm(total=len(runs), desc="episodes", disable=not progress) as bar:
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                bar.update(sum(sizes[ref] for ref in done))
        return [pair for part in ray.get(refs) for pair in part]
    finally:
        if started:
            ray.shutdown()


def _warm() -> int:
    import os

    import safe_envs  # noqa: F401  (the registry, the compiled constraint functions)

    return os.getpid()


def warm_up(ray: Any, num_cpus: int) -> int:
    """Start the workers of a fresh instance and import :mod:`safe_envs` in them (one task per CPU);
    returns how many distinct worker processes answered."""
    task = ray.remote(num_cpus=1, **_task_runtime_env(ray))(_warm)
    return len(set(ray.get([task.remote() for _ in range(num_cpus)])))
