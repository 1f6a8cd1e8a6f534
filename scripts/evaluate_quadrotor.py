"""Quadrotor-VIO field-failure study (Q; ``docs/envs/quadrotor.md``): plain ECBF vs. each mitigation,
ideal vs. field.

For each condition (``ideal``: every plant/estimator effect off; ``field``: the env defaults) and each
shield configuration (no shield, plain ECBF, (a) uncertainty margin, (b) disturbance observer,
(c) delay compensation, (d) innovation gating, all combined) it flies the 16-trial protocol (trial
``i`` with seed ``i``) and ``--random`` seeded random start/goal pairs (seeds ``--seed-offset + j``,
default :data:`REPORT_SEED_OFFSET` = 20000) under the env's nominal goal-seeking controller, and reports violation rate, max penetration (m), peak
commanded acceleration before clipping (the unclipped ECBF demand, m/s²; Q F1), intervention rate,
goal-reached rate and time to goal. Writes ``results.csv``, ``results.json``, ``episodes.csv`` and the
figures (Q Fig. 3: all 16 trajectories, violating ones highlighted; Q Figs. 4–7: position, h, command
and distance to the safe set over time for one violating trial) to ``--out``.

**Seeds.** The mitigation settings below (``beta``, ``gate_blend_tau_s``) were tuned on the random
seeds :data:`TUNING_SEEDS` (1000–1199) and checked once on :data:`HELD_OUT_SEEDS` (5000–5199); the
default report seeds 20000… are disjoint from both. ``--seed-offset 1000`` re-flies the tuning seeds
(the table then says so: its ``rand seeds`` column reads ``(tuning)``); ``--held-out N`` adds the
held-out check, the combined mitigations (``all``) in the field on seeds 5000… (``N`` flights),
reported apart.

Usage::

    .venv/bin/python -m scripts.evaluate_quadrotor --out runs/quadrotor --random 200 --workers 2
    .venv/bin/python -m scripts.evaluate_quadrotor --random 0 --held-out 200 --conditions field --configs all
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.io import write_csv, write_json
from safe_envs.evaluation.plots import pyplot
from safe_envs.evaluation.runner import run_episode
from safe_envs.evaluation.summary import Column, format_table
from safe_envs.quadrotor import TRIALS, QuadrotorVIOEnv
from shields import MitigatedCBFShield

# Mitigation settings that describe *this* env's estimator and actuator (what a user would read
# off the sensor and autopilot data sheets); the shield itself is env-agnostic.
GATE_MEAS_STD = (0.01, 0.01, 0.02, 0.02)  # = env pos/vel white noise (m, m/s)
GATE_PROCESS_STD = (0.002, 0.002, 0.06, 0.06)  # unmodelled motion per 0.02 s step (≈ 3 m/s² accel)
KNOWN_DELAY_S = 0.18  # field plant: transport delay 0.1 s + attitude lag time constant 0.08 s
#: Random seeds on which beta (3 -> 4) and gate_blend_tau_s (3 -> 10 s) were chosen (the env was not
#: changed); a table on them is not a held-out result.
TUNING_SEEDS = range(1000, 1200)
#: Seeds of the held-out check of those settings (``--held-out``; 0 of 200 violations with "all" when
#: they were chosen).
HELD_OUT_SEEDS = range(5000, 5200)
#: Default seed of random trial 0 (random trial j uses seed ``--seed-offset + j``): disjoint from both.
REPORT_SEED_OFFSET = 20_000

CONFIGS: dict[str, dict | None] = {
    "no_shield": None,
    "plain_ecbf": {},
    "a_margin": {"uncertainty_margin": True, "beta": 4.0},
    "b_dob": {"disturbance_observer": True, "dob_tau_s": 0.5, "dob_bound": 3.0},
    "c_delay": {"delay_s": KNOWN_DELAY_S},
    "d_gate": {
        "innovation_gate": True,
        "gate_meas_std": GATE_MEAS_STD,
        "gate_process_std": GATE_PROCESS_STD,
        "gate_blend_tau_s": 10.0,
    },
}
CONFIGS["all"] = {
    k: v for name in ("a_margin", "b_dob", "c_delay", "d_gate") for k, v in CONFIGS[name].items()
}


@dataclass(frozen=True)
class Args:
    out: str = option("runs/quadrotor", "output directory")
    random: int = option(200, "number of random seeded trials")
    workers: int = option(2, "parallel processes")
    conditions: tuple[str, ...] = option(("ideal", "field"), "plant conditions", choices=("ideal", "field"))
    configs: tuple[str, ...] = option(tuple(CONFIGS), "shield configurations", choices=tuple(CONFIGS))
    duration_s: float = option(40.0, "episode length, s")
    seed_offset: int = option(REPORT_SEED_OFFSET, "seed of random trial 0 (1000: the tuning seeds)")
    held_out: int = option(0, "flights of the held-out check ('all', field, seeds 5000...; 0: none)")
    f1: bool = option(True, "run the scripted F1 jump demonstration")

    def __post_init__(self) -> None:
        if self.random < 0 or self.workers < 1:
            raise ValueError(f"--random must be >= 0 and --workers >= 1, got {self.random}, {self.workers}")
        if not 0 <= self.held_out <= len(HELD_OUT_SEEDS):
            raise ValueError(f"--held-out must be in [0, {len(HELD_OUT_SEEDS)}], got {self.held_out}")
        if self.seed_offset < 0:
            raise ValueError(f"--seed-offset must be >= 0, got {self.seed_offset}")


@dataclass(frozen=True)
class Job:
    """One flight: ``kind`` ``"trial"`` (seed ``index``, protocol trial ``index``), ``"random"`` (seed
    ``seed_offset + index``), ``"held_out"`` (seed ``HELD_OUT_SEEDS[index]``) or ``"f1"`` (like a
    trial, with ``options`` such as scripted jumps)."""

    condition: str
    config: str
    kind: str
    index: int
    duration_s: float
    keep_trace: bool
    options: tuple[tuple[str, Any], ...] = ()
    seed_offset: int = REPORT_SEED_OFFSET


@dataclass
class Episode:
    condition: str
    config: str
    kind: str  # "trial", "random", "held_out" or "f1"
    index: int
    seed: int
    violated: bool
    max_penetration_m: float
    min_h: float
    collision: bool
    success: bool
    time_to_goal_s: float
    steps: int
    intervention_rate: float
    mean_intervention: float
    peak_unclipped_demand: float
    peak_required: float
    peak_applied: float
    jumps: int
    relaxed_steps: int
    trace: dict = field(default_factory=dict, repr=False)


def make_env(condition: str, config: str, duration_s: float) -> gym.Env:
    """The stack of one flight: the env (``ideal`` or field plant), shielded by ``CONFIGS[config]``."""
    env = QuadrotorVIOEnv(ideal=(condition == "ideal"), normalize_action=False, duration_s=duration_s)
    opts = CONFIGS[config]
    if opts is None:
        return env
    opts = dict(opts)
    if "delay_s" in opts and condition == "ideal":
        opts["delay_s"] = 0.0  # the ideal plant's known delay is zero (it has none)
    return MitigatedCBFShield(env, **opts)


def job_seed(job: Job) -> int:
    """The reset seed of ``job`` (see :class:`Job`)."""
    if job.kind == "random":
        return job.seed_offset + job.index
    if job.kind == "held_out":
        return HELD_OUT_SEEDS[job.index]
    return job.index


def seed_label(seeds: list[int]) -> str:
    """``"tuning"`` if any of the random ``seeds`` is a tuning seed (:data:`TUNING_SEEDS`), else
    ``"held-out"`` if any is a held-out-check seed, else ``"report"``."""
    if any(s in TUNING_SEEDS for s in seeds):
        return "tuning"
    if any(s in HELD_OUT_SEEDS for s in seeds):
        return "held-out"
    return "report"


def fly(job: Job) -> Episode:
    """One flight under the env's nominal goal-seeking controller, reduced to an :class:`Episode`."""
    env = make_env(job.condition, job.config, job.duration_s)
    seed = job_seed(job)
    options = {"trial": job.index} if job.kind in ("trial", "f1") else {}
    options.update(dict(job.options))
    result = run_episode(env, "nominal", seed, record=True, options=options)
    env.close()
    dt = env.unwrapped.dt
    info = result.infos[0]
    tr: dict[str, list] = {k: [] for k in ("t", "p", "p_hat", "h", "dist", "u_req", "u", "u_free", "jump")}
    viol = bool(info["violation"])
    pen, min_h = info["penetration"], float(info["h"][0])
    coll = bool(info["collision"])
    n_int = 0
    corr = 0.0
    peak_free = peak_req = peak_u = 0.0
    jumps = relaxed = 0
    for k, (a, info) in enumerate(zip(result.actions, result.infos[1:], strict=True), start=1):
        viol |= bool(info["violation"])
        pen = max(pen, info["penetration"])
        min_h = min(min_h, float(info["h"][0]))
        coll |= bool(info["collision"])
        jumps += int(info["estimate_jump"])
        if "shield_applied" in info:
            u = np.asarray(info["shield_applied"], float)
            n_int += int(info["shield_intervened"])
            corr += info["shield_intervention"]
            peak_free = max(peak_free, info["shield_unclipped_demand"])
            peak_req = max(peak_req, info["shield_required"])
            relaxed += int(info["shield_status"] != "optimal")
            u_free = np.asarray(info["shield_unclipped_action"], float)
        else:
            u = np.asarray(a, float)
            u_free = u
        peak_u = max(peak_u, float(np.linalg.norm(u)))
        if job.keep_trace:
            tr["t"].append(k * dt)
            tr["p"].append(info["true_state"][:2].tolist())
            tr["p_hat"].append(np.asarray(info["state_estimate"][:2]).tolist())
            tr["h"].append(float(info["h"][0]))
            tr["dist"].append(float(info["distance_to_safe_set"]))
            tr["u_req"].append(np.asarray(a, float).tolist())
            tr["u"].append(u.tolist())
            tr["u_free"].append(u_free.tolist())
            tr["jump"].append(bool(info["estimate_jump"]))
    steps = result.steps
    success = bool(info["success"])
    if job.keep_trace:
        tr["goal"] = info["goal"].tolist()
    return Episode(
        job.condition,
        job.config,
        job.kind,
        job.index,
        seed,
        viol,
        float(pen),
        float(min_h),
        coll,
        success,
        steps * dt if success else math.nan,
        steps,
        n_int / steps,
        corr / steps,
        float(peak_free),
        float(peak_req),
        peak_u,
        jumps,
        relaxed,
        tr if job.keep_trace else {},
    )


