"""The RL benchmark: PPO, PPO-Lagrangian and SAC with and without the CBF shield on every env family,
five training seeds per cell, IQM with stratified bootstrap confidence intervals (``docs/rl_benchmark.md``).

Example::

    python -m scripts.bench_rl --out results/bench_rl                     # the whole table (hours)
    python -m scripts.bench_rl --envs acc --methods ppo ppo_lag --seeds 0 1 --out results/bench_rl  # a shard
    python -m scripts.bench_rl merge --out results/bench_rl --docs-root .  # combine; regenerate the docs
    python -m scripts.bench_rl --quick --out /tmp/bench_rl_quick          # the whole pipeline, tiny budgets

**Methods** (:data:`METHODS`): ``ppo`` (no shield), ``ppo_lag`` (:class:`agents.lagrangian.PPOLagrangian`,
no shield, a cost limit per env), ``ppo_shield``, ``ppo_shield_penalty`` (the shield's intervention
penalty), ``ppo_shield_lag`` (PPO-Lagrangian under the shield whose cost is the shield's intervention,
``info["shield_intervened"]``: the multiplier is an intervention penalty learned against the cost limit of
``ppo_lag.yml``; opt-in), ``sac``, ``sac_shield``, ``sac_shield_penalty`` (SAC stores the applied action,
:func:`agents.rl.store_applied_actions`), and the references ``nominal`` (the env's nominal controller)
and ``random`` (uniform random actions), evaluated only. PPO and PPO-Lagrangian train on the natively
batched env (:func:`agents.sb3.make_sb3_vec_env`, ``n_envs`` sub-envs); SAC on one env
(:func:`agents.rl.make_training_env`). Hyperparameters and budgets per env id come from the rl-zoo3-style
files ``hyperparams/ppo.yml``, ``ppo_lag.yml`` and ``sac.yml`` (:func:`load_hyperparams`).

**Runs.** Each ``(env, method, seed)`` writes ``DIR/runs/<env>__<method>__s<seed>.json`` (each reference
``DIR/runs/<env>__<policy>.json``), and a run whose file exists is skipped unless ``--force``: the
command is resumable and shards by ``--envs``/``--methods``/``--seeds``. A run records its training
episodes (binned into a learning curve), its safety totals, its intervention rate, and the deterministic
policy on ``--eval-episodes`` held-out seeds (``--eval-seed`` …, disjoint from every training env's
seeds: the training env of seed ``s`` is seeded ``s·1000 + i`` for sub-env ``i``) with the shield on and
with it removed, and its wall times.

**Merge** (after the runs, or alone with ``merge``/``--merge``): per ``(env, method)`` cell the
normalised score ``(R − R_random) / (R_nominal − R_random)`` of each seed's mean evaluation return, the
references evaluated on the same seeds with the same shield setting; IQM and 95 % stratified bootstrap
intervals (:mod:`safe_envs.evaluation.rl_stats`, Agarwal et al. 2021) of the score (shield on, shield
removed), of the training cost rate (cost per training step) and of the evaluation cost rate (shield
removed; a score is undefined where the nominal controller does not beat the random policy under that
setting); the probability that ``ppo_shield`` (shield on) returns more than ``ppo_lag`` (as deployed, no
shield), both on the shield-on references' scale (one affine map per env, so it ranks the raw returns);
learning curves with bands (``rl_curves_<env>.png``). Writes ``DIR/bench_rl.json``, ``.csv``, ``.md``
and, with ``--docs-root ROOT``, the table between ``<!-- bench_rl:begin -->`` and ``<!-- bench_rl:end -->``
in ``ROOT/docs/rl_benchmark.md`` and ``ROOT/README.md``, the figures under ``ROOT/docs/figures/`` and the
merged JSON as ``ROOT/docs/data/bench_rl.json``.

Torch and BLAS run on one thread (tiny MLPs are fastest so).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # before numpy loads
    os.environ.setdefault(_var, "1")

import itertools  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

import safe_envs  # noqa: E402, F401  (registers the envs)
from safe_envs.evaluation.config import option, parse_config  # noqa: E402
from safe_envs.evaluation.io import write_csv, write_json  # noqa: E402
from safe_envs.evaluation.rl_stats import interval_estimate, iqm, probability_of_improvement  # noqa: E402
from safe_envs.evaluation.summary import Column, format_table  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HYPERPARAMS = ROOT / "hyperparams"
"""The rl-zoo3-style hyperparameter files (``<algo>.yml``, keys = env ids)."""


@dataclass(frozen=True)
class Method:
    """A trained method: its hyperparameter file (``algo``), the shield in training, the penalty."""

    name: str
    algo: str
    shield: bool
    penalty: bool
    label: str
    cost_key: str = "cost"
    """``ppo_lag`` only: the info key of the per-step cost the Lagrangian constrains."""


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("ppo", "ppo", False, False, "PPO"),
        Method("ppo_lag", "ppo_lag", False, False, "PPO-Lagrangian"),
        Method("ppo_shield", "ppo", True, False, "PPO + shield"),
        Method("ppo_shield_penalty", "ppo", True, True, "PPO + shield + penalty"),
        Method(
            "ppo_shield_lag",
            "ppo_lag",
            True,
            False,
            "PPO-Lagrangian + shield (intervention cost)",
            "shield_intervened",
        ),
        Method("sac", "sac", False, False, "SAC"),
        Method("sac_shield", "sac", True, False, "SAC + shield"),
        Method("sac_shield_penalty", "sac", True, True, "SAC + shield + penalty"),
    )
}
"""The trained methods, by the name ``--methods`` takes."""

TABLE_METHODS = ("ppo", "ppo_lag", "ppo_shield", "ppo_shield_penalty")
"""The full table's methods (``--methods`` left out; ``--quick``: every method). SAC is opt-in: at the
measured 130-250 SAC steps per CPU second (``docs/data/rl_throughput.json``), 1/25 of PPO's, ``sac`` and
``sac_shield`` alone × five seeds × four envs at the budgets of ``hyperparams/sac.yml`` would take 16 h of
one core (``--plan --methods sac sac_shield``)."""

REFERENCES = ("nominal", "random")
"""Evaluation-only yardsticks: score 1 and 0 of the normalised score."""

CASES: dict[str, str] = {
    "acc": "safe_envs/ACC-v2",  # constant lead: the shield's model is exact
    "suspension": "safe_envs/ActiveSuspension-v2",  # bump road, backup-set shield
    "quadrotor": "safe_envs/QuadrotorVIO-v2",  # the shield reads the VIO estimate (not exact)
    "tractor": "safe_envs/TractorTrailerCourse-v2",
}
"""The env cases, by the name ``--envs`` takes."""

QUICK_KWARGS: dict[str, dict[str, Any]] = {
    "acc": {"duration_s": 2.0},
    "suspension": {"duration_s": 0.5},
    "quadrotor": {"duration_s": 2.0},
    "tractor": {"duration_s": 10.0, "scenario": "turn"},
}
"""``--quick``'s constructor arguments: short episodes, so a tiny budget still finishes several (the
tractor-trailer on its fixed turn: a procedural course's reset integrates its reference, ~1 s)."""

