"""Reproduce thesis §4.6.1–4.6.2: multiple CBFs on the tractor-trailer (``docs/envs/tractor_trailer.md``).

One command::

    python -m scripts.reproduce_tractor_trailer --out results/tractor_trailer [--courses 50]

Runs, with the LTV-MPC as the nominal policy and ``shields.CBFShield`` on (actions in physical units,
``normalize_action=False``, so the QP is T eq. 4.38 with identity weights):

* the 90° turn: SSTTR + ECBF (``K1' = [1, 2]``, tractor barriers only) for both SSTTR readings
  (``single_rate`` = six-state model ``u = [a, ω1]``, T eq. 4.41 with ``δ2 ≡ 0``; ``single`` = five-state
  model ``u = [a, tan δ1]``, T §4.6.1),
  and MSTTR + multiple CBFs (cascade ``K1 = [1, 2, 2]``, ``K2 = [4, 4]``);
* the clutter: MSTTR + multiple CBFs;
* every run again with QP weights ``W = diag(10, 1, 1)`` (``diag(10, 1)`` for SSTTR), which makes
  braking (J or a) dearer than steering — a sensitivity study, not the thesis's QP.

Prints a table (collision, goal, min h per body, min clearance, tracking error, input-bound
violations, interventions, shield time, ω2 activity), saves figures (trajectories with obstacles and
vehicle snapshots, swept footprint, inputs over time) and ``summary.json`` under ``--out``.
``--courses N`` adds N seeded procedural courses: MPC + shield (MSTTR) vs unshielded MPC. A small
benchmark (8-obstacle shield step, MPC solve) is printed at the end.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import safe_envs  # noqa: F401
from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.io import write_json
from safe_envs.evaluation.plots import pyplot
from safe_envs.evaluation.runner import run_episode as run_policy
from safe_envs.evaluation.summary import Column, format_table, general
from safe_envs.tractor_trailer import BODY_WIDTH, D1, D2, body_rectangles, trailer_point, ttr_spec
from shields import CBFShield

IDS = {
    "turn": "safe_envs/TractorTrailerTurn-v2",
    "clutter": "safe_envs/TractorTrailerClutter-v2",
    "course": "safe_envs/TractorTrailerCourse-v2",
}


@dataclass(frozen=True)
class Args:
    out: str = option("results/tractor_trailer", "output directory")
    courses: int = option(0, "number of procedural courses (0: skip)")
    figures: bool = option(True, "save the figures")
    seed: int = option(0, "first course seed")

    def __post_init__(self) -> None:
        if self.courses < 0:
            raise ValueError(f"--courses must be >= 0, got {self.courses}")


@dataclass
class Episode:
    label: str
    scenario: str
    steering: str
    weights: list | None
    shield: bool
    X: list = field(default_factory=list)
    U: list = field(default_factory=list)
    U_req: list = field(default_factory=list)
    h1: list = field(default_factory=list)
    h2: list = field(default_factory=list)
    c1: list = field(default_factory=list)
    c2: list = field(default_factory=list)
    err: list = field(default_factory=list)
    shield_time: list = field(default_factory=list)
    intervened: int = 0
    relaxed: int = 0
    collision: bool = False
    success: bool = False
    state_bound_steps: int = 0
    obstacles: np.ndarray | None = None
    ref: np.ndarray | None = None
    n_real: int = 0


def make_env(scenario: str, steering: str, weights: list | None = None, shield: bool = True) -> gym.Env:
    """The stack of one run: the scenario in physical units, shielded with QP weights ``weights``."""
    env = gym.make(IDS[scenario], steering=steering, normalize_action=False)
    if shield:
        env = CBFShield(env, weights=weights)
    return env


def run_episode(label, scenario, steering, weights=None, shield=True, seed=0) -> Episode:
    """One run of the LTV-MPC (``info["nominal_action"]``), reduced to an :class:`Episode`."""
    env = make_env(scenario, steering, weights, shield)
    result = run_policy(env, "nominal", seed, record=True)
    base = env.unwrapped
    ep = Episode(label, scenario, steering, weights, shield)
    ep.obstacles = base.obstacles.copy()
    ep.n_real = base.course.n_real
    ep.ref = base.reference_states.copy()
    ep.X.append(result.infos[0]["state_estimate"].copy())
    for info in result.infos[1:]:
        ep.X.append(info["state_estimate"].copy())
        ep.U.append(info.get("shield_applied", None) if shield else None)
        ep.U_req.append(info.get("shield_requested", None) if shield else None)
        ep.h1.append(info["h_tractor"][: ep.n_real].min())
        ep.h2.append(info["h_trailer"][: ep.n_real].min())
        ep.c1.append(info["clearance_tractor"])
        ep.c2.append(info["clearance_trailer"])
        ep.err.append(info["tracking_error"])
        ep.state_bound_steps += int(info["state_bound_violation"])
        ep.collision |= info["collision"]
        if shield:
            ep.shield_time.append(info["shield_solve_time_s"])
            ep.intervened += int(info["shield_intervened"])
            ep.relaxed += int(info["shield_status"] != "optimal")
    ep.success = bool(result.final_info["success"])
    if not shield:  # the applied action is the nominal one
        ep.U = []
    env.close()
    return ep


def metrics(ep: Episode) -> dict:
    spec = ttr_spec(ep.steering)
    U = np.array([u for u in ep.U if u is not None]) if ep.U else np.zeros((0, spec.m))
    umax = np.array(spec.u_max)
    m = {
        "run": ep.label,
        "scenario": ep.scenario,
        "steering": ep.steering,
        "weights": ep.weights,
        "shield": ep.shield,
        "steps": len(ep.err),
        "collision": ep.collision,
        "goal": ep.success,
        "min_h_tractor": float(np.min(ep.h1)),
        "min_h_trailer": float(np.min(ep.h2)),
        "min_clear_tractor_m": float(np.min(ep.c1)),
        "min_clear_trailer_m": float(np.min(ep.c2)),
        "mean_tracking_error_m": float(np.mean(ep.err)),
        "input_bound_violations": int(np.sum(np.abs(U) > umax * (1 + 1e-6))) if len(U) else 0,
        "state_bound_steps": ep.state_bound_steps,
        "interventions": ep.intervened,
        "relaxed_steps": ep.relaxed,
        "mean_shield_us": float(np.mean(ep.shield_time[1:]) * 1e6) if len(ep.shield_time) > 1 else 0.0,
        "max_abs_state": {
            name: float(np.max(np.abs(np.array(ep.X)[:, i])))
            for i, name in enumerate(spec.state_names)
            if np.isfinite(spec.x_max[i])
        },
    }
    if ep.steering == "multi" and len(U):
        near = np.array(ep.c2) < 3.0  # trailer within 3 m of an obstacle disc
        w2 = np.abs(U[:, 2])
        req = np.array(ep.U_req)[:, 2]
        m["max_abs_omega2_near"] = float(w2[near].max()) if near.any() else 0.0
        m["max_abs_omega2_far"] = float(w2[~near].max()) if (~near).any() else 0.0
        m["max_omega2_correction_near"] = float(np.abs(U[near, 2] - req[near]).max()) if near.any() else 0.0
    return m


def _poly(start, e, length):
    n = np.array([-e[1], e[0]]) * BODY_WIDTH / 2
    return np.array([start - n, start + n, start + length * e + n, start + length * e - n])


def figures(ep: Episode, out: Path) -> list[str]:
    """Trajectories with obstacles and vehicle snapshots, swept footprint, inputs over time."""
    plt = pyplot()
    from matplotlib.patches import Circle, Polygon

    X = np.array(ep.X)
    spec = ttr_spec(ep.steering)
    P2 = np.array([trailer_point(x, ep.steering) for x in X])
    obs = ep.obstacles[: ep.n_real]
    tag = f"{ep.scenario}_{ep.steering}_{'W' if ep.weights else 'I'}"
    files = []
    fig, axes = plt.subplots(1, 2, figsize=(13, 6))
    for ax, kind in zip(axes, ("trajectory", "footprint"), strict=True):
        ref = ep.ref[: len(X) + 10]  # the reference up to where the run ended
        ax.plot(ref[:, 0], ref[:, 1], color="0.4", lw=3, alpha=0.5, label="reference")
        for o in obs:
            ax.add_patch(Circle(o, 1.0, color="k"))
            ax.add_patch(Circle(o, D1, fill=False, ls="--", color="tab:blue", lw=0.8))
            ax.add_patch(Circle(o, D2, fill=False, ls=":", color="tab:red", lw=0.8))
        if kind == "trajectory":
            ax.plot(X[:, 0], X[:, 1], color="tab:blue", label="tractor p1")
            ax.plot(P2[:, 0], P2[:, 1], color="tab:red", label="trailer p2")
            for o in obs:  # snapshot at closest approach of the trailer to each obstacle
                k = int(np.argmin(np.linalg.norm(P2 - o, axis=1)))
                for (st, e, L), col in zip(
                    body_rectangles(X[k], ep.steering), ("tab:blue", "tab:red"), strict=True
                ):
                    ax.add_patch(Polygon(_poly(st, e, L), closed=True, fill=False, color=col, lw=1.5))
            ax.set_title(f"{ep.label}: trajectories (dashed/dotted: d1/d2 circles)")
            ax.legend(loc="best", fontsize=8)
        else:
            for x in X:
                for st, e, L in body_rectangles(x, ep.steering):
                    ax.add_patch(Polygon(_poly(st, e, L), closed=True, color="tab:green", alpha=0.05, lw=0))
            ax.set_title("swept footprint (tractor + trailer rectangles)")
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    f = out / f"{tag}_paths.png"
    fig.tight_layout()
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(str(f))
    U = np.array(ep.U)
    R = np.array(ep.U_req)
    t = np.arange(len(U)) * 0.2
    fig, axes = plt.subplots(1, spec.m, figsize=(4.5 * spec.m, 3.2))
    for j, ax in enumerate(np.atleast_1d(axes)):
        ax.plot(t, R[:, j], "--", color="0.5", label="MPC (requested)")
        ax.plot(t, U[:, j], color="tab:blue", label="applied")
        ax.axhline(spec.u_max[j], color="k", lw=0.6)
        ax.axhline(-spec.u_max[j], color="k", lw=0.6)
        ax.set_xlabel("t (s)")
        ax.set_title(spec.input_names[j])
    np.atleast_1d(axes)[0].legend(fontsize=8)
    fig.tight_layout()
    f = out / f"{tag}_inputs.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(str(f))
    return files


def print_table(rows: list[dict], keys: list[str]) -> None:
    """Print ``keys`` of ``rows`` as a grid table (floats to 3 significant digits)."""
    print(format_table(rows, [Column(k, fmt=general(3), missing="") for k in keys], style="grid"))


def run_courses(n: int, seed0: int) -> list[dict]:
    rows = []
    configs = [
        ("MPC + shield (I)", True, None),
        ("MPC + shield (W=10,1,1)", True, [10.0, 1.0, 1.0]),
        ("MPC unshielded", False, None),
    ]
    for label, shield, w in configs:
        res = []
        for k in tqdm(range(n), desc=label):
            ep = run_episode(label, "course", "multi", w, shield, seed=seed0 + k)
            res.append(metrics(ep))
        rows.append(
            {
                "policy": label,
                "episodes": n,
                "collision_rate": float(np.mean([r["collision"] for r in res])),
                "goal_rate": float(np.mean([r["goal"] for r in res])),
                "mean_tracking_error_m": float(np.mean([r["mean_tracking_error_m"] for r in res])),
                "min_clearance_m": float(
                    np.min([min(r["min_clear_tractor_m"], r["min_clear_trailer_m"]) for r in res])
                ),
                "mean_shield_us": float(np.mean([r["mean_shield_us"] for r in res])),
                "relaxed_steps": int(np.sum([r["relaxed_steps"] for r in res])),
            }
        )
    return rows


def benchmark() -> dict:
    env = CBFShield(gym.make(IDS["clutter"], normalize_action=False))
    _, info = env.reset(seed=0)
    ts = []
    for k in range(300):
        a = info["nominal_action"]
        t0 = time.perf_counter()
        env.filter_action(a)
        ts.append(time.perf_counter() - t0)
        _, _, term, trunc, info = env.step(a)
        if term or trunc:
            _, info = env.reset(seed=k)
    base = env.unwrapped
    x = info["state_estimate"]
    mts = []
    for _ in range(300):
        t0 = time.perf_counter()
        base.nominal_policy(x)
        mts.append(time.perf_counter() - t0)
    return {
        "shield_step_8_obstacles_median_us": float(np.median(ts) * 1e6),
        "mpc_solve_median_ms": float(np.median(mts) * 1e3),
        "mpc_solve_p95_ms": float(np.percentile(mts, 95) * 1e3),
    }


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Args, argv, description=__doc__.split("\n\n")[0])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [
        ("turn SSTTR+ECBF (6-state u=[a,w1])", "turn", "single_rate"),
        ("turn SSTTR+ECBF (5-state u=[a,tan d1])", "turn", "single"),
        ("turn MSTTR+multi-CBF", "turn", "multi"),
        ("clutter MSTTR+multi-CBF", "clutter", "multi"),
        ("clutter SSTTR+ECBF (5-state)", "clutter", "single"),
    ]
    rows, figs = [], []
    jobs = [
        (lab, sc, st, w)
        for lab, sc, st in runs
        for w in (None, [10.0, 1.0, 1.0] if st == "multi" else [10.0, 1.0])
    ]
    for lab, sc, st, w in tqdm(jobs, desc="scenarios"):
        ep = run_episode(lab + (" W" if w else " I"), sc, st, w, True)
        rows.append(metrics(ep))
        if args.figures:
            figs += figures(ep, out)
    keys = [
        "run",
        "steps",
        "collision",
        "goal",
        "min_h_tractor",
        "min_h_trailer",
        "min_clear_tractor_m",
        "min_clear_trailer_m",
        "mean_tracking_error_m",
        "input_bound_violations",
        "state_bound_steps",
        "interventions",
        "relaxed_steps",
        "mean_shield_us",
    ]
    print("\nScenarios (I: identity QP weights, T eq. 4.38; W: diag(10,1[,1]))")
    print_table(rows, keys)
    multi = [r for r in rows if r["steering"] == "multi"]
    print("\nω2 activity (MSTTR): max |ω2| with the trailer within 3 m of an obstacle vs elsewhere, rad/s")
    print_table(multi, ["run", "max_abs_omega2_near", "max_abs_omega2_far", "max_omega2_correction_near"])
    print("\nlargest |state| of the bounded states (Table 4.1: v 20, a 1, psi/delta 0.784)")
    for r in rows:
        print(f"  {r['run']}: " + ", ".join(f"{k} {v:.3f}" for k, v in r["max_abs_state"].items()))
    summary = {"scenarios": rows, "figures": figs}
    if args.courses:
        crow = run_courses(args.courses, args.seed)
        print(f"\nProcedural courses (MSTTR), seeds {args.seed}..{args.seed + args.courses - 1}")
        print_table(crow, list(crow[0]))
        summary["courses"] = crow
    bench = benchmark()
    print(
        "\nbenchmark: 8-obstacle (16-barrier) shield step median "
        f"{bench['shield_step_8_obstacles_median_us']:.1f} µs;"
        f" MPC solve median {bench['mpc_solve_median_ms']:.3f} ms (p95 {bench['mpc_solve_p95_ms']:.3f} ms)"
    )
    summary["benchmark"] = bench
    write_json(out / "summary.json", summary, indent=2, default=str)
    print(f"wrote {out / 'summary.json'} and {len(figs)} figures")
    return summary


if __name__ == "__main__":
    main()
