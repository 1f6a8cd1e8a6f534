"""The any-policy evaluation: every stress policy under the shield, on every env family.

A CBF-QP shield whose model is exact (or whose model error is bounded and covered by a robust
margin) and whose QP stays feasible keeps *any* policy's closed loop in the safe set (Ames et al.
2019, "Control barrier functions: theory and applications"; T Theorem 3.2, T Sec. 3.3.3, T Ch. 4 for
several barriers of high relative degree). This script measures that promise: the policies
``random max min bangbang adversary`` (:data:`safe_envs.evaluation.POLICY_SETS` ``["any"]``;
definitions in :mod:`safe_envs.evaluation.policies` and ``docs/howto/evaluate_any_policy.md``) on

========================= ==========================================================================
``acc-constant``          ``ACC-v2``, constant-speed lead (``lead_profile="constant"``)
``acc-random``            ``ACC-v2``, seeded lead braking/accelerating events (``lead_profile="random"``)
``acc-highway``           ``ACCHighway-v0`` (highway-env traffic, cut-ins)
``suspension-bump``       ``ActiveSuspension-v2``, cosine bump (``road="bump"``)
``suspension-iso``        ``ActiveSuspension-v2``, ISO 8608 class-D road (``road="iso"``)
``tt-turn``               ``TractorTrailerTurn-v2`` (T Sec. 4.6.1)
``tt-clutter``            ``TractorTrailerClutter-v2`` (T Sec. 4.6.2)
``tt-course``             ``TractorTrailerCourse-v2``
``quadrotor-ideal``       ``QuadrotorVIO-v2`` with ``ideal=True`` (true state, no wind, no delay or lag)
========================= ==========================================================================

``--episodes N`` seeded episodes per env and policy (seeds ``first_seed … first_seed + N − 1``, the
same seeds for every policy), ``--tractor-episodes M`` for the slower tractor-trailer and highway
envs, ``--attacker-episodes A`` for the attackers (``--policies attack``: ``search cem``,
:mod:`safe_envs.evaluation.attackers`) on those slow envs (the attackers plan every step; they run under
the shield only). Episodes run through the evaluation library (:func:`safe_envs.evaluation.make_run_env`,
:func:`safe_envs.evaluation.run_episode`) in tasks of ``--chunk`` episodes; ``--workers W`` runs the
tasks in ``W`` spawned processes (BLAS pinned to one thread). A task's episodes do not depend on
which process runs it, and the rows are put back in task order, so the results equal the serial
run's (except wall and solve times).

Prints the estimated run time, a progress bar and the Markdown table (env, policy, shield, episodes,
violating episodes and the one-sided ``--confidence`` (95 %) Clopper–Pearson upper bound on the
per-episode violation probability, violation steps, collision episodes and their bound, max
penetration, relaxed % of all steps, intervention rate, success rate, deadlock episodes where the env
reports ``info["deadlock"]``), and writes ``DIR/any_policy.json`` (configuration, summary and
episode rows), ``any_policy.csv`` (summary), ``any_policy_episodes.csv``, ``any_policy.md`` (the
table) and ``any_policy.png`` (heat maps of the violating-episode fraction and the relaxed fraction
per env × policy)::

    OMP_NUM_THREADS=1 .venv/bin/python -m scripts.reproduce_any_policy --out runs/any_policy --workers 2
    .venv/bin/python -m scripts.reproduce_any_policy --out /tmp/ap --episodes 5 --tractor-episodes 3 \\
        --first-seed 100000 --envs acc-random suspension-bump
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym
from tqdm.auto import tqdm

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.io import write_csv, write_json
from safe_envs.evaluation.plots import plot_heatmaps
from safe_envs.evaluation.policies import NEEDS_ENV, NEEDS_SHIELD, POLICIES, POLICY_SETS, expand_policies
from safe_envs.evaluation.runner import STATS_KEY, make_run_env, run_episode
from safe_envs.evaluation.stats import DEFAULT_CONFIDENCE, check_confidence
from safe_envs.evaluation.summary import ANY_POLICY_COLUMNS, format_table, summary_rows

BLAS_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass(frozen=True)
class EnvCase:
    """One row group of the matrix.

    Attributes:
        env_id: the registered id.
        kwargs: constructor arguments.
        slow: whether ``--tractor-episodes`` (not ``--episodes``) sets its episode count.
        est_s: wall time of one shielded episode (s, one core of the development machine, the
            ``max`` and ``adversary`` policies at the default settings): the run-time estimate.
    """

    env_id: str
    kwargs: dict[str, Any]
    slow: bool
    est_s: float


ENVS: dict[str, EnvCase] = {
    "acc-constant": EnvCase("safe_envs/ACC-v2", {"lead_profile": "constant"}, False, 0.15),
    "acc-random": EnvCase("safe_envs/ACC-v2", {"lead_profile": "random"}, False, 0.17),
    "acc-highway": EnvCase("safe_envs/ACCHighway-v0", {}, True, 5.3),
    "suspension-bump": EnvCase("safe_envs/ActiveSuspension-v2", {"road": "bump"}, False, 0.18),
    "suspension-iso": EnvCase("safe_envs/ActiveSuspension-v2", {"road": "iso"}, False, 0.7),
    "tt-turn": EnvCase("safe_envs/TractorTrailerTurn-v2", {}, True, 0.2),
    "tt-clutter": EnvCase("safe_envs/TractorTrailerClutter-v2", {}, True, 0.35),
    "tt-course": EnvCase("safe_envs/TractorTrailerCourse-v2", {}, True, 0.45),
    "quadrotor-ideal": EnvCase("safe_envs/QuadrotorVIO-v2", {"ideal": True}, False, 0.35),
}
"""The env cases, by the name ``--envs`` takes."""

ATTACK_COST = {"search": 5.0, "cem": 40.0}
"""Rough cost of an attacker's episode relative to a stress policy's, for the run-time estimate only: the
attackers' planning CPU time per step (``python -m scripts.attack_findings``: ``search`` 0.9 ms on ACC-v2
and 1.3 ms on TractorTrailerClutter-v2, ``cem`` 8 ms on ACC-v2) against the stress policies' whole step
(about 0.15 ms on ACC-v2, 1 ms on the tractor-trailer: :attr:`EnvCase.est_s` over the episode length)."""

TIMING_KEYS = ("t", "mean_solve_time_s")
"""Episode-row keys that are wall-clock measurements (the only ones a rerun changes)."""


@dataclass(frozen=True)
class Args:
    out: str = option("runs/any_policy", "output directory")
    episodes: int = option(100, "episodes per env and policy (seeds first_seed…)")
    tractor_episodes: int = option(30, "episodes per policy on the tractor-trailer and highway envs")
    attacker_episodes: int | None = option(
        None,
        "episodes of the attackers (search, cem, rl_attack) on those slow envs (default: --tractor-episodes)",
    )
    first_seed: int = option(0, "first seed (develop on seeds >= 100000; report from 0)")
    envs: tuple[str, ...] = option(tuple(ENVS), "env cases", choices=tuple(ENVS))
    policies: tuple[str, ...] = option(("any",), "policies or policy sets", choices=(*POLICIES, *POLICY_SETS))
    shield: tuple[str, ...] = option(
        ("on",), "shield settings ('off' adds the unshielded baseline)", choices=("on", "off")
    )
    solver: str = option("auto", "QP backend: auto, native, daqp, quadprog, proxsuite, qpsolvers:<name>")
    workers: int = option(1, "processes (BLAS pinned to one thread each); 1 runs in this process")
    chunk: int = option(10, "episodes per task (one env built per task); does not change the results")
    progress: bool = option(True, "show a progress bar")
    confidence: float = option(
        DEFAULT_CONFIDENCE, "confidence of the upper bounds on the violation and collision probabilities"
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "envs", tuple(dict.fromkeys(self.envs)))
        object.__setattr__(self, "policies", expand_policies(tuple(self.policies)))
        object.__setattr__(self, "shield", tuple(dict.fromkeys(self.shield)))
        unknown = [e for e in self.envs if e not in ENVS]
        if unknown:
            raise ValueError(f"unknown env cases {unknown}; choose from {list(ENVS)}")
        bad = [s for s in self.shield if s not in ("on", "off")]
        if bad:
            raise ValueError(f"shield must be 'on' and/or 'off', got {bad}")
        for name in ("episodes", "tractor_episodes", "workers", "chunk"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        check_confidence(self.confidence)
        if self.attacker_episodes is not None and self.attacker_episodes < 1:
            raise ValueError(f"attacker_episodes must be >= 1, got {self.attacker_episodes}")
        attackers = [p for p in self.policies if p in NEEDS_SHIELD]
        if attackers and "off" in self.shield:
            raise ValueError(f"policies {attackers} search through the shield: they need shield 'on' only")
        if not (self.envs and self.policies and self.shield):
            raise ValueError("envs, policies and shield must each name at least one entry")

    def n_episodes(self, case: str, policy: str | None = None) -> int:
        """Episodes per shield setting of the env case ``case`` and ``policy`` (``--attacker-episodes``
        for an attacker on a slow case, when given)."""
        if not ENVS[case].slow:
            return self.episodes
        if policy in NEEDS_SHIELD | NEEDS_ENV and self.attacker_episodes is not None:
            return self.attacker_episodes
        return self.tractor_episodes


Task = tuple[int, str, str, str, tuple[int, ...], str]
"""``(index, env case, policy, shield, seeds, solver)``."""


class RecordDeadlock(gym.Wrapper):
    """Adds ``deadlock`` (any step with a true ``info["deadlock"]``) to the episode statistics in
    ``info[STATS_KEY]`` at the episode's end, when the env reports the key at all (otherwise the rows
    carry no ``deadlock`` and the table's cell stays blank). Sits outside
    :class:`shields.RecordSafetyStatistics`; leaves a ``deadlock`` the statistics already hold."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._seen = False
        self._any = False

    def _observe(self, info: dict[str, Any]) -> None:
        if "deadlock" in info:
            self._seen = True
            self._any = self._any or bool(info["deadlock"])

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._seen = self._any = False
        obs, info = self.env.reset(**kwargs)
        self._observe(info)
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._observe(info)
        stats = info.get(STATS_KEY)
        if (terminated or truncated) and self._seen and isinstance(stats, dict) and "deadlock" not in stats:
            info = {**info, STATS_KEY: {**stats, "deadlock": self._any}}
        return obs, reward, terminated, truncated, info


