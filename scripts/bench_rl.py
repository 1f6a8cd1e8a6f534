"""RL under the shield on every env family: SAC (and PPO on ACC) without a shield, under the shield,
and under the shield with an intervention penalty (``docs/rl_benchmark.md``).

Example::

    OMP_NUM_THREADS=1 python -m scripts.bench_rl --out results/bench_rl          # the reported run
    python -m scripts.bench_rl --quick --out /tmp/bench_rl_quick                  # smoke run, ~2 min
    python -m scripts.bench_rl --envs acc --algos sac ppo --steps 5000 --settings off shield

Each run trains one SB3 agent (:func:`agents.rl.make_agent`) on the training stack
``RecordSafetyStatistics(Monitor(CBFShield(gym.make(env))))`` (:func:`agents.rl.make_training_env`;
setting ``off`` drops the shield, ``shield+penalty`` passes ``CBFShield(intervention_penalty=p)``, a
reward penalty of ``p`` per unit of ``‖applied − requested‖`` in action units). Off-policy learners
store the applied action (:func:`agents.rl.store_applied_actions`). Reported per run:

* training: episodes, violating episodes and violation steps (the finished training episodes' safety
  statistics, ``shields.RecordSafetyStatistics``), the mean env return of the last ``--last-k``
  episodes (the env's own reward: the penalty added back), and the intervention rate (fraction of all
  training steps on which the shield changed the action);
* evaluation: the deterministic policy on ``--eval-episodes`` held-out seeds (``--eval-seed`` …), with
  the shield on and with it removed: mean return, violating episodes, violation steps;
* wall time (training and evaluation, s).

With ``--references`` (default) the env's nominal controller and a uniform random policy are
evaluated on the same seeds, shield on and off, as yardsticks for "did it learn".

Writes into ``--out``: ``bench_rl.json`` (configuration, rows, every training episode),
``bench_rl.csv`` (rows), ``bench_rl.md`` (the table, printed too) and, with matplotlib (the ``plot``
extra), ``rl_<env>.png``: episode return and cumulative violating episodes against env steps, one line
per algorithm and setting. Torch and BLAS run on one thread (tiny MLPs are fastest so).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # before numpy loads
    os.environ.setdefault(_var, "1")

import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from dataclasses import asdict, dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

import safe_envs  # noqa: E402, F401  (registers the envs)
from agents.rl import (  # noqa: E402
    ALGOS,
    TrainingLog,
    evaluate_agent,
    learn_recording,
    make_agent,
    make_training_env,
)
from safe_envs.evaluation.config import option, parse_config  # noqa: E402
from safe_envs.evaluation.io import write_csv, write_json  # noqa: E402
from safe_envs.evaluation.runner import make_run_env, run_episode  # noqa: E402
from safe_envs.evaluation.summary import Column, format_table, general  # noqa: E402

SETTINGS = ("off", "shield", "shield+penalty")
"""Training settings: no shield, the CBF shield, the shield with an intervention penalty."""


@dataclass(frozen=True)
class EnvCase:
    """One env of the benchmark.

    Attributes:
        env_id: the registered id.
        algos: the algorithms trained by default.
        steps: training steps per run by default (sized so the default run takes about 20 min on one
            core of the development machine; ``docs/rl_benchmark.md``).
        penalty: the intervention penalty of ``shield+penalty``, per unit of ``‖applied − requested‖``
            (action units), about one step's reward scale of the env.
        quick_kwargs: constructor arguments of ``--quick`` (short episodes).
    """

    env_id: str
    algos: tuple[str, ...]
    steps: dict[str, int]
    penalty: float
    quick_kwargs: dict[str, Any] = field(default_factory=dict)


ENVS: dict[str, EnvCase] = {
    # reward ≈ 1 per step (speed tracking); 1000-step episodes; the constant lead: the shield's model is exact
    "acc": EnvCase(
        "safe_envs/ACC-v1", ("sac", "ppo"), {"sac": 20_000, "ppo": 40_000}, 1.0, {"duration_s": 2.0}
    ),
    # reward ≈ −0.3 per step (comfort, road holding); 600-step bump rides; backup-set shield
    "suspension": EnvCase(
        "safe_envs/ActiveSuspension-v1", ("sac",), {"sac": 20_000}, 0.3, {"duration_s": 0.5}
    ),
    # reward ≈ 0.03 per step (metres of progress); ≤ 2000-step flights; the shield reads the VIO estimate
    "quadrotor": EnvCase("safe_envs/QuadrotorVIO-v1", ("sac",), {"sac": 20_000}, 0.03, {"duration_s": 2.0}),
    # reward ≈ 1 per step on schedule (progress, tracking); ~350-step courses, the slowest env per step
    "tractor": EnvCase(
        "safe_envs/TractorTrailerCourse-v1", ("sac",), {"sac": 14_000}, 1.0, {"duration_s": 10.0}
    ),
}
"""The env cases, by the name ``--envs`` takes."""

SAC_KWARGS: dict[str, Any] = {"policy_kwargs": {"net_arch": [64, 64]}, "train_freq": 2, "gradient_steps": 1}
"""SAC's settings here (SB3 defaults otherwise): 64×64 MLPs and one gradient step per two env steps. On
one core of the development machine a 256×256 SAC step takes 12 ms, this one 2.5 ms."""

QUICK_STEPS = 400


@dataclass(frozen=True)
class BenchRLConfig:
    """Benchmark settings."""

    out: str = option("results/bench_rl", "output directory")
    envs: tuple[str, ...] = option(tuple(ENVS), "env cases", choices=tuple(ENVS))
    algos: tuple[str, ...] = option((), "algorithms on every env (default: each env's, ENVS)", choices=ALGOS)
    settings: tuple[str, ...] = option(SETTINGS, "training settings", choices=SETTINGS)
    steps: int = option(0, "training steps of every run (0: each env's budget)")
    seed: int = option(0, "seed of the agents and the training envs (develop on >= 100000)")
    eval_episodes: int = option(5, "evaluation episodes per run, shield on and off")
    eval_seed: int = option(10_000, "first evaluation seed (held out: never a training seed)")
    last_k: int = option(5, "training return = mean of the last k training episodes")
    penalty: float | None = option(None, "intervention penalty of shield+penalty (default: each env's)")
    references: bool = option(True, "evaluate the nominal controller and a random policy too")
    quick: bool = option(False, f"smoke run: {QUICK_STEPS} steps, 1 eval episode, short episodes")
    plot: bool = option(True, "write the learning-curve figures (needs matplotlib)")
    solver: str = option("auto", "QP backend of the shield")
    env_kwargs: dict[str, Any] = field(
        default_factory=dict, metadata={"help": "JSON dict of constructor arguments for every env"}
    )

    def __post_init__(self) -> None:
        for name, allowed in (("envs", ENVS), ("algos", ALGOS), ("settings", SETTINGS)):
            values = tuple(dict.fromkeys(getattr(self, name)))
            object.__setattr__(self, name, values)
            bad = [v for v in values if v not in allowed]
            if bad:
                raise ValueError(f"{name} must be among {list(allowed)}, got {bad}")
        if not (self.envs and self.settings):
            raise ValueError("envs and settings must each name at least one entry")
        for name in ("eval_episodes", "last_k"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.steps < 0:
            raise ValueError(f"steps must be >= 0 (0: each env's budget), got {self.steps}")
        if self.penalty is not None and self.penalty < 0:
            raise ValueError(f"penalty must be >= 0, got {self.penalty}")

    def runs(self) -> list[tuple[str, str, str]]:
        """Every ``(env case, algo, setting)`` in run order."""
        return [
            (case, algo, setting)
            for case in self.envs
            for algo in (self.algos or ENVS[case].algos)
            for setting in self.settings
        ]

    def n_steps(self, case: str, algo: str) -> int:
        """Training steps of a run."""
        if self.steps:
            return self.steps
        if self.quick:
            return QUICK_STEPS
        spec = ENVS[case]
        return spec.steps.get(algo, max(spec.steps.values()))

    def kwargs(self, case: str) -> dict[str, Any]:
        """Constructor arguments of the env case (``--quick``'s short episodes, then ``--env-kwargs``)."""
        return {**(ENVS[case].quick_kwargs if self.quick else {}), **self.env_kwargs}

    def penalty_of(self, case: str, setting: str) -> float:
        if setting != "shield+penalty":
            return 0.0
        return ENVS[case].penalty if self.penalty is None else self.penalty

    def eval_seeds(self) -> list[int]:
        return [self.eval_seed + k for k in range(1 if self.quick else self.eval_episodes)]


def _eval_summary(prefix: str, episodes: Sequence[dict[str, Any]]) -> dict[str, Any]:
    return {
        f"{prefix}_return": float(np.mean([e["r"] for e in episodes])),
        f"{prefix}_violation_episodes": int(sum(bool(e["violated"]) for e in episodes)),
        f"{prefix}_violation_steps": int(sum(int(e["violation_steps"]) for e in episodes)),
    }


def _with_env_return(log: TrainingLog, penalty: float) -> list[dict[str, Any]]:
    """Training episodes with ``env_return``: the return without the intervention penalty
    (``r + penalty · mean_correction · l``; ``mean_correction`` is over every shielded step)."""
    return [
        {**e, "env_return": float(e["r"]) + penalty * float(e["mean_correction"]) * int(e["l"])}
        for e in log.episodes
    ]


def train_run(cfg: BenchRLConfig, case: str, algo: str, setting: str) -> tuple[dict[str, Any], list[dict]]:
    """Train and evaluate one run; returns its table row and its training episodes."""
    spec = ENVS[case]
    steps, penalty, kwargs = cfg.n_steps(case, algo), cfg.penalty_of(case, setting), cfg.kwargs(case)
    shield = setting != "off"
    t0 = time.perf_counter()
    env = make_training_env(
        spec.env_id, shield=shield, intervention_penalty=penalty, solver=cfg.solver, env_kwargs=kwargs
    )
    extra = SAC_KWARGS if algo == "sac" else {}
    model = make_agent(algo, env, steps=steps, seed=cfg.seed, shield=shield, torch_threads=1, **extra)
    log = learn_recording(model, steps)
    env.close()
    episodes = _with_env_return(log, penalty)
    seeds = cfg.eval_seeds()
    on = evaluate_agent(model, spec.env_id, seeds, shield=True, solver=cfg.solver, env_kwargs=kwargs)
    off = evaluate_agent(model, spec.env_id, seeds, shield=False, solver=cfg.solver, env_kwargs=kwargs)
    last = episodes[-cfg.last_k :]
    row = {
        "env": case,
        "env_id": spec.env_id,
        "algo": algo,
        "setting": setting,
        "penalty": penalty,
        "seed": cfg.seed,
        "steps": steps,
        **log.totals(),
        "relaxed_steps": int(sum(int(e["relaxed_steps"]) for e in log.episodes)),
        "train_return": float(np.mean([e["env_return"] for e in last])) if last else float("nan"),
        "intervention_rate": log.intervention_rate if shield else 0.0,
        "eval_episodes": len(seeds),
        **_eval_summary("eval_on", on),
        **_eval_summary("eval_off", off),
        "train_s": log.wall_s,
        "wall_s": time.perf_counter() - t0,
    }
    return row, episodes


def reference_rows(cfg: BenchRLConfig, case: str) -> list[dict[str, Any]]:
    """The nominal controller and a random policy on the evaluation seeds, shield on and off."""
    spec = ENVS[case]
    rows = []
    for policy in ("nominal", "random"):
        t0 = time.perf_counter()
        evals = {}
        for shield, prefix in ((True, "eval_on"), (False, "eval_off")):
            env = make_run_env(spec.env_id, shield, cfg.solver, cfg.kwargs(case))
            try:
                episodes = [run_episode(env, policy, seed).stats for seed in cfg.eval_seeds()]
            finally:
                env.close()
            evals.update(_eval_summary(prefix, [e for e in episodes if e is not None]))
        rows.append(
            {
                "env": case,
                "env_id": spec.env_id,
                "algo": policy,
                "setting": "eval only",
                "seed": cfg.seed,
                "eval_episodes": len(cfg.eval_seeds()),
                **evals,
                "wall_s": time.perf_counter() - t0,
            }
        )
    return rows


COLUMNS: tuple[Column, ...] = (
    Column("env", "env"),
    Column("algo", "algo"),
    Column("setting", "setting"),
    Column("steps", "steps"),
    Column("episodes", "train episodes"),
    Column("violation_episodes", "train viol. episodes"),
    Column("violation_steps", "train viol. steps"),
    Column("train_return", "train return (last k)", general(4)),
    Column("intervention_rate", "intervention rate", "{:.3f}"),
    Column("eval_on_return", "eval return, shield on", general(4)),
    Column("eval_on_violation_episodes", "eval viol. episodes, on", "{}/{row[eval_episodes]}"),
    Column("eval_on_violation_steps", "eval viol. steps, on"),
    Column("eval_off_return", "eval return, shield off", general(4)),
    Column("eval_off_violation_episodes", "eval viol. episodes, off", "{}/{row[eval_episodes]}"),
    Column("eval_off_violation_steps", "eval viol. steps, off"),
    Column("wall_s", "wall s", "{:.0f}"),
)
"""The Markdown table: one row per run (and per reference policy)."""


def plot_curves(path: Path, case: str, rows: Sequence[dict[str, Any]], curves: dict[str, list[dict]]) -> Path:
    """Episode return (env reward, moving mean over 5 episodes) and cumulative violating episodes
    against env steps, one line per algorithm and setting of the env case ``case``."""
    from safe_envs.evaluation.plots import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    colours = dict(zip(SETTINGS, ("tab:red", "tab:blue", "tab:green"), strict=True))
    styles = {"sac": "-", "td3": "-.", "ppo": "--"}
    for row in rows:
        if row["setting"] not in colours:
            continue
        episodes = curves[_run_key(row)]
        if not episodes:
            continue
        steps = np.array([e["step"] for e in episodes])
        ret = np.array([e["env_return"] for e in episodes])
        smooth = np.convolve(ret, np.ones(5), "valid") / 5 if len(ret) >= 5 else ret
        label = f"{row['algo']}, {row['setting']}"
        kw = {"color": colours[row["setting"]], "ls": styles.get(row["algo"], ":"), "label": label}
        axes[0].plot(steps[len(steps) - len(smooth) :], smooth, **kw)
        axes[1].plot(steps, np.cumsum([bool(e["violated"]) for e in episodes]), **kw)
    axes[0].set_ylabel("episode return (env reward, mean of 5)")
    axes[1].set_ylabel("violating episodes (cumulative)")
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7)
    fig.suptitle(f"{ENVS[case].env_id}: training (seed {rows[0]['seed']})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _run_key(row: dict[str, Any]) -> str:
    return f"{row['env']}/{row['algo']}/{row['setting']}"


def run(cfg: BenchRLConfig) -> dict[str, Any]:
    """Every run of ``cfg`` (and the references); writes the files; returns the JSON document."""
    try:  # BLAS already loaded (an import before this module's): limit it now
        from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

        threadpool_limits(1)
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn and scipy stacks
        pass
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = cfg.runs()
    total = sum(cfg.n_steps(c, a) for c, a, _ in runs)
    print(f"{len(runs)} runs, {total} training steps in all (seed {cfg.seed})", flush=True)
    rows: list[dict[str, Any]] = []
    curves: dict[str, list[dict]] = {}
    t0 = time.perf_counter()
    for k, (case, algo, setting) in enumerate(runs, 1):
        row, episodes = train_run(cfg, case, algo, setting)
        rows.append(row)
        curves[_run_key(row)] = episodes
        print(
            f"[{k}/{len(runs)}] {case} {algo} {setting}: {row['steps']} steps, {row['episodes']} episodes, "
            f"train viol. {row['violation_episodes']} ep / {row['violation_steps']} steps, "
            f"return {row['train_return']:.4g}, interv. {row['intervention_rate']:.3f}; eval on "
            f"{row['eval_on_return']:.4g} ({row['eval_on_violation_episodes']} viol.), off "
            f"{row['eval_off_return']:.4g} ({row['eval_off_violation_episodes']} viol.); {row['wall_s']:.0f} s "
            f"(total {time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    if cfg.references:
        for case in cfg.envs:
            rows.extend(reference_rows(cfg, case))
    order = {case: i for i, case in enumerate(cfg.envs)}
    rows.sort(key=lambda r: order[r["env"]])  # stable: runs, then references, per env
    table = format_table(rows, COLUMNS, style="markdown")
    doc = {"config": asdict(cfg), "sac_kwargs": SAC_KWARGS, "rows": rows, "training_episodes": curves}
    write_json(out / "bench_rl.json", doc)
    write_csv(out / "bench_rl.csv", rows, list(dict.fromkeys(k for r in rows for k in r)))
    (out / "bench_rl.md").write_text(table + "\n")
    figures = []
    if cfg.plot:
        try:
            for case in cfg.envs:
                trained = [r for r in rows if r["env"] == case and r["setting"] in SETTINGS]
                figures.append(str(plot_curves(out / f"rl_{case}.png", case, trained, curves)))
        except ImportError:  # pragma: no cover - the plot extra
            print("matplotlib missing: no figures (pip install 'safe-envs[plot]')", file=sys.stderr)
    print(f"\n## RL under the shield (seed {cfg.seed}, {time.perf_counter() - t0:.0f} s)\n\n{table}\n")
    print(f"wrote {out}/bench_rl.json, .csv, .md" + (f" and {len(figures)} figures" if figures else ""))
    return {**doc, "table": table, "figures": figures}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = parse_config(BenchRLConfig, argv, description=__doc__)
    return run(cfg)


if __name__ == "__main__":
    main()