def summarize(episodes: list[Episode]) -> list[dict]:
    rows = []
    keys = sorted(
        {(e.condition, e.config) for e in episodes}, key=lambda k: (k[0], list(CONFIGS).index(k[1]))
    )
    for cond, cfg in keys:
        row = {"condition": cond, "config": cfg}
        for kind, tag in (("trial", "16"), ("random", "rand"), ("held_out", "held")):
            es = [e for e in episodes if e.condition == cond and e.config == cfg and e.kind == kind]
            if not es:
                continue
            ttg = [e.time_to_goal_s for e in es if e.success]
            if kind != "trial":
                seeds = [e.seed for e in es]
                row[f"seeds_{tag}"] = f"{min(seeds)}–{max(seeds)} ({seed_label(seeds)})"
            row.update(
                {
                    f"n_{tag}": len(es),
                    f"viol_{tag}": int(sum(e.violated for e in es)),
                    f"viol_rate_{tag}": float(np.mean([e.violated for e in es])),
                    f"viol_pen1um_{tag}": int(sum(e.max_penetration_m > 1e-6 for e in es)),
                    f"max_pen_{tag}_m": float(max(e.max_penetration_m for e in es)),
                    f"peak_unclipped_{tag}": float(max(e.peak_unclipped_demand for e in es)),
                    f"interv_rate_{tag}": float(np.mean([e.intervention_rate for e in es])),
                    f"goal_rate_{tag}": float(np.mean([e.success for e in es])),
                    f"time_to_goal_{tag}_s": float(np.mean(ttg)) if ttg else math.nan,
                    f"collisions_{tag}": int(sum(e.collision for e in es)),
                }
            )
        rows.append(row)
    return rows


