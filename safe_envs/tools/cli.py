"""Console entry points: ``safe-envs-evaluate`` and ``safe-envs-bench``.

``safe-envs-evaluate`` runs env id × policy × shield (off/on) × seeds (:func:`evaluate`) and prints
a table of violation rate (episodes with any true ``h < 0``) and collision rate, each with its
one-sided upper confidence bound (``--confidence``, default 95 %; :mod:`safe_envs.evaluation.stats`),
min h, max penetration, intervention rate, mean correction, relaxed steps and their fraction of all steps,
infeasible steps, success rate, return and shield time (the summary files also hold violating and
collision episode counts, violation steps and, where the episode rows carry a ``deadlock`` flag,
deadlock episodes: :func:`~safe_envs.evaluation.summary.summarise`). ``--out DIR`` writes ``episodes.csv``,
``summary.csv``, ``summary.json`` and, per env, a plot of ``h`` and ``u`` over one episode
(``<env>_trace.png``) and, where the env renders ``rgb_array``, a frame (``<env>_frame.png``).
Policies: :mod:`safe_envs.evaluation.policies`; ``--policies any`` runs the any-policy stress set
(``random max min bangbang adversary``; ``docs/howto/evaluate_any_policy.md``).

``--certify P`` runs each cell until the upper bound on its per-episode violation probability is below
``P`` or a violation refutes it (:mod:`safe_envs.evaluation.certification`; batched where the env
is), and prints one Markdown line per cell (``--out``: ``certify.json``, ``certify.md``).

Example::

    safe-envs-evaluate --envs safe_envs/ACC-v2 --seeds 10 --out results/acc
    safe-envs-evaluate --policies random --shield on --certify 0.001 --env-kwargs '{"lead_profile": "random"}'
    safe-envs-evaluate --envs safe_envs/ActiveSuspension-v2 --policies any --shield on
    safe-envs-evaluate --seeds 100 --executor ray         # Ray tasks (docs/howto/ray.md)
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

import safe_envs
from safe_envs.evaluation.certification import DEFAULT_MAX_EPISODES, CertifyResult, certify
from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.io import write_csv, write_json
from safe_envs.evaluation.plots import plot_trace, save_frame
from safe_envs.evaluation.policies import (
    DEFAULT_POLICIES,
    NEEDS_SHIELD,
    POLICIES,
    POLICY_SETS,
    expand_policies,
    make_policy,
)
from safe_envs.evaluation.runner import (
    EXECUTORS,
    check_env_ids,
    check_env_kwargs,
    check_solver,
    make_run_env,
    run_grid,
)
from safe_envs.evaluation.stats import DEFAULT_CONFIDENCE, check_confidence
from safe_envs.evaluation.summary import EVALUATE_COLUMNS, format_table, summary_rows
from safe_envs.tools import bench
from shields import get_safety_model

__all__ = ["EvalConfig", "bench_main", "evaluate", "evaluate_main", "run_certify"]

BENCH_DESCRIPTION = "CBF shield speed benchmark (ours vs cvxpy reference)"
DESCRIPTION = "Evaluate policies with and without the CBF shield over seeded episodes."


@dataclass(frozen=True)
class EvalConfig:
    """Settings of ``safe-envs-evaluate`` (sequences are stored as tuples; ``envs=("all",)`` means
    every registered env)."""

    envs: tuple[str, ...] = option(
        ("safe_envs/ACC-v2",), "env ids, or 'all' (base ids: the command shields them itself)"
    )
    policies: tuple[str, ...] = option(
        DEFAULT_POLICIES,
        "policies, or the sets 'any' (random max min bangbang adversary), 'attack' (search cem; "
        "needs --shield on) and 'all'",
        choices=(*POLICIES, *POLICY_SETS),
    )
    shield: tuple[str, ...] = option(("off", "on"), "shield settings", choices=("on", "off"))
    seeds: int = option(10, "episodes per combination (seeds seed0…)")
    seed0: int = option(0, "first seed")
    solver: str = option("auto", "QP backend: auto, native, daqp, quadprog, proxsuite, qpsolvers:<name>")
    env_kwargs: dict[str, Any] = field(
        default_factory=dict, metadata={"help": "JSON dict of constructor arguments for every env"}
    )
    out: str | None = option(None, "directory for CSV/JSON and plots")
    progress: bool = option(True, "show a progress bar", off="hide the progress bar")
    confidence: float = option(
        DEFAULT_CONFIDENCE, "confidence of the upper bounds on the violation and collision probabilities"
    )
    # certify mode (safe_envs.evaluation.certification): run each cell until its bound is below P
    certify: float | None = option(
        None,
        "certify mode: run each env × policy × shield cell on seeds seed0, seed0+1, … until the upper "
        "bound on the per-episode violation probability is below P (certified) or a violation happens "
        "(refuted); --seeds is not used",
    )
    max_episodes: int = option(DEFAULT_MAX_EPISODES, "certify mode: episodes per cell at most")
    batch_size: int = option(
        1000, "certify mode: sub-envs per batch where the env is natively batched (1: every episode serially)"
    )
    # distributed evaluation (docs/howto/ray.md): one block, read by evaluate()'s run_grid call
    executor: str = option("serial", "where episodes run: this process, or Ray tasks", choices=EXECUTORS)
    ray_address: str | None = option(
        None, "Ray cluster to connect to (default: RAY_ADDRESS, else a local instance); needs --executor ray"
    )
    backend: str | None = option(None, "deprecated alias of --executor", choices=EXECUTORS)

    def __post_init__(self) -> None:
        if self.backend is not None:
            warnings.warn(
                "EvalConfig.backend (--backend) is deprecated; use executor (--executor)",
                DeprecationWarning,
                stacklevel=3,
            )
            object.__setattr__(self, "executor", self.backend)
        for name in ("envs", "policies", "shield"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.envs == ("all",):
            object.__setattr__(self, "envs", tuple(sorted(safe_envs.ENV_IDS)))
        check_env_ids(self.envs)  # registered, and not a shielded twin (it would be shielded twice)
        object.__setattr__(self, "policies", expand_policies(self.policies))
        bad = [s for s in self.shield if s not in ("on", "off")]
        if bad:
            raise ValueError(f"shield must be 'on' and/or 'off', got {bad}")
        attackers = [p for p in self.policies if p in NEEDS_SHIELD]
        if attackers and "off" in self.shield:
            raise ValueError(
                f"policies {attackers} search through the shield and have no shield-off run: "
                "give --shield on (or run them separately from the shield-off rows)"
            )
        if self.seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {self.seeds}")
        check_env_kwargs(self.envs, self.env_kwargs)
        check_solver(self.solver)
        check_confidence(self.confidence)
        if self.certify is not None:
            if isinstance(self.certify, bool) or not isinstance(self.certify, int | float):
                raise TypeError(f"certify must be a probability in (0, 1), got {self.certify!r}")
            if not 0.0 < self.certify < 1.0:
                raise ValueError(
                    f"certify must be a per-episode violation probability in (0, 1) (e.g. 0.01), "
                    f"got {self.certify!r}"
                )
            if self.executor != "serial":
                raise ValueError(
                    f"certify runs in this process: executor must be 'serial', got {self.executor!r}"
                )
        for name in ("max_episodes", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor must be one of {EXECUTORS}, got {self.executor!r}")
        if self.ray_address is not None and self.executor != "ray":
            raise ValueError(f"ray_address={self.ray_address!r} needs executor 'ray', got {self.executor!r}")


def evaluate(cfg: EvalConfig) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Run every combination of ``cfg``; return (per-episode rows, summary rows); write ``cfg.out``."""
    seeds = [cfg.seed0 + k for k in range(cfg.seeds)]
    plot_policy = "max" if "max" in cfg.policies else cfg.policies[0]
    record = [(e, plot_policy, s, cfg.seed0) for e in cfg.envs for s in cfg.shield] if cfg.out else []
    grid = run_grid(
        cfg.envs,
        cfg.policies,
        cfg.shield,
        seeds,
        cfg.solver,
        cfg.env_kwargs,
        record,
        cfg.progress,
        executor=cfg.executor,
        ray_address=cfg.ray_address,
    )
    summary = summary_rows(grid.rows, ("env", "policy", "shield"), cfg.confidence)
    if cfg.out is not None:
        out = Path(cfg.out)
        out.mkdir(parents=True, exist_ok=True)
        write_csv(out / "episodes.csv", grid.rows)
        write_csv(out / "summary.csv", summary)
        write_json(out / "summary.json", {"config": asdict(cfg), "summary": summary})
        for env_id in cfg.envs:
            traces = {
                f"{policy}, shield {shield}": res.trace()
                for (e, policy, shield, _), res in grid.recorded.items()
                if e == env_id
            }
            slug = env_id.split("/")[-1]
            probe = gym.make(env_id, **cfg.env_kwargs)
            names = get_safety_model(probe).barrier_names
            probe.close()
            plot_trace(out / f"{slug}_trace.png", env_id, traces, names)
            frame = render_frame(env_id, cfg)
            if frame is not None:
                save_frame(out / f"{slug}_frame.png", frame)
    return grid.rows, summary


