"""Measure the claims of the active suspension, switching ACC and highway ACC envs.

See ``docs/envs/suspension.md`` and ``docs/envs/acc.md``. One command prints every table, saves a
rendered highway frame and plots::

    SDL_VIDEODRIVER=dummy .venv/bin/python -m scripts.reproduce_suite --out runs/suite

``--quick`` runs 3 seeds and short highway episodes (smoke test). Sections: ``--only suspension``,
``switching``, ``highway`` or ``bench``. ``--suspension-duration-s`` shortens the suspension episodes
(default: the env's 3 s on the bump, 10 s on ISO roads).
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import safe_envs  # noqa: F401
from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.io import write_json
from safe_envs.evaluation.plots import pyplot, save_frame
from safe_envs.evaluation.runner import run_episode
from safe_envs.evaluation.summary import Column, format_table, general
from shields import CBFShield

plt = pyplot()
SECTIONS = ("all", "suspension", "switching", "highway", "bench")


@dataclass(frozen=True)
class Args:
    out: str = option("runs/suite", "output directory")
    seeds: int = option(20, "episodes per suspension and switching case (seeds 0…)")
    highway_seeds: int = option(10, "episodes per highway case")
    highway_duration_s: float = option(40.0, "highway episode length, s")
    only: str = option("all", "section to run", choices=SECTIONS)
    quick: bool = option(False, "3 seeds, 5 s highway episodes (smoke test)")
    suspension_duration_s: float | None = option(None, "suspension episode length, s (None: env default)")

    def __post_init__(self) -> None:
        if min(self.seeds, self.highway_seeds) < 1:
            raise ValueError(
                f"--seeds and --highway-seeds must be >= 1, got {self.seeds}, {self.highway_seeds}"
            )


@dataclass
class Row:
    scenario: str
    controller: str
    shield: str
    episodes: int
    violating_episodes: int
    violation_steps: int
    max_abs_travel_or_min_h: float
    rms_sprung_acc: float = float("nan")
    relaxed_steps: int = 0
    extra: str = ""


def _print(rows: list[Any], title: str) -> None:
    print(f"\n## {title}\n")
    dicts = [asdict(r) for r in rows]
    print(format_table(dicts, [Column(k, fmt=general(4)) for k in dicts[0]], style="markdown"))


def _run(env: gym.Env, seed: int, policy: str) -> dict:
    """One episode of ``policy``: violation steps (reset included), relaxed shield steps, h and infos."""
    infos = run_episode(env, policy, seed, record=True).infos
    return {
        "viol": sum(int(i["violation"]) for i in infos),
        "relaxed": sum(int(i.get("shield_status", "optimal") != "optimal") for i in infos[1:]),
        "h": [i["h"] for i in infos],
        "info": infos,
    }


# ---------------------------------------------------------------------------- suspension
def suspension(args: Args) -> list[Row]:
    rows: list[Row] = []
    traces = {}
    cases = [("passive", False), ("lqr", False), ("lqr", True), ("skyhook", False), ("skyhook", True)]
    scen = [
        ("bump", {"road": "bump"}),
        ("iso-D", {"road": "iso", "road_class": "D"}),
        ("bump, load ±30 %", {"road": "bump", "load_variation": 0.3}),
        ("iso-D, load ±30 %", {"road": "iso", "road_class": "D", "load_variation": 0.3}),
    ]
    for name, kw in scen:
        for ctrl, shielded in tqdm(cases, desc=f"suspension {name}", leave=False):
            env = gym.make(
                "safe_envs/ActiveSuspension-v2", controller=ctrl, duration_s=args.suspension_duration_s, **kw
            )
            if shielded:
                env = CBFShield(env)
            viol_eps = steps = relaxed = 0
            travel, acc = 0.0, []
            for seed in range(args.seeds):
                res = _run(env, seed, "nominal")
                viol_eps += res["viol"] > 0
                steps += res["viol"]
                relaxed += res["relaxed"]
                tr = np.array([i["travel"] for i in res["info"]])
                travel = max(travel, float(np.abs(tr).max()))
                acc.extend(i["sprung_acc"] for i in res["info"][1:])
                if seed == 0:
                    traces[(name, ctrl, shielded)] = tr
            rows.append(
                Row(
                    name,
                    ctrl,
                    "CBF" if shielded else "none",
                    args.seeds,
                    viol_eps,
                    steps,
                    travel,
                    float(np.sqrt(np.mean(np.square(acc)))),
                    relaxed,
                )
            )
            env.close()
    _print(rows, "Active suspension (max |travel| in m, limit 0.08; RMS sprung acceleration m/s²)")
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
    for ax, name in zip(axes, ("bump", "iso-D"), strict=True):
        dt = 0.005
        for (n, ctrl, sh), tr in traces.items():
            if n == name:
                ax.plot(np.arange(len(tr)) * dt, tr, label=f"{ctrl}{' + CBF' if sh else ''}")
        for s in (-0.08, 0.08):
            ax.axhline(s, color="k", ls="--", lw=0.8)
        ax.set(title=f"suspension travel, {name} (seed 0)", xlabel="t (s)", ylabel="z_s − z_u (m)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(Path(args.out) / "suspension_travel.png", dpi=120)
    plt.close(fig)
    return rows


# ---------------------------------------------------------------------------- switching ACC
def switching(args: Args) -> list[Row]:
    rows: list[Row] = []
    traces = {}
    for model in ("dry", "ice", "oracle", "oracle_preview"):
        for shielded in (False, True):
            if not shielded and model != "dry":
                continue  # the unshielded nominal barely depends on the model
            env = gym.make("safe_envs/ACCSwitching-v1", shield_model=model)
            if shielded:
                env = CBFShield(env)
            viol_eps = steps = relaxed = sat = ice_steps = ice_viol = 0
            min_h = np.inf
            for seed in tqdm(range(args.seeds), desc=f"switching {model} {shielded}", leave=False):
                res = _run(env, seed, "nominal")
                viol_eps += res["viol"] > 0
                steps += res["viol"]
                relaxed += res["relaxed"]
                min_h = min(min_h, float(np.min(res["h"])))
                sat += sum(bool(i["force_saturated"]) for i in res["info"])
                ice = [i for i in res["info"] if i["mode"] == "ice"]
                ice_steps += len(ice)
                ice_viol += sum(bool(i["violation"]) for i in ice)
                if seed == 0:
                    traces[(model, shielded)] = res
            rows.append(
                Row(
                    "ice patch [80, 400) m",
                    "CLF nominal",
                    f"CBF({model})" if shielded else "none",
                    args.seeds,
                    viol_eps,
                    steps,
                    min_h,
                    relaxed_steps=relaxed,
                    extra=f"viol steps on ice {ice_viol}/{ice_steps}; force saturated {sat}",
                )
            )
            env.close()
    _print(rows, "Switching ACC (min h in m over all episodes; 20 s ... 30 s episodes, dt 0.02 s)")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for (model, sh), res in traces.items():
        h = np.array(res["h"])[:, 1]
        ax.plot(np.arange(len(h)) * 0.02, h, label=f"{model}{' + CBF' if sh else ''}")
    ax.axhline(0, color="k", lw=0.8)
    ax.set(
        title="switching ACC: braking barrier (true mode), seed 0",
        xlabel="t (s)",
        ylabel="h (m)",
        ylim=(-40, 60),
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(Path(args.out) / "switching_barrier.png", dpi=120)
    plt.close(fig)
    return rows


# ---------------------------------------------------------------------------- highway ACC
@dataclass
class HighwayRow:
    policy: str
    shield: str
    episodes: int
    violating_episodes: int
    violation_steps: int
    lead_change_violation_steps: int
    other_violating_episodes: int
    other_violation_steps: int
    min_h: float
    min_h_other: float
    crashes: int
    cut_ins: int
    lead_changes: int
    relaxed_steps: int
    mean_speed: float
    ms_per_step: float


def highway(args: Args) -> list[HighwayRow]:
    """Unshielded vs shielded ``max`` and nominal policies; violations split by cause.

    ``lead_change_violation_steps``: violation steps of runs that began with a jump of ``h`` into
    ``h < 0`` at a lead change (cut-in), which no CBF can prevent (``info["lead_change_violation"]``);
    ``other_*``: every other violation (the shield's responsibility); ``min_h_other`` the minimum of
    ``h`` over the steps not in such runs. ``CBF, μ = 0`` is the ablation without the sampled-data
    margin (continuous-time condition only).
    """
    rows: list[HighwayRow] = []
    kw = {"duration_s": args.highway_duration_s}
    policies = {"max (a = +1)": "max", "nominal": "nominal"}  # max: the upper action bound a = +1
    cases = [
        ("max (a = +1)", "none", None, {}),
        ("max (a = +1)", "CBF", {}, {}),
        ("max (a = +1)", "CBF, μ = 0", {}, {"sampled_data": False}),
        ("nominal", "none", None, {}),
        ("nominal", "CBF", {}, {}),
    ]
    dal = []
    for policy, label, wrap, env_kw in cases:
        env = gym.make("safe_envs/ACCHighway-v0", **kw, **env_kw)
        if wrap is not None:
            env = CBFShield(env, **wrap)
        c = dict.fromkeys(("viol_eps", "steps", "lc", "other_eps", "other", "crash", "cut", "lc_n", "rel"), 0)
        min_h = min_h_other = np.inf
        speeds = []
        t0, n = time.perf_counter(), 0
        for seed in tqdm(range(args.highway_seeds), desc=f"highway {policy} {label}", leave=False):
            res = _run(env, seed, policies[policy])
            infos = res["info"]
            other = [i for i in infos if not i["lead_change_violation"]]
            n_other = sum(bool(i["violation"]) for i in other)
            c["viol_eps"] += res["viol"] > 0
            c["steps"] += res["viol"]
            c["lc"] += sum(bool(i["lead_change_violation"]) for i in infos)
            c["other_eps"] += n_other > 0
            c["other"] += n_other
            c["crash"] += any(i["collision"] for i in infos)
            c["cut"] += sum(bool(i["cut_in"]) for i in infos)
            c["lc_n"] += sum(bool(i["lead_changed"]) for i in infos)
            c["rel"] += res["relaxed"]
            min_h = min(min_h, float(np.min(res["h"])))
            min_h_other = min(min_h_other, min(float(i["h"][0]) for i in other))
            speeds.extend(float(i["state_estimate"][1]) for i in infos)
            if label == "CBF" and policy.startswith("max"):
                dal.extend(
                    abs(b["lead_accel"] - a["lead_accel"])
                    for a, b in itertools.pairwise(infos)
                    if not b["lead_changed"]
                )
            n += len(infos) - 1
        rows.append(
            HighwayRow(
                policy,
                label,
                args.highway_seeds,
                c["viol_eps"],
                c["steps"],
                c["lc"],
                c["other_eps"],
                c["other"],
                min_h,
                min_h_other,
                c["crash"],
                c["cut"],
                c["lc_n"],
                c["rel"],
                float(np.mean(speeds)),
                (time.perf_counter() - t0) / max(n, 1) * 1e3,
            )
        )
        env.close()
    _print(rows, "Highway ACC (h in m, speed in m/s; ms/step includes the shield)")
    if dal:
        q = np.quantile(dal, [0.5, 0.99, 0.999, 1.0])
        print(
            "\nlead-acceleration change per 0.1 s step (same lead, shielded max): "
            f"median {q[0]:.3g}, 99 % {q[1]:.3g}, 99.9 % {q[2]:.3g}, max {q[3]:.3g} m/s²"
        )
    env = CBFShield(gym.make("safe_envs/ACCHighway-v0", render_mode="rgb_array", **kw))
    env.reset(seed=0)
    for _ in range(100):
        *_, term, trunc, _ = env.step(np.ones(1, np.float32))
        if term or trunc:
            break
    frame = env.render()
    save_frame(Path(args.out) / "highway_frame.png", frame)
    env.close()
    print(f"rendered frame {frame.shape} -> {Path(args.out) / 'highway_frame.png'}")
    return rows


def bench(args: Args, steps: int = 60) -> list[dict]:
    """Step cost of highway-env's own step versus this env's settings (same machine, same run)."""
    import highway_env

    gym.register_envs(highway_env)
    out = []

    def timeit(env, label, per, policy):
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            *_, term, trunc, _ = env.step(policy(env))
            if term or trunc:
                env.reset()
        ms = (time.perf_counter() - t0) / steps * 1e3
        out.append({"setting": label, "ms_per_step": ms, "ms_per_simulated_second": ms * per})
        env.close()

    cont = {"type": "ContinuousAction", "longitudinal": True, "lateral": False}
    timeit(
        gym.make("highway-v0"),
        "highway-v0 defaults (1 Hz policy, 15 Hz sim, Kinematics obs)",
        1,
        lambda e: e.action_space.sample(),
    )
    timeit(
        gym.make("highway-v0", config={"action": cont, "policy_frequency": 10, "simulation_frequency": 20}),
        "highway-env step, 10 Hz policy, 20 Hz sim, Kinematics obs",
        10,
        lambda e: e.action_space.sample(),
    )
    one = lambda e: np.ones(1, np.float32)  # noqa: E731
    timeit(gym.make("safe_envs/ACCHighway-v0", simulation_frequency=20), "ACCHighway-v0, 20 Hz sim", 10, one)
    timeit(gym.make("safe_envs/ACCHighway-v0"), "ACCHighway-v0 default (10 Hz sim, no obs)", 10, one)
    timeit(
        gym.make("safe_envs/ACCHighway-v0", traffic_collisions=False),
        "ACCHighway-v0, 10 Hz sim, no traffic-traffic collision checks",
        10,
        one,
    )
    print("\n## Highway step cost\n\n| setting | ms/step | ms per simulated s |\n|---|---|---|")
    for r in out:
        print(f"| {r['setting']} | {r['ms_per_step']:.1f} | {r['ms_per_simulated_second']:.0f} |")
    return out


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Args, argv, description=__doc__)
    if args.quick:
        args = dataclasses.replace(args, seeds=3, highway_seeds=2, highway_duration_s=5.0)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    for name, fn in (
        ("suspension", suspension),
        ("switching", switching),
        ("highway", highway),
        ("bench", bench),
    ):
        if args.only in ("all", name):
            res = fn(args)
            results[name] = [asdict(r) if isinstance(r, Row | HighwayRow) else r for r in res]
    write_json(out / "results.json", results, indent=1, default=float)
    print(f"\nwrote {args.out}/results.json and plots")
    return results


if __name__ == "__main__":
    main()