QUICK_BOTH_SEEDS = ("ppo_shield", "ppo_lag")
"""``--quick`` without ``--seeds``: these methods (the probability of improvement's pair) train on seeds
0 and 1, every other method on seed 0 only."""

QUICK: dict[str, dict[str, Any]] = {
    "ppo": {"n_timesteps": 512, "n_envs": 4, "n_steps": 64, "batch_size": 128, "n_epochs": 2},
    "ppo_lag": {"n_timesteps": 512, "n_envs": 4, "n_steps": 64, "batch_size": 128, "n_epochs": 2},
    "sac": {"n_timesteps": 200, "learning_starts": 50},
}
"""``--quick``'s overrides of the hyperparameter files (tiny budgets)."""

SEED_STRIDE = 1000
"""The training env of seed ``s`` resets sub-env ``i`` first with seed ``s·SEED_STRIDE + i``."""

CURVE_BINS = 20
"""Learning curves: the mean return of the training episodes that end in each of this many equal
step bins."""

_BENCH_KEYS = ("n_timesteps", "n_envs", "normalize", "intervention_penalty")
"""Keys of a hyperparameter entry that bench_rl reads itself (the others go to the algorithm)."""


def load_hyperparams(algo: str, env_id: str, directory: Path = HYPERPARAMS) -> dict[str, Any]:
    """The entry of ``env_id`` in ``directory/<algo>.yml`` (a copy); ``ValueError`` naming the file
    when the env has none or ``n_timesteps``/``n_envs`` is missing or not a positive int."""
    import yaml  # type: ignore[import-untyped]

    path = Path(directory) / f"{algo}.yml"
    entries = yaml.safe_load(path.read_text()) or {}
    if env_id not in entries:
        raise ValueError(f"{path} has no entry for env_id={env_id!r}; it has {sorted(entries)}")
    hp = dict(entries[env_id])
    for key in ("n_timesteps", "n_envs"):
        value = hp.get(key)
        if isinstance(value, float) and value.is_integer():
            value = hp[key] = int(value)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{path}: {env_id} needs {key} as an int >= 1, got {value!r}")
    return hp


