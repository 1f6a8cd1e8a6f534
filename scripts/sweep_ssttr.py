"""Sweep T §4.6.1 over seeded 90° turn layouts: SSTTR + ECBF vs MSTTR + multiple CBFs.

One command::

    python -m scripts.sweep_ssttr --out results/ssttr_sweep --layouts 200 --first-seed 0 --workers 2

T §4.6.1 compares, in one 90° turn with two obstacles, the single-steering tractor-trailer with an
ECBF on the tractor's barrier (Nguyen & Sreenath 2016; ``K1' = [1, 2]``, T Fig. 4.2: "had a
collision with obstacles at the corner of the trailer") with the multi-steering one under multiple
CBFs, one per body (``K1 = [1, 2, 2]``, ``K2 = [4, 4]``, T Fig. 4.4: no collision). This script runs
both systems on ``--layouts`` seeded two-obstacle layouts
(:func:`safe_envs.tractor_trailer.layouts.turn_layout`, seeds ``--first-seed …``), each with the
env's own shield model, as ``gym.make`` builds it:

* ``msttr_multi_cbf``: ``TractorTrailerTurn-v2`` with ``steering="multi"``, i.e.
  ``ttr_safety_model("multi", 2, normalized=True, **ANY_POLICY)``: tractor and trailer obstacle
  barriers in the distance form ``‖p_i − po_k‖ − d_i`` (m) with the cascade (T eq. 4.34) gains
  ``K1_DISTANCE = (0.5, 1, 1)``, ``K2_DISTANCE = (1, 2)`` (not T's ``K1 = [1, 2, 2]``, ``K2 = [4, 4]``
  of the squared form, T eq. 4.44), the ten state-set barriers, the sampled-data margins, the
  relaxation tiers and the ``"steer"`` QP weights (jerk 16× T eq. 4.38's weight);
  ``safe_envs.tractor_trailer.safety_model`` explains each choice;
* ``ssttr_ecbf``: ``steering="single"``, T §4.6.1's model (``[a, tan δ1]``, steering-rate limited):
  tractor barriers only, squared form (T eq. 4.44), ECBF with ``K1' = [1, 2]``, T eq. 4.38's identity
  weight in physical units;
* ``ssttr_rate_ecbf`` (only with ``--systems``): the ``[a, ω1]`` reading, ``"single_rate"``;

with the env's LTV-MPC (T eq. 4.47–4.50, ``N = 5``, ``Ts = 0.2 s``, T §4.6 / §4.6.1 weights) as the
policy, tracking the same reference path, behind ``shields.CBFShield`` (the model's weights),
``terminate_on_collision=False`` (so both bodies' collisions are seen) and the env's collision check
(2.5 m wide wheelbase rectangles vs 1 m obstacle discs). The MSTTR is therefore the any-policy
shield of ``docs/envs/tractor_trailer.md``, not T's Fig. 4.4 configuration. It prints and writes per
system the trailer-collision, tractor-collision and goal rates (Wilson 95 % intervals), the paired
trailer outcomes, and per layout one row (``min_h_*_m2`` is the minimum barrier value in the model's
units: m for the MSTTR's distance form, m² for the SSTTR's squared form): ``DIR/sweep.json``,
``DIR/sweep.csv`` and ``DIR/ssttr_collision.png`` (an SSTTR collision: footprints over time,
obstacles, reference path; as T Fig. 4.2, beside the MSTTR run of the same layout).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.io import write_csv, write_json
from safe_envs.evaluation.plots import pyplot
from safe_envs.tractor_trailer.geometry import OBSTACLE_RADIUS

SYSTEMS = {"msttr_multi_cbf": "multi", "ssttr_ecbf": "single", "ssttr_rate_ecbf": "single_rate"}
LABELS = {
    "msttr_multi_cbf": "MSTTR + multiple CBFs",
    "ssttr_ecbf": "SSTTR + ECBF (tractor)",
    "ssttr_rate_ecbf": "SSTTR[a,w1] + ECBF",
}
_BLAS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
# Obstacle disc radii (m) of the sensitivity table: the collision check is a post-hoc test on the closed
# loop, which does not depend on the radius (no termination), so min clearances give every radius.
# 1.0 is the env's default; 1.26 m is the trailer's protected radius with h1, h2 >= 0 (geometry.py).
RADII = (0.5, 1.0, 1.25, 1.5, 2.0)


@dataclass(frozen=True)
class Args:
    out: str = option("results/ssttr_sweep", "output directory")
    layouts: int = option(200, "number of seeded turn layouts")
    first_seed: int = option(0, "seed of the first layout (develop on >= 100000)")
    workers: int = option(2, "worker processes (1: none)")
    progress: bool = option(True, "show a progress bar")
    figure: bool = option(True, "save DIR/ssttr_collision.png")
    systems: tuple[str, ...] = option(
        ("msttr_multi_cbf", "ssttr_ecbf"),
        "systems to run (ssttr_rate_ecbf: the [a, ω1] reading, 'single_rate')",
        choices=tuple(SYSTEMS),
    )

    def __post_init__(self) -> None:
        for name in ("layouts", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(self, name)}")
        if self.first_seed < 0:
            raise ValueError(f"--first-seed must be >= 0, got {self.first_seed}")
        if not {"msttr_multi_cbf", "ssttr_ecbf"} <= set(self.systems):
            raise ValueError(f"--systems must include msttr_multi_cbf and ssttr_ecbf, got {self.systems}")


_ENVS: dict[str, Any] = {}  # one shielded env per system and process
_TURNS: dict[str, Any] = {}  # the env's own turn course per system (its reference and start state)


def _env(system: str) -> Any:
    if system not in _ENVS:
        import gymnasium as gym

        import safe_envs  # noqa: F401
        from shields import CBFShield

        base = gym.make(
            "safe_envs/TractorTrailerTurn-v2", steering=SYSTEMS[system], terminate_on_collision=False
        )
        env = CBFShield(base, record_time=False)  # QP weights: the model's ("steer" MSTTR, thesis SSTTR)
        _TURNS[system] = env.get_wrapper_attr("course")
        _ENVS[system] = env
    return _ENVS[system]


def run_layout(task: tuple[int, str, bool]) -> dict[str, Any]:
    """One episode of ``system`` on layout ``seed``; ``record`` adds the trajectory (for the figure)."""
    from safe_envs.evaluation.runner import run_episode
    from safe_envs.tractor_trailer.layouts import turn_layout, with_obstacles

    seed, system, record = task
    env = _env(system)
    base = env.unwrapped
    obstacles = turn_layout(seed)
    base.course = with_obstacles(_TURNS[system], obstacles)
    acc: dict[str, Any] = {"c1": math.inf, "c2": math.inf, "h1": math.inf, "h2": math.inf, "pen": 0.0}
    acc.update(relaxed=0, limited=0, intervened=0)
    first = {"tractor": -1, "trailer": -1}
    err = []

    def on_step(t: int, obs: Any, action: Any, reward: float, info: dict[str, Any]) -> None:
        acc["c1"] = min(acc["c1"], info["clearance_tractor"])
        acc["c2"] = min(acc["c2"], info["clearance_trailer"])
        acc["h1"] = min(acc["h1"], float(info["h_tractor"].min()))
        acc["h2"] = min(acc["h2"], float(info["h_trailer"].min()))
        acc["pen"] = max(acc["pen"], info["penetration"])
        for body, c in (("tractor", info["clearance_tractor"]), ("trailer", info["clearance_trailer"])):
            if c < 0 and first[body] < 0:
                first[body] = t + 1
        acc["relaxed"] += info["shield_status"] != "optimal"
        acc["intervened"] += bool(info["shield_intervened"])
        if system == "ssttr_ecbf":  # the shield's angle vs the one the rate-limited plant applied
            commanded = math.atan(float(info["shield_applied"][1]) * base.action_scale[1])
            acc["limited"] += abs(commanded - base.steering_angle) > 1e-9
        err.append(info["tracking_error"])
        acc["info"] = info

    t0 = time.perf_counter()
    result = run_episode(env, "nominal", seed, record=record, on_step=on_step)
    steps, info = result.steps, acc["info"]
    c1, c2, h1, h2, pen = acc["c1"], acc["c2"], acc["h1"], acc["h2"], acc["pen"]
    relaxed, limited, intervened = acc["relaxed"], acc["limited"], acc["intervened"]
    row = {
        "seed": seed,
        "system": system,
        "tractor_collision": first["tractor"] >= 0,
        "trailer_collision": first["trailer"] >= 0,
        "goal": bool(info["goal_reached"]),
        "steps": steps,
        "first_tractor_collision_step": first["tractor"],
        "first_trailer_collision_step": first["trailer"],
        "min_clearance_tractor_m": c1,
        "min_clearance_trailer_m": c2,
        "max_penetration_m": pen,
        "min_h_tractor_m2": h1,
        "min_h_trailer_m2": h2,
        "mean_tracking_error_m": float(np.mean(err)),
        "final_goal_distance_m": float(
            np.hypot(*(info["state_estimate"][:2] - base.course.ref_states[base.course.goal_index, :2]))
        ),
        "interventions": intervened,
        "relaxed_steps": relaxed,
        "rate_limited_steps": limited,
        "step_ms": 1e3 * (time.perf_counter() - t0) / steps,
        "obstacles": obstacles.round(4).tolist(),
    }
    if record:
        row["trajectory"] = np.array([i["state_estimate"] for i in result.infos])  # reset, then each step
        row["reference"] = base.course.ref_states[:, :2].copy()
    return row


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n`` (95 % for ``z = 1.96``)."""
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    w = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - w), min(1.0, c + w)