def run_task(task: Task) -> tuple[int, list[dict[str, Any]]]:
    """The episodes of one task, one row each: ``env`` (case name), ``policy``, ``shield``, ``seed``
    and the episode statistics (``shields.RecordSafetyStatistics``, plus ``deadlock`` where reported)."""
    index, case, policy, shield, seeds, solver = task
    spec = ENVS[case]
    env = RecordDeadlock(make_run_env(spec.env_id, shield == "on", solver, spec.kwargs))
    rows = []
    try:
        for seed in seeds:
            stats = run_episode(env, policy, seed).stats
            if stats is None:  # pragma: no cover - make_run_env always records
                raise RuntimeError(f"no episode statistics in info[{STATS_KEY!r}] for {task}")
            rows.append({"env": case, "policy": policy, "shield": shield, "seed": seed, **stats})
    finally:
        env.close()
    return index, rows


def make_tasks(args: Args) -> list[Task]:
    """Every (env case, policy, shield) in that nesting order, its seeds cut into chunks of
    ``args.chunk``."""
    tasks: list[Task] = []
    for case in args.envs:
        for policy in args.policies:
            seeds = [args.first_seed + k for k in range(args.n_episodes(case, policy))]
            for shield in args.shield:
                for start in range(0, len(seeds), args.chunk):
                    chunk = tuple(seeds[start : start + args.chunk])
                    tasks.append((len(tasks), case, policy, shield, chunk, args.solver))
    return tasks