@dataclass(frozen=True)
class BenchRLConfig:
    """Benchmark settings."""

    out: str = option("results/bench_rl", "output directory (runs/ holds one JSON per run)")
    envs: tuple[str, ...] = option(tuple(CASES), "env cases", choices=tuple(CASES))
    methods: tuple[str, ...] = option(
        (), f"trained methods (default {' '.join(TABLE_METHODS)}; --quick: all)", choices=tuple(METHODS)
    )
    seeds: tuple[int, ...] = option(
        (), "training seeds (default 0 1 2 3 4; --quick: 0, and 1 for ppo_shield and ppo_lag)"
    )
    eval_episodes: int = option(20, "held-out evaluation episodes per run, shield on and off")
    eval_seed: int = option(10_000, "first evaluation seed (never a training env's seed)")
    references: bool = option(True, "evaluate the nominal controller and a random policy too")
    force: bool = option(False, "rerun runs whose JSON exists")
    merge: bool = option(False, "only merge DIR/runs/ (also: the first argument 'merge')")
    docs_root: str | None = option(None, "merge: regenerate the marked sections of this checkout's docs")
    quick: bool = option(False, "pipeline check: 2 seeds, tiny budgets, 2 eval episodes, short episodes")
    plan: bool = option(False, "print the shards of the full table, their estimated times and commands")
    throughput: bool = option(False, "measure training and evaluation speed per env and method")
    shard_hours: float = option(1.0, "--plan: the longest shard, hours of one core")
    plot: bool = option(True, "write the learning-curve figures (needs matplotlib)")
    progress: bool = option(True, "show a progress bar", off="hide the progress bar")
    reps: int = option(2000, "bootstrap replicates of every interval")
    hyperparams: str = option(str(HYPERPARAMS), "directory of the <algo>.yml files")
    solver: str = option("auto", "QP backend of the shield")
    env_kwargs: dict[str, Any] = field(
        default_factory=dict, metadata={"help": "JSON dict of constructor arguments for every env"}
    )

    def __post_init__(self) -> None:
        if not self.methods:
            object.__setattr__(self, "methods", tuple(METHODS) if self.quick else TABLE_METHODS)
        for name, allowed in (("envs", CASES), ("methods", METHODS)):
            values = tuple(dict.fromkeys(getattr(self, name)))
            object.__setattr__(self, name, values)
            bad = [v for v in values if v not in allowed]
            if bad:
                raise ValueError(f"{name} must be among {list(allowed)}, got {bad}")
        if not self.envs:
            raise ValueError("envs must name at least one env case")
        object.__setattr__(self, "_quick_thin", self.quick and not self.seeds)
        seeds = tuple(dict.fromkeys(self.seeds)) or ((0, 1) if self.quick else (0, 1, 2, 3, 4))
        object.__setattr__(self, "seeds", seeds)
        if any(s < 0 for s in seeds):
            raise ValueError(f"seeds must be >= 0, got {list(seeds)}")
        if not self.shard_hours > 0:
            raise ValueError(f"shard_hours must be > 0, got {self.shard_hours}")
        for name in ("eval_episodes", "reps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        lo, hi = self.eval_seeds()[0], self.eval_seeds()[-1]
        clash = [s for s in seeds if s * SEED_STRIDE <= hi and lo < (s + 1) * SEED_STRIDE]
        if clash:
            raise ValueError(
                f"eval_seed={self.eval_seed} (evaluation seeds {lo}..{hi}) overlaps the training env seeds "
                f"of seeds {clash} (s*{SEED_STRIDE} .. s*{SEED_STRIDE}+{SEED_STRIDE - 1}); pick another"
            )

    def eval_seeds(self) -> list[int]:
        """The held-out evaluation seeds, the same for every run and reference."""
        return [self.eval_seed + k for k in range(2 if self.quick else self.eval_episodes)]

    def kwargs(self, case: str) -> dict[str, Any]:
        """Constructor arguments of the env case (``--quick``'s short episodes, then ``--env-kwargs``)."""
        return {**(QUICK_KWARGS[case] if self.quick else {}), **self.env_kwargs}

    def hyperparams_of(self, case: str, method: str) -> dict[str, Any]:
        """The hyperparameter entry of the run (with ``--quick``'s overrides)."""
        algo = METHODS[method].algo
        hp = load_hyperparams(algo, CASES[case], Path(self.hyperparams))
        if self.quick:
            hp.update(QUICK[algo])
        return hp

    def runs(self) -> list[tuple[str, str, int]]:
        """Every ``(env case, method, seed)`` in run order."""
        thin = getattr(self, "_quick_thin", False)
        return [
            (c, m, s)
            for c in self.envs
            for m in self.methods
            for s in self.seeds
            if not (thin and s != self.seeds[0] and m not in QUICK_BOTH_SEEDS)
        ]


def run_path(out: Path, case: str, method: str, seed: int | None = None) -> Path:
    """``out/runs/<case>__<method>__s<seed>.json`` (a reference: no seed)."""
    name = f"{case}__{method}" + ("" if seed is None else f"__s{seed}")
    return out / "runs" / f"{name}.json"


# ---------------------------------------------------------------------------------------------- training
class _NormalizedModel:
    """A model trained on ``VecNormalize``d observations, predicting from raw ones (evaluation)."""

    def __init__(self, model: Any, vec_normalize: Any) -> None:
        self.model = model
        self.vec_normalize = vec_normalize

    def predict(self, observation: Any, deterministic: bool = True) -> Any:
        return self.model.predict(self.vec_normalize.normalize_obs(observation), deterministic=deterministic)


def build_training(cfg: BenchRLConfig, case: str, method: str, seed: int) -> tuple[Any, Any, dict[str, Any]]:
    """``(model, env, settings)`` of a run: the SB3 agent on its (possibly normalised) training env."""
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents.rl import make_agent, make_training_env
    from agents.sb3 import make_sb3_vec_env

    spec, env_id = METHODS[method], CASES[case]
    hp = cfg.hyperparams_of(case, method)
    steps, n_envs, normalize = (
        int(hp.pop("n_timesteps")),
        int(hp.pop("n_envs")),
        bool(hp.pop("normalize", False)),
    )
    penalty = float(hp.pop("intervention_penalty", 0.0)) if spec.penalty else 0.0
    hp.pop("intervention_penalty", None)
    policy = hp.pop("policy", "MlpPolicy")
    torch.set_num_threads(1)
    env: Any
    if spec.algo == "sac":
        if n_envs != 1:
            raise ValueError(f"{cfg.hyperparams}/sac.yml: {env_id} has n_envs={n_envs}; SAC here trains on 1")
        single = make_training_env(
            env_id,
            shield=spec.shield,
            intervention_penalty=penalty,
            solver=cfg.solver,
            env_kwargs=cfg.kwargs(case),
        )
        env = DummyVecEnv([lambda: single]) if normalize else single
    else:
        env = make_sb3_vec_env(
            env_id,
            n_envs,
            shield=spec.shield,
            shield_kwargs={"intervention_penalty": penalty, "solver": cfg.solver} if spec.shield else None,
            env_kwargs=cfg.kwargs(case),
        )
    if normalize:
        env = VecNormalize(env, norm_obs=True, norm_reward=True, gamma=float(hp.get("gamma", 0.99)))
    if spec.algo == "sac":
        model = make_agent("sac", env, steps=steps, seed=seed, shield=spec.shield, torch_threads=1, **hp)
    elif spec.algo == "ppo_lag":
        from agents.lagrangian import PPOLagrangian

        model = PPOLagrangian(policy, env, seed=seed, verbose=0, cost_key=spec.cost_key, **hp)
    else:
        from stable_baselines3 import PPO

        model = PPO(policy, env, seed=seed, verbose=0, **hp)
    model.get_env().seed(seed * SEED_STRIDE)  # after SB3's own env.seed(seed): the first reset's seeds
    settings = {
        "steps": steps,
        "n_envs": n_envs,
        "normalize": normalize,
        "penalty": penalty,
        "hyperparams": hp,
    }
    return model, env, settings


def learning_curve(episodes: Sequence[dict[str, Any]], steps: int, bins: int = CURVE_BINS) -> dict[str, list]:
    """The training episodes binned by the step they ended at: per bin, the mean env return and the
    cost rate (cost per step) of the episodes ending in it (``None`` where none did)."""
    edges = np.linspace(0, steps, bins + 1)
    ret: list[float | None] = []
    cost: list[float | None] = []
    for lo, hi in itertools.pairwise(edges):
        inside = [e for e in episodes if lo < e["step"] <= hi]
        ret.append(float(np.mean([e["env_return"] for e in inside])) if inside else None)
        length = sum(int(e["l"]) for e in inside)
        cost.append(float(sum(float(e["cost"]) for e in inside) / length) if length else None)
    return {"step": [float(x) for x in edges[1:]], "return": ret, "cost_rate": cost}


def _eval_block(episodes: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Summary of evaluation episodes; ``distinct``: distinct ``(return, length)`` pairs, a lower bound on
    the distinct episodes (a fixed scene under a deterministic policy repeats one episode)."""
    length = sum(int(e["l"]) for e in episodes)
    return {
        "return": float(np.mean([e["r"] for e in episodes])),
        "violation_episodes": int(sum(bool(e["violated"]) for e in episodes)),
        "violation_steps": int(sum(int(e["violation_steps"]) for e in episodes)),
        "cost_rate": float(sum(float(e["cost"]) for e in episodes) / length) if length else 0.0,
        "distinct": len({(round(float(e["r"]), 9), int(e["l"])) for e in episodes}),
        "episodes": [
            {k: e[k] for k in ("seed", "r", "l", "cost", "violated", "violation_steps") if k in e}
            for e in episodes
        ],
    }


def train_run(cfg: BenchRLConfig, case: str, method: str, seed: int) -> dict[str, Any]:
    """Train and evaluate one ``(env, method, seed)`` run; returns its JSON document."""
    from agents.rl import evaluate_agent, learn_recording, training_env_kwargs

    env_id = CASES[case]
    t0 = time.perf_counter()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    model, env, settings = build_training(cfg, case, method, seed)
    log = learn_recording(model, settings["steps"])
    penalty = settings["penalty"]
    episodes = [  # the env's own return: the intervention penalty added back
        {**e, "env_return": float(e["r"]) + penalty * float(e["mean_correction"]) * int(e["l"])}
        for e in log.episodes
    ]
    vec_normalize = env if settings["normalize"] else None
    if vec_normalize is not None:
        vec_normalize.training = False
    predictor = _NormalizedModel(model, vec_normalize) if vec_normalize is not None else model
    env.close()
    seeds = cfg.eval_seeds()
    kwargs = training_env_kwargs(env_id, cfg.kwargs(case))  # the agent reads no nominal action
    t_eval = time.perf_counter()
    evals = {
        name: _eval_block(
            evaluate_agent(predictor, env_id, seeds, shield=on, solver=cfg.solver, env_kwargs=kwargs)
        )
        for name, on in (("eval_on", True), ("eval_off", False))
    }
    length = sum(int(e["l"]) for e in episodes)
    doc = {
        "env": case,
        "env_id": env_id,
        "method": method,
        "seed": seed,
        **{k: v for k, v in settings.items()},
        "train": {
            **log.totals(),
            "cost_rate": float(sum(float(e["cost"]) for e in episodes) / length) if length else None,
            "relaxed_steps": int(sum(int(e["relaxed_steps"]) for e in episodes)),
            "intervention_rate": log.intervention_rate if METHODS[method].shield else 0.0,
            "return_last": float(np.mean([e["env_return"] for e in episodes[-10:]])) if episodes else None,
            "lagrange_multiplier": getattr(model, "lagrange_multiplier", None),
        },
        "curve": learning_curve(episodes, settings["steps"]),
        **evals,
        "eval_seeds": seeds,
        "train_s": log.wall_s,
        "eval_s": time.perf_counter() - t_eval,
        "wall_s": time.perf_counter() - t0,
        "load_avg_1min": load,
        "quick": cfg.quick,
    }
    return doc


def reference_run(cfg: BenchRLConfig, case: str, policy: str) -> dict[str, Any]:
    """The nominal controller or the random policy on the evaluation seeds, shield on and off."""
    from safe_envs.evaluation.runner import make_run_env, run_episode

    t0 = time.perf_counter()
    doc: dict[str, Any] = {
        "env": case,
        "env_id": CASES[case],
        "method": policy,
        "eval_seeds": cfg.eval_seeds(),
    }
    for name, on in (("eval_on", True), ("eval_off", False)):
        env = make_run_env(CASES[case], on, cfg.solver, cfg.kwargs(case))
        try:
            episodes = []
            for s in cfg.eval_seeds():
                stats = run_episode(env, policy, s).stats
                if stats is None:  # pragma: no cover - make_run_env always records
                    raise RuntimeError(f"no episode statistics from {CASES[case]} (seed {s})")
                episodes.append({"seed": s, **stats})
        finally:
            env.close()
        doc[name] = _eval_block(episodes)
    doc["wall_s"] = time.perf_counter() - t0
    doc["quick"] = cfg.quick
    return doc


def pending(cfg: BenchRLConfig) -> list[tuple[str, str, int | None]]:
    """The runs (and references, seed ``None``) whose JSON is missing (all of them with ``--force``)."""
    return [r for r in expected(cfg) if cfg.force or not run_path(Path(cfg.out), *r).exists()]


def expected(cfg: BenchRLConfig) -> list[tuple[str, str, int | None]]:
    """Every run (and reference, seed ``None``) of ``cfg``, in run order."""
    todo: list[tuple[str, str, int | None]] = []
    runs = cfg.runs()
    for case in cfg.envs:
        if cfg.references:
            todo += [(case, p, None) for p in REFERENCES]
        todo += [r for r in runs if r[0] == case]
    return todo


def run_all(cfg: BenchRLConfig) -> list[Path]:
    """Run every pending run of ``cfg``, each written as soon as it ends; returns the files written."""
    try:  # BLAS already loaded (an import before this module's): limit it now
        from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

        threadpool_limits(1)
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn and scipy stacks
        pass
    from tqdm import tqdm

    out = Path(cfg.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    todo = pending(cfg)
    skipped = len(expected(cfg)) - len(todo)
    print(f"{len(todo)} runs to do ({skipped} done already) in {out}/runs", file=sys.stderr, flush=True)
    written, failed = [], []
    bar = tqdm(todo, disable=not cfg.progress, unit="run", file=sys.stderr)
    for case, method, seed in bar:
        bar.set_description(f"{case} {method}" + ("" if seed is None else f" s{seed}"))
        path = run_path(out, case, method, seed)
        error = path.with_suffix(".failed")
        try:
            doc = reference_run(cfg, case, method) if seed is None else train_run(cfg, case, method, seed)
        except Exception:  # one broken run must not cost the shard's others; reported, then raised
            import traceback

            error.write_text(traceback.format_exc())
            failed.append(path.stem)
            print(f"run {path.stem} failed: {error}", file=sys.stderr, flush=True)
            continue
        tmp = path.with_suffix(".tmp")
        write_json(tmp, doc)
        tmp.replace(path)  # a run killed mid-write leaves no half file (a killed shard resumes there)
        error.unlink(missing_ok=True)
        written.append(path)
    if failed:
        raise RuntimeError(f"{len(failed)} runs failed (tracebacks in {out}/runs/*.failed): {failed}")
    return written


def missing(cfg: BenchRLConfig) -> list[str]:
    """The runs of ``cfg`` whose JSON is missing under ``cfg.out`` (names as in :func:`run_path`)."""
    return [
        run_path(Path(cfg.out), *r).stem for r in expected(cfg) if not run_path(Path(cfg.out), *r).exists()
    ]


# ------------------------------------------------------------------------------------------------- merge
def load_runs(out: Path) -> list[dict[str, Any]]:
    """Every run and reference JSON under ``out/runs`` (sorted by file name)."""
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]


def _interval(values: Sequence[float], reps: int, seed: int = 0) -> dict[str, Any]:
    x = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"iqm": None, "lo": None, "hi": None, "n": 0}
    lo, hi = interval_estimate(iqm, x, reps=reps, seed=seed)
    return {"iqm": iqm(x), "lo": lo, "hi": hi, "n": int(x.size)}


def _scale_defined(ref: dict[str, dict[str, Any]], prefix: str) -> bool:
    """Whether the nominal controller returns more than the random policy under ``prefix`` (``"eval_on"``
    or ``"eval_off"``): otherwise the normalised scale is undefined or inverted, and a score on it would
    read backwards."""
    return bool(ref["nominal"][prefix]["return"] > ref["random"][prefix]["return"])


def _score(ret: float, ref: dict[str, dict[str, Any]], prefix: str) -> float:
    """``(ret − R_random) / (R_nominal − R_random)`` with the references of ``prefix``; NaN where
    :func:`_scale_defined` is false."""
    if not _scale_defined(ref, prefix):
        return float("nan")
    nominal, rand = ref["nominal"][prefix]["return"], ref["random"][prefix]["return"]
    return (ret - rand) / (nominal - rand)


def merge(runs: Sequence[dict[str, Any]], reps: int = 2000) -> dict[str, Any]:
    """The cells (one per env and method) and the probabilities of improvement of ``runs``."""
    refs: dict[str, dict[str, dict[str, Any]]] = {}
    trained: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in runs:
        if r["method"] in REFERENCES:
            refs.setdefault(r["env"], {})[r["method"]] = r
        else:
            trained.setdefault((r["env"], r["method"]), []).append(r)
    order_env, order_m = list(CASES), list(METHODS)
    cells = []
    for (case, method), rs in sorted(
        trained.items(), key=lambda kv: (order_env.index(kv[0][0]), order_m.index(kv[0][1]))
    ):
        rs = sorted(rs, key=lambda r: r["seed"])
        ref = refs.get(case, {})
        normal = set(ref) == set(REFERENCES)
        cell: dict[str, Any] = {
            "env": case,
            "env_id": rs[0]["env_id"],
            "method": method,
            "seeds": [r["seed"] for r in rs],
            "n_seeds": len(rs),
            "steps": rs[0]["steps"],
            "n_envs": rs[0]["n_envs"],
            "eval_episodes": len(rs[0]["eval_seeds"]),
            "distinct_on": int(np.mean([r["eval_on"]["distinct"] for r in rs])),
            "distinct_off": int(np.mean([r["eval_off"]["distinct"] for r in rs])),
            "train_violation_episodes": sum(r["train"]["violation_episodes"] for r in rs),
            "train_episodes": sum(r["train"]["episodes"] for r in rs),
            "train_violation_steps": sum(r["train"]["violation_steps"] for r in rs),
            "intervention_rate": float(np.mean([r["train"]["intervention_rate"] for r in rs])),
            "eval_on_violation_episodes": sum(r["eval_on"]["violation_episodes"] for r in rs),
            "eval_off_violation_episodes": sum(r["eval_off"]["violation_episodes"] for r in rs),
            "eval_total": sum(len(r["eval_seeds"]) for r in rs),
            "return_on": float(np.mean([r["eval_on"]["return"] for r in rs])),
            "return_off": float(np.mean([r["eval_off"]["return"] for r in rs])),
            "wall_s": float(np.mean([r["wall_s"] for r in rs])),
            "steps_per_s": float(np.mean([r["steps"] / r["train_s"] for r in rs])),
        }
        for prefix in ("on", "off"):
            scores = (
                [_score(r[f"eval_{prefix}"]["return"], ref, f"eval_{prefix}") for r in rs] if normal else []
            )
            cell[f"score_{prefix}"] = _interval(scores, reps)
            cell[f"scores_{prefix}"] = scores
            cell[f"inverted_{prefix}"] = normal and not _scale_defined(ref, f"eval_{prefix}")
        # The shield-removed returns on the shield-on references' scale (one affine map per env): with
        # ``scores_on`` what the probability of improvement compares, a policy run with its shield
        # against one run without.
        cell["scores_off_on_scale"] = (
            [_score(r["eval_off"]["return"], ref, "eval_on") for r in rs] if normal else []
        )
        cell["train_cost_rate"] = _interval([r["train"]["cost_rate"] for r in rs], reps)
        cell["eval_off_cost_rate"] = _interval([r["eval_off"]["cost_rate"] for r in rs], reps)
        cells.append(cell)
    by = {(c["env"], c["method"]): c for c in cells}
    improvement = []
    for case in order_env:
        a, b = by.get((case, "ppo_shield")), by.get((case, "ppo_lag"))
        if a is None or b is None or not a["scores_on"] or not b["scores_off_on_scale"]:
            continue
        x, y = np.asarray(a["scores_on"]), np.asarray(b["scores_off_on_scale"])
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            continue
        lo, hi = interval_estimate(probability_of_improvement, x, y, reps=reps, seed=0)
        improvement.append(
            {
                "env": case,
                "x": "ppo_shield (shield on)",
                "y": "ppo_lag (no shield)",
                "p": probability_of_improvement(x, y),
                "lo": lo,
                "hi": hi,
                "n_x": len(x),
                "n_y": len(y),
            }
        )
    references = [
        {
            "env": case,
            "method": p,
            "return_on": refs[case][p]["eval_on"]["return"],
            "return_off": refs[case][p]["eval_off"]["return"],
            "eval_off_violation_episodes": refs[case][p]["eval_off"]["violation_episodes"],
            "eval_on_violation_episodes": refs[case][p]["eval_on"]["violation_episodes"],
            "eval_total": len(refs[case][p]["eval_seeds"]),
            "distinct_off": refs[case][p]["eval_off"]["distinct"],
        }
        for case in order_env
        if case in refs
        for p in REFERENCES
        if p in refs[case]
    ]
    return {"cells": cells, "improvement": improvement, "references": references}


def _ci(block: dict[str, Any], fmt: str = "{:.2f}") -> str:
    if block["iqm"] is None:
        return "–"
    return f"{fmt.format(block['iqm'])} [{fmt.format(block['lo'])}, {fmt.format(block['hi'])}]"


def _row(cell: dict[str, Any]) -> dict[str, Any]:
    return {
        **{k: cell[k] for k in ("env", "method", "n_seeds", "steps", "n_envs", "eval_episodes")},
        "distinct": f"{cell['distinct_on']}/{cell['distinct_off']}",
        "score_on": "n/a: nominal ≤ random" if cell["inverted_on"] else _ci(cell["score_on"]),
        "score_off": "n/a: nominal ≤ random" if cell["inverted_off"] else _ci(cell["score_off"]),
        "score_on_iqm": cell["score_on"]["iqm"],
        "score_on_lo": cell["score_on"]["lo"],
        "score_on_hi": cell["score_on"]["hi"],
        "score_off_iqm": cell["score_off"]["iqm"],
        "score_off_lo": cell["score_off"]["lo"],
        "score_off_hi": cell["score_off"]["hi"],
        "train_cost_rate": _ci(cell["train_cost_rate"], "{:.3g}"),
        "train_violations": f"{cell['train_violation_episodes']}/{cell['train_episodes']}",
        "intervention_rate": cell["intervention_rate"],
        "eval_off_cost_rate": _ci(cell["eval_off_cost_rate"], "{:.3g}"),
        "eval_on_violations": f"{cell['eval_on_violation_episodes']}/{cell['eval_total']}",
        "eval_off_violations": f"{cell['eval_off_violation_episodes']}/{cell['eval_total']}",
        "return_on": cell["return_on"],
        "return_off": cell["return_off"],
        "wall_s": cell["wall_s"],
    }


COLUMNS: tuple[Column, ...] = (
    Column("env", "env"),
    Column("method", "method"),
    Column("n_seeds", "seeds"),
    Column("steps", "steps"),
    Column("n_envs", "sub-envs"),
    Column("eval_episodes", "eval episodes / seed"),
    Column("distinct", "distinct eval episodes on/off"),
    Column("score_on", "score IQM [95 % CI], shield on"),
    Column("score_off", "score IQM [95 % CI], shield removed"),
    Column("train_violations", "train viol. episodes"),
    Column("train_cost_rate", "train cost rate IQM [CI]"),
    Column("intervention_rate", "intervention rate", "{:.3f}"),
    Column("eval_on_violations", "eval viol. episodes, on"),
    Column("eval_off_violations", "eval viol. episodes, removed"),
    Column("eval_off_cost_rate", "eval cost rate, removed, IQM [CI]"),
    Column("wall_s", "wall s / run", "{:.0f}"),
)
"""The Markdown table: one row per ``(env, method)`` cell."""


def format_merged(doc: dict[str, Any]) -> str:
    """The Markdown of a merged document: the cells, the references and the probabilities of improvement."""
    parts = [format_table([_row(c) for c in doc["cells"]], COLUMNS, style="markdown")]
    if doc["references"]:
        lines = [
            "| env | reference | eval return, shield on | eval return, removed | eval viol. episodes, "
            "removed | distinct eval episodes |",
            "|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['env']} | {r['method']} | {r['return_on']:.4g} | {r['return_off']:.4g} | "
            f"{r['eval_off_violation_episodes']}/{r['eval_total']} | {r['distinct_off']} |"
            for r in doc["references"]
        ]
        parts.append("\n".join(lines))
    if doc["improvement"]:
        lines = ["| env | P(ppo_shield, shield on > ppo_lag, no shield) [95 % CI] | seeds |", "|---|---|---|"]
        lines += [
            f"| {p['env']} | {p['p']:.2f} [{p['lo']:.2f}, {p['hi']:.2f}] | {p['n_x']} vs {p['n_y']} |"
            for p in doc["improvement"]
        ]
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


def plot_curves(path: Path, case: str, runs: Sequence[dict[str, Any]], reps: int) -> Path:
    """Training return and training cost rate against env steps, one line per method: the IQM over
    seeds of each bin, with its 95 % stratified bootstrap band."""
    from safe_envs.evaluation.plots import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for k, method in enumerate(m for m in METHODS if any(r["method"] == m for r in runs)):
        rs = [r for r in runs if r["method"] == method]
        colour = f"C{k}"
        for ax, key in zip(axes, ("return", "cost_rate"), strict=True):
            xs, mid, lo, hi = [], [], [], []
            for b, step in enumerate(rs[0]["curve"]["step"]):
                vals = [r["curve"][key][b] for r in rs if r["curve"][key][b] is not None]
                if not vals:
                    continue
                block = _interval(vals, reps)
                xs.append(step)
                mid.append(block["iqm"])
                lo.append(block["lo"])
                hi.append(block["hi"])
            if xs:
                ax.plot(xs, mid, color=colour, label=f"{METHODS[method].label} (n={len(rs)})")
                ax.fill_between(xs, lo, hi, color=colour, alpha=0.2)
    axes[0].set_ylabel("training episode return (env reward)")
    axes[1].set_ylabel("training cost rate (cost per step)")
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{CASES[case]}: IQM over seeds, 95 % bootstrap band", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


BEGIN, END = "<!-- bench_rl:begin -->", "<!-- bench_rl:end -->"
"""The markers around the generated sections of ``docs/rl_benchmark.md`` and ``README.md``."""


def replace_marked(text: str, body: str, where: str = "text") -> str:
    """``text`` with what lies between :data:`BEGIN` and :data:`END` replaced by ``body``; ``ValueError``
    when the markers are missing or out of order."""
    pattern = re.compile(re.escape(BEGIN) + r".*?" + re.escape(END), re.S)
    if len(pattern.findall(text)) != 1:
        raise ValueError(f"{where} must hold {BEGIN} … {END} exactly once")
    return pattern.sub(lambda _: f"{BEGIN}\n{body.strip()}\n{END}", text)


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):  # pragma: no cover - not a checkout
        return "unknown"


def write_merged(cfg: BenchRLConfig) -> dict[str, Any]:
    """Merge ``cfg.out``'s runs into the JSON/CSV/MD files and the figures (and the docs); returns the doc."""
    out = Path(cfg.out)
    runs = load_runs(out)
    if not runs:
        raise ValueError(f"no runs under {out / 'runs'}: run the benchmark first")
    doc = merge(runs, cfg.reps)
    absent = missing(cfg)
    if absent:
        print(
            f"merge: {len(absent)} of {len(expected(cfg))} runs of the table are missing under {out}/runs "
            f"(the cells are merged from the runs present): {absent}",
            file=sys.stderr,
        )
    trained = [r for r in runs if r["method"] not in REFERENCES]
    wall = sum(float(r["wall_s"]) for r in runs)
    loads = [r["load_avg_1min"] for r in trained if np.isfinite(r.get("load_avg_1min", float("nan")))]
    doc["meta"] = {
        "commit": _commit(),
        "runs": len(runs),
        "wall_s_sum": wall,
        "load_avg_1min": [min(loads), max(loads)] if loads else None,
        "quick": any(r.get("quick") for r in runs),
        "missing": absent,
        "reps": cfg.reps,
        "platform": f"{os.cpu_count()} CPUs, {sys.platform}",
    }
    table = format_merged(doc)
    rows = [_row(c) for c in doc["cells"]]
    write_json(out / "bench_rl.json", {**doc, "runs": runs})
    if rows:
        write_csv(out / "bench_rl.csv", rows, list(rows[0]))
    (out / "bench_rl.md").write_text(table + "\n")
    figures = []
    if cfg.plot and trained:
        try:
            for case in dict.fromkeys(r["env"] for r in trained):
                figures.append(
                    plot_curves(
                        out / f"rl_curves_{case}.png",
                        case,
                        [r for r in trained if r["env"] == case],
                        cfg.reps,
                    )
                )
        except ImportError:  # pragma: no cover - the plot extra
            print("matplotlib missing: no figures (pip install 'safe-envs[plot]')", file=sys.stderr)
    if cfg.docs_root is not None:
        write_docs(Path(cfg.docs_root), doc, table, figures, out / "bench_rl.json")
    print(f"\n## RL benchmark ({len(runs)} runs, {wall:.0f} s of run time)\n\n{table}\n")
    print(f"wrote {out}/bench_rl.json, .csv, .md" + (f" and {len(figures)} figures" if figures else ""))
    return {**doc, "table": table, "figures": [str(f) for f in figures]}


def write_docs(root: Path, doc: dict[str, Any], table: str, figures: Sequence[Path], merged: Path) -> None:
    """Regenerate the marked sections of ``root/docs/rl_benchmark.md`` and ``root/README.md``; copy the
    figures to ``root/docs/figures/`` and the merged JSON to ``root/docs/data/bench_rl.json``."""
    import shutil

    meta = doc["meta"]
    load = meta["load_avg_1min"]
    stamp = (
        f"Generated by `python -m scripts.bench_rl merge --out DIR --docs-root .` at commit `{meta['commit']}` "
        f"from {meta['runs']} runs ({meta['wall_s_sum']:.0f} s of run time in all; {meta['platform']}; "
        f"1-min load average {load[0]:.1f}–{load[1]:.1f} at the runs' starts)"
        + (" — a `--quick` pipeline check, not a result." if meta["quick"] else ".")
        if load
        else f"Generated at commit `{meta['commit']}` from {meta['runs']} runs."
    )
    if meta.get("missing"):
        stamp += f" **{len(meta['missing'])} runs of the table are missing:** {', '.join(meta['missing'])}."
    (root / "docs" / "figures").mkdir(parents=True, exist_ok=True)
    (root / "docs" / "data").mkdir(parents=True, exist_ok=True)
    links = []
    for fig in figures:
        shutil.copyfile(fig, root / "docs" / "figures" / fig.name)
        links.append(f"![{fig.stem}](figures/{fig.name})")
    shutil.copyfile(merged, root / "docs" / "data" / "bench_rl.json")
    page = root / "docs" / "rl_benchmark.md"
    page.write_text(replace_marked(page.read_text(), "\n\n".join([stamp, table, *links]), str(page)))
    lines = [
        "| env | method | score IQM [95 % CI], shield on | score, shield removed | train viol. episodes | "
        "eval viol. episodes, removed |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['env']} | {r['method']} | {r['score_on']} | {r['score_off']} | {r['train_violations']} | "
        f"{r['eval_off_violations']} |"
        for r in (_row(c) for c in doc["cells"])
    ]
    readme = root / "README.md"
    summary = (
        stamp + " Full table, budgets and learning curves: [docs/rl_benchmark.md](docs/rl_benchmark.md).\n\n"
    )
    readme.write_text(replace_marked(readme.read_text(), summary + "\n".join(lines), str(readme)))


# ------------------------------------------------------------------------------------ throughput and plan
THROUGHPUT = ROOT / "docs" / "data" / "rl_throughput.json"
"""The committed throughput measurements :func:`plan` reads (``--throughput --docs-root .`` writes it)."""


def measure(cfg: BenchRLConfig, case: str, method: str, seed: int) -> dict[str, Any]:
    """Training and evaluation speed of one ``(env, method)``: two PPO rollouts (SAC: its
    ``learning_starts`` and 2000 steps more), timed in wall and CPU seconds of this process, then one
    evaluation episode with the shield on and one with it removed; and the references' episode times."""
    from agents.rl import evaluate_agent, learn_recording, training_env_kwargs

    hp = cfg.hyperparams_of(case, method)
    if METHODS[method].algo == "sac":
        steps = int(hp.get("learning_starts", 100)) + 2000
    else:
        steps = 2 * int(hp.get("n_steps", 2048)) * int(hp["n_envs"])
    c0, t0 = time.process_time(), time.perf_counter()
    model, env, settings = build_training(cfg, case, method, seed)
    build_cpu = time.process_time() - c0
    c1, t1 = time.process_time(), time.perf_counter()
    log = learn_recording(model, steps)
    train_cpu, train_wall = time.process_time() - c1, time.perf_counter() - t1
    if settings["normalize"]:
        env.training = False
    predictor = _NormalizedModel(model, env) if settings["normalize"] else model
    env.close()
    kwargs = training_env_kwargs(CASES[case], cfg.kwargs(case))
    c2 = time.process_time()
    episodes = [
        e
        for on in (True, False)
        for e in evaluate_agent(
            predictor, CASES[case], [cfg.eval_seed], shield=on, solver=cfg.solver, env_kwargs=kwargs
        )
    ]
    eval_cpu = (time.process_time() - c2) / len(episodes)
    return {
        "env": case,
        "method": method,
        "n_envs": settings["n_envs"],
        "steps": int(log.steps),
        "episodes": len(log.episodes),
        "build_cpu_s": build_cpu,
        "train_cpu_s": train_cpu,
        "train_wall_s": train_wall,
        "steps_per_cpu_s": log.steps / train_cpu,
        "steps_per_wall_s": log.steps / train_wall,
        "eval_cpu_s_per_episode": eval_cpu,
        "eval_steps_per_episode": float(np.mean([e["l"] for e in episodes])),
        "wall_s": time.perf_counter() - t0,
        "load_avg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan"),
    }


def measure_references(cfg: BenchRLConfig, case: str) -> dict[str, Any]:
    """CPU seconds per evaluation episode of the nominal controller and the random policy (one each,
    shield on and removed)."""
    from safe_envs.evaluation.runner import make_run_env, run_episode

    out: dict[str, Any] = {"env": case, "method": "references"}
    for policy in REFERENCES:
        c0 = time.process_time()
        for on in (True, False):
            env = make_run_env(CASES[case], on, cfg.solver, cfg.kwargs(case))
            try:
                run_episode(env, policy, cfg.eval_seed)
            finally:
                env.close()
        out[f"{policy}_cpu_s_per_episode"] = (time.process_time() - c0) / 2
    return out


def run_throughput(cfg: BenchRLConfig) -> dict[str, Any]:
    """:func:`measure` every ``(env, method)`` of ``cfg`` (seed ``cfg.seeds[0]``, one after the other),
    written to ``DIR/throughput.json`` (and ``ROOT/docs/data/rl_throughput.json`` with ``--docs-root``)."""
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:  # pragma: no cover
        pass
    rows = []
    for case in cfg.envs:
        rows.append(measure_references(cfg, case))
        for method in cfg.methods:
            row = measure(cfg, case, method, cfg.seeds[0])
            print(
                f"{case:11s} {method:19s} {row['n_envs']:3d} sub-envs  {row['steps_per_cpu_s']:8.0f} steps/CPU-s "
                f"({row['steps_per_wall_s']:8.0f} /wall-s, load {row['load_avg_1min']:.1f})  "
                f"eval {row['eval_cpu_s_per_episode']:.2f} CPU-s/episode",
                flush=True,
            )
            rows.append(row)
    doc = {
        "command": " ".join(["python -m scripts.bench_rl", *sys.argv[1:]]),
        "commit": _commit(),
        "platform": f"{os.cpu_count()} CPUs, {sys.platform}",
        "quick": cfg.quick,
        "rows": rows,
    }
    Path(cfg.out).mkdir(parents=True, exist_ok=True)
    write_json(Path(cfg.out) / "throughput.json", doc)
    if cfg.docs_root is not None:
        (Path(cfg.docs_root) / "docs" / "data").mkdir(parents=True, exist_ok=True)
        write_json(Path(cfg.docs_root) / "docs" / "data" / "rl_throughput.json", doc)
    return doc


@dataclass(frozen=True)
class Shard:
    """One command of the plan: an env, some methods, some seeds, and its estimated CPU seconds."""

    env: str
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    seconds: float

    def command(self, out: str) -> str:
        return (
            f"python -m scripts.bench_rl --envs {self.env} --methods {' '.join(self.methods)} "
            f"--seeds {' '.join(map(str, self.seeds))} --no-progress --out {out}"
        )


def estimate(cfg: BenchRLConfig, rows: Sequence[dict[str, Any]]) -> dict[tuple[str, str], float]:
    """Estimated CPU seconds of one run per ``(env, method)`` (and ``(env, "references")``): build, the
    budget at the measured steps per CPU second, ``2 · eval_episodes`` evaluation episodes;
    ``ValueError`` naming the cells that have no measurement."""
    by = {(r["env"], r["method"]): r for r in rows}
    need = [(c, m) for c in cfg.envs for m in (*cfg.methods, "references") if (c, m) not in by]
    if need:
        raise ValueError(f"no throughput measurement of {need}: run --throughput for them first")
    est: dict[tuple[str, str], float] = {}
    n_eval = 2 * len(cfg.eval_seeds())
    for case in cfg.envs:
        ref = by[(case, "references")]
        est[(case, "references")] = n_eval * sum(ref[f"{p}_cpu_s_per_episode"] for p in REFERENCES)
        for method in cfg.methods:
            r = by[(case, method)]
            steps = cfg.hyperparams_of(case, method)["n_timesteps"]
            est[(case, method)] = (
                r["build_cpu_s"] + steps / r["steps_per_cpu_s"] + n_eval * r["eval_cpu_s_per_episode"]
            )
    return est


def plan(cfg: BenchRLConfig, rows: Sequence[dict[str, Any]]) -> list[Shard]:
    """The full table of ``cfg`` cut into shards of at most ``cfg.shard_hours`` (one core each): per env,
    the methods' seed lists, packed first-fit by decreasing time into commands of one env, one seed
    list; a method whose seeds alone exceed the limit is split by seeds. The references go with the
    env's first shard."""
    est = estimate(cfg, rows)
    limit = cfg.shard_hours * 3600.0
    shards: list[Shard] = []
    for case in cfg.envs:
        units: list[tuple[tuple[int, ...], str, float]] = []
        for method in cfg.methods:
            per = est[(case, method)]
            chunk = max(1, int(limit // per)) if per > 0 else len(cfg.seeds)
            for k in range(0, len(cfg.seeds), chunk):
                seeds = cfg.seeds[k : k + chunk]
                units.append((seeds, method, per * len(seeds)))
        bins: list[list[Any]] = []  # [seeds, methods, seconds]
        for seeds, method, sec in sorted(units, key=lambda u: -u[2]):
            for b in bins:
                if b[0] == seeds and b[2] + sec <= limit:
                    b[1].append(method)
                    b[2] += sec
                    break
            else:
                bins.append([seeds, [method], sec])
        order = list(METHODS)
        for k, (seeds, methods, sec) in enumerate(bins):
            ref = est[(case, "references")] if k == 0 and cfg.references else 0.0
            shards.append(Shard(case, tuple(sorted(methods, key=order.index)), seeds, sec + ref))
    return shards


def print_plan(cfg: BenchRLConfig, path: Path = THROUGHPUT) -> list[Shard]:
    """Print the shards of :func:`plan` from the throughput file ``path``, their times and commands."""
    if not path.exists():
        raise ValueError(
            f"no throughput file {path}: run python -m scripts.bench_rl --throughput --docs-root ."
        )
    doc = json.loads(path.read_text())
    shards = plan(cfg, doc["rows"])
    total = sum(s.seconds for s in shards)
    two = _two_cores(shards)
    print(
        f"# {len(shards)} shards of <= {cfg.shard_hours:g} h; throughput from {path.name} (commit "
        f"{doc['commit']}, {doc['platform']}); times are CPU seconds of one core"
    )
    for k, s in enumerate(shards):
        n = len(s.methods) * len(s.seeds)
        print(f"# shard {k + 1:2d}: {s.env:11s} {n:2d} runs  est. {s.seconds / 3600:5.2f} h")
        print(s.command(cfg.out))
    print(f"python -m scripts.bench_rl merge --out {cfg.out} --docs-root .")
    print(
        f"# total {total / 3600:.2f} h of one core; two shards at a time on 2 cores: {two / 3600:.2f} h wall",
        flush=True,
    )
    return shards


def _two_cores(shards: Sequence[Shard]) -> float:
    """The wall time of ``shards`` run two at a time (longest first, each to the less loaded core)."""
    cores = [0.0, 0.0]
    for s in sorted(shards, key=lambda s: -s.seconds):
        cores[cores.index(min(cores))] += s.seconds
    return max(cores)


def run(cfg: BenchRLConfig) -> dict[str, Any]:
    """The pending runs of ``cfg`` (unless ``merge``), then the merge; returns the merged document."""
    if cfg.plan:
        return {"shards": print_plan(cfg)}
    if cfg.throughput:
        return run_throughput(cfg)
    t0 = time.perf_counter()
    if not cfg.merge:
        run_all(cfg)
    doc = write_merged(cfg)
    print(f"done in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return doc


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] in (["merge"], ["plan"], ["throughput"]):
        args = [*args[1:], f"--{args[0]}"]
    cfg = parse_config(BenchRLConfig, args, description=__doc__)
    return run(cfg)


if __name__ == "__main__":
    main()