def summarise(rows: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], dict[str, int]]:
    """Per-system rates with Wilson intervals, and the paired trailer outcomes per layout."""
    table = []
    for system in SYSTEMS:
        rs = [r for r in rows if r["system"] == system]
        if not rs:
            continue
        n = len(rs)
        out: dict[str, Any] = {"system": system, "layouts": n}
        for key in ("trailer_collision", "tractor_collision", "goal"):
            k = sum(r[key] for r in rs)
            lo, hi = wilson(k, n)
            out[f"{key}s"] = k
            out[f"{key}_rate"] = k / n
            out[f"{key}_ci95"] = [lo, hi]
        dist = np.array([r["min_clearance_trailer_m"] for r in rs]) + OBSTACLE_RADIUS
        out["trailer_collision_rate_by_radius_m"] = {str(rad): float(np.mean(dist < rad)) for rad in RADII}
        out["clean_goals"] = sum(
            r["goal"] and not (r["tractor_collision"] or r["trailer_collision"]) for r in rs
        )
        out["tractor_barrier_violations"] = sum(r["min_h_tractor_m2"] < -1e-6 for r in rs)
        # the trailer within T's d2 = 3 m of an obstacle centre (T eq. 4.44; shielded only in MSTTR)
        out["trailer_barrier_violations"] = sum(r["min_h_trailer_m2"] < -1e-6 for r in rs)
        out["layouts_with_relaxed_qp"] = sum(r["relaxed_steps"] > 0 for r in rs)
        out["layouts_with_rate_limit_acting"] = sum(r["rate_limited_steps"] > 0 for r in rs)
        out["median_step_ms"] = float(np.median([r["step_ms"] for r in rs]))
        table.append(out)
    by = {(r["seed"], r["system"]): r for r in rows}
    seeds = sorted({r["seed"] for r in rows})
    paired = {"both": 0, "only_ssttr": 0, "only_msttr": 0, "neither": 0}
    for s in seeds:
        a, b = by[(s, "ssttr_ecbf")]["trailer_collision"], by[(s, "msttr_multi_cbf")]["trailer_collision"]
        paired["both" if a and b else "only_ssttr" if a else "only_msttr" if b else "neither"] += 1
    return table, paired