def estimate_s(args: Args) -> float:
    """Estimated wall time of the run (s): :attr:`EnvCase.est_s` per episode, over the workers."""
    one_core = sum(
        ENVS[case].est_s * args.n_episodes(case, p) * ATTACK_COST.get(p, 1.0) * len(args.shield)
        for case in args.envs
        for p in args.policies
    )
    return one_core / min(args.workers, len(make_tasks(args)))


def _pin_blas() -> None:
    for var in BLAS_VARS:
        os.environ[var] = "1"


def run_tasks(tasks: Sequence[Task], workers: int, progress: bool) -> list[dict[str, Any]]:
    """Run ``tasks`` in this process (``workers == 1``) or in ``workers`` spawned processes; the rows in
    task order whatever the order the tasks finish in."""
    results: dict[int, list[dict[str, Any]]] = {}
    bar = tqdm(total=sum(len(t[4]) for t in tasks), desc="episodes", unit="ep", disable=not progress)
    pool = None
    try:
        if workers == 1:
            done: Any = map(run_task, tasks)
        else:
            for var in BLAS_VARS:  # inherited by the spawned workers before numpy loads
                os.environ.setdefault(var, "1")
            pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_pin_blas)
            done = pool.imap_unordered(run_task, tasks)
        for index, rows in done:
            results[index] = rows
            bar.update(len(rows))
    finally:
        bar.close()
        if pool is not None:
            pool.close()
            pool.join()
    return [row for index in sorted(results) for row in results[index]]