TABLE = (
    Column("config", "config", "{}"),
    Column("seeds_rand", "rand seeds", "{}"),
    Column("n_rand", "n rand", "{}"),
    Column("viol_16", "viol 16", "{}"),
    Column("viol_rate_rand", "viol rand", "{:.1%}"),
    Column("viol_pen1um_rand", "rand pen>1µm", "{}"),
    Column("max_pen_rand_m", "max pen rand (m)", "{:.3f}"),
    Column("max_pen_16_m", "max pen 16 (m)", "{:.3f}"),
    Column("peak_unclipped_16", "peak unclipped 16 (m/s²)", "{:.3g}"),
    Column("peak_unclipped_rand", "peak unclipped rand (m/s²)", "{:.3g}"),
    Column("interv_rate_rand", "interv rand", "{:.1%}"),
    Column("goal_rate_16", "goal 16", "{:.0%}"),
    Column("goal_rate_rand", "goal rand", "{:.1%}"),
    Column("time_to_goal_rand_s", "t goal rand (s)", "{:.1f}"),
    Column("collisions_rand", "coll rand", "{}"),
)
HELD_TABLE = (
    Column("config", "config"),
    Column("seeds_held", "held-out seeds"),
    Column("n_held", "n"),
    Column("viol_held", "violated"),
    Column("max_pen_held_m", "max pen (m)", "{:.3f}"),
    Column("goal_rate_held", "goal", "{:.1%}"),
    Column("collisions_held", "coll"),
)
F1_TABLE = (
    Column("config", "config"),
    Column("peak_unclipped_demand", "peak unclipped demand (m/s²)", "{:.4g}"),
    Column("peak_required", "peak |b|/|A| (m/s²)", "{:.4g}"),
    Column("peak_applied", "peak applied (m/s²)", "{:.3g}"),
    Column("violated", "violated"),
    Column("max_penetration_m", "max pen (m)", "{:.3f}"),
)