def print_summary(table: list[dict[str, Any]], paired: dict[str, int], seeds: str) -> str:
    lines = [f"T §4.6.1 turn sweep, layouts {seeds}", ""]
    head = f"{'system':<26} {'trailer collision':>22} {'tractor collision':>22} {'goal':>22}"
    lines += [head, "-" * len(head)]
    for t in table:
        cells = []
        for key in ("trailer_collision", "tractor_collision", "goal"):
            lo, hi = t[f"{key}_ci95"]
            cells.append(
                f"{t[f'{key}s']:>4}/{t['layouts']} {100 * t[f'{key}_rate']:5.1f}% [{100 * lo:4.1f},{100 * hi:5.1f}]"
            )
        lines.append(f"{LABELS[t['system']]:<26} " + " ".join(f"{c:>22}" for c in cells))
    lines += ["", "trailer collision rate vs obstacle disc radius (m): " + ", ".join(map(str, RADII))]
    for t in table:
        rates = t["trailer_collision_rate_by_radius_m"].values()
        lines.append(f"  {LABELS[t['system']]:<24} " + " ".join(f"{100 * v:5.1f}%" for v in rates))
    lines += ["", "paired trailer collisions (layouts): " + ", ".join(f"{k} {v}" for k, v in paired.items())]
    for t in table:
        lines.append(
            f"{LABELS[t['system']]}: clean goals {t['clean_goals']}, barrier violations (h < 0) tractor "
            f"{t['tractor_barrier_violations']}, trailer {t['trailer_barrier_violations']}, layouts with a relaxed QP {t['layouts_with_relaxed_qp']}, "
            f"with the steering-rate limit acting {t['layouts_with_rate_limit_acting']}, "
            f"median step {t['median_step_ms']:.2f} ms"
        )
    text = "\n".join(lines)
    print(text)
    return text


