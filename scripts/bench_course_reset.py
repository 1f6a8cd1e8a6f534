"""Reset time of the batched ``TractorTrailerCourse-v2``: the batched course generator against a loop.

Example::

    OMP_NUM_THREADS=1 python -m scripts.bench_course_reset --num-envs 256 --repeats 3
    OMP_NUM_THREADS=1 python -m scripts.bench_course_reset --num-envs 32 --rollout-steps 2000 --duration-s 10

A ``"course"`` reset draws one procedural course per sub-env (:func:`safe_envs.tractor_trailer.courses.
random_course`: a steering program, its reference integrated with the plant model, obstacles and a
checked corridor; rejected tries are drawn again). Timed in one process, CPU time, the two interleaved
``--repeats`` times (median reported):

* ``loop``: ``random_course`` once per sub-env, one after the other (what the batched env's reset did
  before the generator was batched);
* ``batched``: :func:`~safe_envs.tractor_trailer.courses.random_courses` over all sub-envs (the
  reference plants integrated side by side), what ``TractorTrailerVectorEnv.reset`` calls now;
* ``reset``: the whole ``TractorTrailerVectorEnv(N, scenario="course").reset(seed=…)``.

Both generators get generators seeded ``seed, seed + 1, …`` and give the same courses
(``tests/safe_envs/test_tractor_trailer.py``).

With ``--rollout-steps K`` it times instead what RL training meets: ``K`` steps of
``gym.make_vec("safe_envs/TractorTrailerCourse-v2", N, vectorization_mode="vector_entry_point",
nominal_info=False, duration_s=…)`` under random actions (``action_space.seed(seed)``) after
``reset(seed=seed)``, the sub-envs autoresetting one or a few at a time (collisions end episodes early);
it prints the CPU and wall time, the episode ends and a checksum of the observations (equal checksums:
equal trajectories, e.g. before and after a change to the reset).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from safe_envs.evaluation.config import option, parse_config
from safe_envs.tractor_trailer.courses import random_course, random_courses
from safe_envs.tractor_trailer.vector import TractorTrailerVectorEnv


@dataclass(frozen=True)
class Args:
    num_envs: int = option(256, "sub-envs N (one course each)")
    repeats: int = option(3, "interleaved repetitions (median reported)")
    seed: int = option(100000, "first seed")
    n_obstacles: int = option(8, "obstacles per course")
    rollout_steps: int = option(0, "if > 0: time this many batched steps with autoresets instead")
    duration_s: float = option(10.0, "episode length of the rollout, s")


def _cpu(fn) -> float:
    t = time.process_time()
    fn()
    return time.process_time() - t


def rollout(args: Args) -> None:
    """``--rollout-steps``: batched steps with autoresets (module docstring)."""
    import os

    import safe_envs  # noqa: F401  (registers the ids)

    env = gym.make_vec(
        "safe_envs/TractorTrailerCourse-v2",
        num_envs=args.num_envs,
        vectorization_mode="vector_entry_point",
        nominal_info=False,
        duration_s=args.duration_s,
        n_obstacles=args.n_obstacles,
    )
    env.action_space.seed(args.seed)
    c0, w0 = time.process_time(), time.perf_counter()
    obs, _ = env.reset(seed=args.seed)
    ends, checksum = 0, 0.0
    for _ in range(args.rollout_steps):
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        ends += int(np.sum(term | trunc))
        checksum += float(np.sum(obs[:, :4]))
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    env.close()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"N = {args.num_envs}, {args.rollout_steps} steps, duration_s = {args.duration_s:g}: "
        f"{ends} episode ends, CPU {cpu:.1f} s, wall {wall:.1f} s (load {load:.1f}), checksum {checksum!r}"
    )


def main(argv: list[str] | None = None) -> None:
    args = parse_config(Args, argv, description=__doc__)
    if args.rollout_steps > 0:
        rollout(args)
        return
    n, k = args.num_envs, args.n_obstacles
    seeds: list[int | None] = [args.seed + i for i in range(n)]
    venv = TractorTrailerVectorEnv(n, scenario="course", n_obstacles=k)
    times: dict[str, list[float]] = {"loop": [], "batched": [], "reset": []}
    for r in range(args.repeats):
        times["loop"].append(
            _cpu(lambda: [random_course(np.random.default_rng(s), "multi", k) for s in seeds])
        )
        times["batched"].append(
            _cpu(lambda: random_courses([np.random.default_rng(s) for s in seeds], "multi", k))
        )
        times["reset"].append(_cpu(lambda: venv.reset(seed=seeds)))
        print(
            f"repeat {r + 1}/{args.repeats}: " + ", ".join(f"{key} {v[-1]:.2f} s" for key, v in times.items())
        )
    med = {key: statistics.median(v) for key, v in times.items()}
    print(f"\nN = {n}, {k} obstacles, CPU time, median of {args.repeats}:")
    print("| generator | s | per course, ms | loop / this |")
    print("|---|---|---|---|")
    for key in ("loop", "batched", "reset"):
        print(f"| {key} | {med[key]:.2f} | {1e3 * med[key] / n:.1f} | {med['loop'] / med[key]:.1f}× |")
    venv.close()


if __name__ == "__main__":
    main()