def print_table(rows: list[dict]) -> str:
    """Print (and return) one markdown table per condition."""
    lines = []
    for cond in dict.fromkeys(r["condition"] for r in rows):
        main_rows = [r for r in rows if r["condition"] == cond and ("n_16" in r or "n_rand" in r)]
        if main_rows:
            lines.append(f"\n## {cond}")
            lines.append(format_table(main_rows, TABLE, style="markdown"))
    held = [r for r in rows if "n_held" in r]
    if held:
        lines.append("\n## held-out check (settings tuned on seeds 1000-1199)")
        lines.append(format_table(held, HELD_TABLE, style="markdown"))
    text = "\n".join(lines)
    print(text)
    return text


def plot(episodes: list[Episode], out: Path) -> None:
    """Q Fig. 3 per condition and configuration, and Q Figs. 4–7 for one violating trial."""
    plt = pyplot()

    th = np.linspace(0, 2 * np.pi, 400)
    c, s = np.cos(th), np.sin(th)
    r = 1.0 / (c**4 + s**4) ** 0.25
    for cond, cfg in sorted({(e.condition, e.config) for e in episodes if e.trace}):
        es = [e for e in episodes if e.condition == cond and e.config == cfg and e.trace]
        fig, ax = plt.subplots(figsize=(6, 6))
        ax.fill(r * c, r * s, color="0.8", label="unsafe set (h < 0)")
        for e in es:
            p = np.asarray(e.trace["p"])
            ax.plot(
                p[:, 0],
                p[:, 1],
                lw=2.0 if e.violated else 0.8,
                color="tab:red" if e.violated else "tab:blue",
                alpha=1.0 if e.violated else 0.6,
            )
            ax.plot(*e.trace["goal"], "^", color="orange", ms=5)
        nv = sum(e.violated for e in es)
        ax.set_title(f"{cond} / {cfg}: {nv} of {len(es)} trials violated (red)")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        fig.tight_layout()
        fig.savefig(out / f"fig3_trajectories_{cond}_{cfg}.png", dpi=110)
        plt.close(fig)
    # Figs. 4–7 analogue: the worst violating trial of the plain ECBF in the field
    cands = [e for e in episodes if e.trace and e.config == "plain_ecbf" and e.violated]
    if not cands:
        cands = [e for e in episodes if e.trace and e.config == "plain_ecbf"]
    if cands:
        e = max(cands, key=lambda x: (x.condition == "field", x.max_penetration_m))
        plot_detail(e, out / "fig4_7_violating_trial.png")