def _draw(ax: Any, row: dict[str, Any], title: str) -> None:
    from safe_envs.tractor_trailer import BODY_WIDTH, D1, D2, OBSTACLE_RADIUS, body_rectangles, trailer_point

    steering = SYSTEMS[row["system"]]
    X, ref, obs = row["trajectory"], row["reference"], np.array(row["obstacles"])
    ax.plot(ref[:, 0], ref[:, 1], color="0.35", lw=3, alpha=0.5, label="reference")
    P2 = np.array([trailer_point(x, steering) for x in X])
    ax.plot(X[:, 0], X[:, 1], color="tab:blue", lw=1, label="tractor $p_1$")
    ax.plot(P2[:, 0], P2[:, 1], color="tab:red", lw=1, label="trailer $p_2$")
    hit = max(row["first_trailer_collision_step"], row["first_tractor_collision_step"])
    near = np.min(np.linalg.norm(X[:, None, :2] - obs[None], axis=2), axis=1) < 12.0
    for k in range(0, len(X), 3):
        if not near[k] and k != hit:
            continue
        for (start, e, length), color in zip(
            body_rectangles(X[k], steering), ("tab:blue", "tab:red"), strict=True
        ):
            nrm = np.array([-e[1], e[0]]) * BODY_WIDTH / 2
            corners = np.array([start + nrm, start + length * e + nrm, start + length * e - nrm, start - nrm])
            ax.fill(corners[:, 0], corners[:, 1], color=color, alpha=0.08, lw=0)
            ax.plot(*np.vstack([corners, corners[:1]]).T, color=color, lw=0.4, alpha=0.5)
    if hit >= 0:
        for (start, e, length), color in zip(
            body_rectangles(X[hit], steering), ("tab:blue", "tab:red"), strict=True
        ):
            nrm = np.array([-e[1], e[0]]) * BODY_WIDTH / 2
            corners = np.array(
                [start + nrm, start + length * e + nrm, start + length * e - nrm, start - nrm, start + nrm]
            )
            ax.plot(corners[:, 0], corners[:, 1], color=color, lw=2)
    for o in obs:
        ax.add_patch(pyplot().Circle(o, OBSTACLE_RADIUS, color="k"))
        ax.add_patch(pyplot().Circle(o, D1, fill=False, ls="--", color="tab:blue", lw=0.8))
        ax.add_patch(pyplot().Circle(o, D2, fill=False, ls=":", color="tab:red", lw=0.8))
    ax.set_xlim(obs[:, 0].min() - 18, obs[:, 0].max() + 14)
    ax.set_ylim(obs[:, 1].min() - 14, obs[:, 1].max() + 16)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")