def _union_keys(rows: Sequence[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(k for r in rows for k in r))


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Run the matrix of ``argv`` (see the module docstring); returns the summary rows."""
    args = parse_config(Args, argv, description=__doc__)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = make_tasks(args)
    n = sum(len(t[4]) for t in tasks)
    est = estimate_s(args)
    print(
        f"{n} episodes ({len(args.envs)} envs × {len(args.policies)} policies × shield {'/'.join(args.shield)}) "
        f"in {len(tasks)} tasks on {args.workers} worker(s); estimated {est / 60:.1f} min "
        "(per-episode costs of the development machine)",
        flush=True,
    )
    episodes = run_tasks(tasks, args.workers, args.progress)
    summary = summary_rows(episodes, ("env", "policy", "shield"), args.confidence)
    table = format_table(summary, ANY_POLICY_COLUMNS, style="markdown")
    print(f"\n## Any-policy evaluation (seeds {args.first_seed}…)\n\n{table}")
    print(
        f"\np ≤: one-sided {args.confidence:.0%} Clopper–Pearson upper bounds on the per-episode probability"
    )
    config = {
        **asdict(args),
        "env_cases": {c: {"env_id": ENVS[c].env_id, "kwargs": ENVS[c].kwargs} for c in args.envs},
    }
    write_json(out / "any_policy.json", {"config": config, "summary": summary, "episodes": episodes})
    write_csv(out / "any_policy.csv", summary, _union_keys(summary))
    write_csv(out / "any_policy_episodes.csv", episodes, _union_keys(episodes))
    (out / "any_policy.md").write_text(table + "\n")
    shielded = [r for r in summary if r["shield"] == "on"] or summary
    plot_heatmaps(
        out / "any_policy.png",
        shielded,
        {"violation_rate": "violating episodes (fraction)", "relaxed_fraction": "relaxed steps (fraction)"},
        title=f"any-policy evaluation, shield {shielded[0]['shield']}",
    )
    print(f"\nwrote {out}/any_policy.json, .csv, _episodes.csv, .md and .png", file=sys.stdout)
    return summary


if __name__ == "__main__":
    main()