def run_certify(cfg: EvalConfig) -> list[CertifyResult]:
    """Certify mode: :func:`~safe_envs.evaluation.certification.certify` for every env × policy ×
    shield cell of ``cfg`` (target ``cfg.certify``); write ``cfg.out/certify.json`` (config and
    results) and ``certify.md`` (one line per cell)."""
    if cfg.certify is None:
        raise ValueError("run_certify needs cfg.certify, the probability to certify, got None")
    results = [
        certify(
            env_id,
            policy,
            cfg.certify,
            shield=shield == "on",
            confidence=cfg.confidence,
            first_seed=cfg.seed0,
            max_episodes=cfg.max_episodes,
            solver=cfg.solver,
            env_kwargs=cfg.env_kwargs,
            batch_size=cfg.batch_size,
            progress=cfg.progress,
        )
        for env_id in cfg.envs
        for policy in cfg.policies
        for shield in cfg.shield
    ]
    if cfg.out is not None:
        out = Path(cfg.out)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "certify.json", {"config": asdict(cfg), "results": [r.to_dict() for r in results]})
        (out / "certify.md").write_text("".join(r.markdown() + "\n" for r in results))
    return results


def render_frame(env_id: str, cfg: EvalConfig, steps: int = 20) -> Any:
    """One ``rgb_array`` frame of the shielded nominal policy after ``steps`` steps (``None`` if the
    env does not render ``rgb_array``)."""
    entry = gym.spec(env_id).entry_point
    creator = gym.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry
    if "rgb_array" not in getattr(creator, "metadata", {}).get("render_modes", []):
        return None
    env = make_run_env(env_id, True, cfg.solver, cfg.env_kwargs, render=True)
    policy = make_policy("nominal", env.action_space, cfg.seed0)
    obs, info = env.reset(seed=cfg.seed0)
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(policy(obs, info))
        if term or trunc:
            break
    frame = env.render()
    env.close()
    return frame