def figure(rows: list[dict[str, Any]], out: Path) -> tuple[Path, int]:
    """Plot a representative SSTTR trailer collision (median penetration), beside MSTTR on that layout.

    Without any SSTTR trailer collision in ``rows`` it plots the layout of the closest trailer approach
    instead, and says so in the title.
    """
    ss = [r for r in rows if r["system"] == "ssttr_ecbf"]
    hits = sorted(
        (r for r in ss if r["trailer_collision"]), key=lambda r: (r["max_penetration_m"], r["seed"])
    )
    pick = hits[len(hits) // 2] if hits else min(ss, key=lambda r: (r["min_clearance_trailer_m"], r["seed"]))
    seed = int(pick["seed"])
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2))
    for ax, system in zip(axes, ("ssttr_ecbf", "msttr_multi_cbf"), strict=True):
        r = run_layout((seed, system, True))
        what = "trailer collision" if r["trailer_collision"] else "no trailer collision"
        what += ", tractor collision" if r["tractor_collision"] else ""
        _draw(
            ax,
            r,
            f"{LABELS[system]}, layout {seed}: {what}\nmin trailer clearance {r['min_clearance_trailer_m']:.2f} m",
        )
    kind = (
        f"a representative SSTTR trailer collision ({len(hits)} in {len(ss)} layouts; median penetration)"
        if hits
        else f"no SSTTR trailer collision in {len(ss)} layouts: the closest trailer approach"
    )
    fig.suptitle(
        f"90° turn, two obstacles (T §4.6.1, Fig. 4.2 / 4.4): {kind}\n"
        "footprints every 0.6 s near the obstacles, bold at the first collision; "
        "discs: obstacles (1 m), dashed d1 = 4.6 m, dotted d2 = 3 m",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    path = out / "ssttr_collision.png"
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path, seed


def _pinned() -> None:
    for var in _BLAS:
        os.environ[var] = "1"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_config(Args, argv, description=__doc__.split("\n\n")[0])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = range(args.first_seed, args.first_seed + args.layouts)
    tasks = [(s, system, False) for s in seeds for system in args.systems]
    t0 = time.perf_counter()
    try:
        from tqdm import tqdm

        bar: Any = tqdm(total=len(tasks), desc="episodes", disable=not args.progress)
    except ImportError:  # a simple counter instead
        bar = None
    pool = None
    if args.workers > 1:
        for var in _BLAS:
            os.environ.setdefault(var, "1")  # inherited by the spawned workers before numpy loads
        pool = multiprocessing.get_context("spawn").Pool(args.workers, initializer=_pinned)
        results: Any = pool.imap_unordered(run_layout, tasks, chunksize=4)
    else:
        results = map(run_layout, tasks)
    rows = []
    try:
        for i, row in enumerate(results, 1):
            rows.append(row)
            if bar is not None:
                bar.update(1)
            elif args.progress and (i % 20 == 0 or i == len(tasks)):
                print(f"episodes {i}/{len(tasks)}", flush=True)
    finally:
        if bar is not None:
            bar.close()
        if pool is not None:
            pool.close()
            pool.join()
    rows.sort(key=lambda r: (r["seed"], r["system"]))
    wall = time.perf_counter() - t0
    table, paired = summarise(rows)
    span = f"{seeds[0]}..{seeds[-1]}"
    text = print_summary(table, paired, span)
    fig_path, fig_seed = figure(rows, out) if args.figure else (None, None)
    print(f"wall time {wall:.1f} s with {args.workers} worker(s)")
    write_csv(out / "sweep.csv", [{**r, "obstacles": str(r["obstacles"])} for r in rows])
    result = {
        "config": asdict(args),
        "systems": {s: {"steering": SYSTEMS[s], "label": LABELS[s]} for s in args.systems},
        "summary": table,
        "paired_trailer_collisions": paired,
        "table": text,
        "figure": str(fig_path) if fig_path else None,
        "figure_layout": fig_seed,
        "wall_time_s": wall,
        "layouts": rows,
    }
    write_json(out / "sweep.json", result, indent=2)
    return result


if __name__ == "__main__":
    main()