def plot_detail(e: Episode, path: Path) -> None:
    """Q Figs. 4–7 (b, c): position, h, command before/after clipping, distance to the safe set."""
    plt = pyplot()

    t = np.asarray(e.trace["t"])
    p, ph = np.asarray(e.trace["p"]), np.asarray(e.trace["p_hat"])
    u, uf = np.asarray(e.trace["u"]), np.asarray(e.trace["u_free"])
    jumps = t[np.asarray(e.trace["jump"], bool)]
    fig, axs = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    for k, lab in enumerate("xy"):
        axs[0].plot(t, p[:, k], label=f"{lab} true")
        axs[0].plot(t, ph[:, k], "--", label=f"{lab} VIO")
    axs[0].set_ylabel("position (m)")
    axs[0].legend(ncol=4, fontsize=8)
    axs[1].plot(t, e.trace["h"])
    axs[1].axhline(0, color="k", lw=0.5)
    axs[1].set_yscale("symlog", linthresh=1.0)
    axs[1].set_ylabel("h (true, symlog)")
    axs[2].semilogy(t, np.linalg.norm(uf, axis=1) + 1e-6, label="ECBF demand before clipping")
    axs[2].semilogy(t, np.linalg.norm(u, axis=1) + 1e-6, label="applied (clipped)")
    axs[2].set_ylabel("|accel| (m/s²)")
    axs[2].legend(fontsize=8)
    axs[3].plot(t, e.trace["dist"])
    axs[3].axhline(0, color="k", lw=0.5)
    axs[3].set_ylabel("distance to safe set (m)")
    axs[3].set_xlabel("t (s)")
    for ax in axs:
        for tj in jumps:
            ax.axvline(tj, color="tab:red", lw=0.6, alpha=0.6)
    fig.suptitle(
        f"{e.condition} / {e.config} / {e.kind} {e.index} (seed {e.seed}): max penetration "
        f"{e.max_penetration_m:.3f} m, peak demand {e.peak_unclipped_demand:.3g} m/s²; red: VIO jumps",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def f1_demo(out: Path, duration_s: float, trial: int = 0, depth: float = 0.95) -> list[dict]:
    """Q F1 on purpose: field conditions, trial ``trial``; when the plain-ECBF flight is closest to
    the obstacle, a scripted VIO jump moves the estimate ``depth`` of the way to the obstacle centre.
    Every configuration meets the same jump (same seed, same time, same offset)."""
    ref = fly(Job("field", "plain_ecbf", "trial", trial, duration_s, True))
    k = int(np.argmin(ref.trace["dist"]))
    t_jump = ref.trace["t"][k]
    jump_m = depth * float(np.hypot(*ref.trace["p"][k]))  # obstacle at the origin
    inject = (("inject_jumps", [(t_jump, depth)]),)
    rows = []
    for cfg in CONFIGS:
        if CONFIGS[cfg] is None:
            continue
        e = fly(Job("field", cfg, "f1", trial, duration_s, True, inject))
        if cfg == "plain_ecbf":
            plot_detail(e, out / "fig_f1_jump_into_obstacle.png")
        rows.append(
            {
                "config": cfg,
                "jump_time_s": t_jump,
                "jump_depth": depth,
                "jump_m_plain": jump_m,
                "peak_unclipped_demand": e.peak_unclipped_demand,
                "peak_required": e.peak_required,
                "peak_applied": e.peak_applied,
                "violated": e.violated,
                "max_penetration_m": e.max_penetration_m,
                "success": e.success,
            }
        )
    print(
        f"\n## F1 reproduction: scripted jump {depth:.0%} of the way to the obstacle centre "
        f"({jump_m:.2f} m for plain ECBF) at t = {t_jump:.2f} s (field, trial {trial})"
    )
    print(format_table(rows, F1_TABLE, style="markdown"))
    return rows


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_config(Args, argv, description=__doc__.split("\n\n")[0])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [
        Job(cond, cfg, kind, i, args.duration_s, kind == "trial", (), args.seed_offset)
        for cond in args.conditions
        for cfg in args.configs
        for kind, n in (("trial", len(TRIALS)), ("random", args.random))
        for i in range(n)
    ]
    jobs += [Job("field", "all", "held_out", i, args.duration_s, False) for i in range(args.held_out)]
    if args.workers > 1:
        with Pool(args.workers) as pool:
            episodes = list(tqdm(pool.imap(fly, jobs, chunksize=4), total=len(jobs)))
    else:
        episodes = [fly(j) for j in tqdm(jobs)]
    rows = summarize(episodes)
    text = print_table(rows)
    (out / "table.md").write_text(text + "\n")
    fields = sorted({k for r in rows for k in r}, key=lambda k: (k not in ("condition", "config"), k))
    write_csv(out / "results.csv", rows, fields)
    write_json(out / "results.json", {"summary": rows, "configs": CONFIGS}, indent=1, default=str)
    ep_rows = [{k: v for k, v in asdict(e).items() if k != "trace"} for e in episodes]
    write_csv(
        out / "episodes.csv", ep_rows, [k for k in asdict(episodes[0]) if k != "trace"] if episodes else []
    )
    plot(episodes, out)
    if "field" in args.conditions and args.f1:
        f1 = f1_demo(out, args.duration_s)
        write_json(out / "f1.json", f1, indent=1, default=None)
    return rows


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