def check_envs_build(env_ids: Sequence[str], env_kwargs: dict[str, Any], name: str = "env_kwargs") -> None:
    """Build each env once with ``env_kwargs``: a value it refuses (``duration_s=-1``) becomes one
    ``ValueError`` naming the env, before any episode runs (a command's ``parse_config`` check)."""
    for env_id in env_ids:
        try:
            gym.make(env_id, **env_kwargs).close()
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} {env_kwargs}: {env_id} refuses them: {exc}") from None


def evaluate_main(argv: Sequence[str] | None = None) -> None:
    """``safe-envs-evaluate``: parse the options, run :func:`evaluate`, print the table. Bad options
    (a shielded twin id, an unknown env argument or solver, a value an env refuses) exit with a
    one-line usage error (status 2)."""
    cfg = parse_config(
        EvalConfig, argv, description=DESCRIPTION, check=lambda c: check_envs_build(c.envs, c.env_kwargs)
    )
    if cfg.certify is not None:
        for result in run_certify(cfg):
            print(result.markdown())
        if cfg.out:
            print(f"\nwrote {cfg.out}/certify.json and certify.md")
        return
    _, summary = evaluate(cfg)
    print(format_table(summary, EVALUATE_COLUMNS))
    if cfg.out:
        print(f"\nwrote {cfg.out}/episodes.csv, summary.csv, summary.json and plots")


def bench_main(argv: Sequence[str] | None = None) -> None:
    """``safe-envs-bench``: the shield speed benchmark (:mod:`safe_envs.tools.bench`)."""
    bench.run(parse_config(bench.BenchConfig, argv, description=BENCH_DESCRIPTION))
