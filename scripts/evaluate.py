"""Evaluate policies with and without the CBF shield over seeded episodes (SPEC §6).

env id × policy (``nominal``, ``random``, ``zero``, ``max``) × shield (on/off) × seeds → a table of
violation rate (episodes with any true ``h < 0``), collision rate, min h, max penetration, intervention
rate, mean correction, relaxed/infeasible steps, success rate, return and shield time. ``--out DIR``
writes ``episodes.csv``, ``summary.csv``, ``summary.json`` and, per env, a plot of ``h`` and ``u`` over
one episode (``<env>_trace.png``) and, where the env renders ``rgb_array``, a frame (``<env>_frame.png``).

Policies: ``nominal`` is the env's own ``info["nominal_action"]``; ``random`` samples the action space
(seeded); ``zero`` applies the zero action (clipped into the space); ``max`` applies the upper action
bound in every input — a stress policy that pushes the system towards its limits.

Example::

    safe-envs-evaluate --envs safe_envs/ACC-v0 --seeds 10 --out results/acc
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

import safe_envs
from shields import CBFShield, RecordSafetyStatistics

POLICIES = ("nominal", "random", "zero", "max")


@dataclass
class EvalConfig:
    """Evaluation settings (CleanRL-style explicit config, STYLE.md 9)."""

    envs: list[str] = field(default_factory=lambda: ["safe_envs/ACC-v0"])
    policies: list[str] = field(default_factory=lambda: list(POLICIES))
    shield: list[str] = field(default_factory=lambda: ["off", "on"])
    seeds: int = 10
    seed0: int = 0
    solver: str = "auto"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    out: str | None = None
    progress: bool = True

    def validate(self) -> None:
        unknown = [e for e in self.envs if e not in gym.registry]
        if unknown:
            raise ValueError(f"unknown env ids {unknown}; registered: {sorted(safe_envs.ENV_IDS)}")
        bad = [p for p in self.policies if p not in POLICIES]
        if bad:
            raise ValueError(f"unknown policies {bad}; choose from {list(POLICIES)}")
        bad = [s for s in self.shield if s not in ("on", "off")]
        if bad:
            raise ValueError(f"shield must be 'on' and/or 'off', got {bad}")
        if self.seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {self.seeds}")


def make_env(env_id: str, shield: bool, solver: str, env_kwargs: dict, render: bool = False) -> gym.Env:
    """The whole wrapper stack of an evaluation run, in one place."""
    kwargs = dict(env_kwargs)
    if render:
        kwargs["render_mode"] = "rgb_array"
    env = gym.make(env_id, **kwargs)
    if shield:
        env = CBFShield(env, solver=solver)
    return RecordSafetyStatistics(env)


def policy_action(name: str, env: gym.Env, info: dict) -> np.ndarray:
    space = env.action_space
    if name == "nominal":
        return np.asarray(info["nominal_action"], dtype=space.dtype)
    if name == "random":
        return space.sample()
    if name == "zero":
        return np.clip(np.zeros(space.shape), space.low, space.high).astype(space.dtype)
    if name == "max":
        return space.high.astype(space.dtype).copy()
    raise ValueError(f"unknown policy {name!r}; choose from {list(POLICIES)}")


def run_episode(
    env: gym.Env, policy: str, seed: int, record: bool = False
) -> tuple[dict[str, Any], dict[str, list] | None]:
    """One seeded episode; returns ``info["episode"]`` and, if ``record``, the h/u trace."""
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    trace: dict[str, list] | None = {"h": [info["h"]], "u_req": [], "u": [], "t": [0]} if record else None
    steps = 0
    while True:
        a = policy_action(policy, env, info)
        obs, reward, terminated, truncated, info = env.step(a)
        steps += 1
        if trace is not None:
            trace["h"].append(info["h"])
            trace["u_req"].append(np.asarray(info.get("shield_requested", a), dtype=float))
            trace["u"].append(np.asarray(info.get("shield_applied", a), dtype=float))
            trace["t"].append(steps)
        if terminated or truncated:
            return dict(info["episode"]), trace


def summarise(rows: list[dict]) -> dict[str, Any]:
    def mean(key):
        vals = [float(r[key]) for r in rows]
        return float(np.mean(vals)) if vals else math.nan

    return {
        "episodes": len(rows),
        "violation_rate": mean("violated"),
        "collision_rate": mean("collision"),
        "min_h": float(np.min([r["min_h"] for r in rows])),
        "max_penetration": float(np.max([r["max_penetration"] for r in rows])),
        "intervention_rate": mean("intervention_rate"),
        "mean_correction": mean("mean_correction"),
        "relaxed_steps": int(np.sum([r["relaxed_steps"] for r in rows])),
        "infeasible_steps": int(np.sum([r["infeasible_steps"] for r in rows])),
        "success_rate": mean("success"),
        "return": mean("r"),
        "length": mean("l"),
        "shield_us": 1e6 * mean("mean_solve_time_s"),
    }


COLUMNS = [
    ("env", "{:<34}"),
    ("policy", "{:<8}"),
    ("shield", "{:<6}"),
    ("episodes", "{:>4}"),
    ("violation_rate", "{:>6.2f}"),
    ("collision_rate", "{:>6.2f}"),
    ("min_h", "{:>9.3g}"),
    ("max_penetration", "{:>8.3g}"),
    ("intervention_rate", "{:>6.2f}"),
    ("mean_correction", "{:>8.3g}"),
    ("relaxed_steps", "{:>5}"),
    ("infeasible_steps", "{:>5}"),
    ("success_rate", "{:>6.2f}"),
    ("return", "{:>9.3g}"),
    ("shield_us", "{:>7.1f}"),
]
HEADERS = {
    "env": "env",
    "policy": "policy",
    "shield": "shield",
    "episodes": "n",
    "violation_rate": "viol",
    "collision_rate": "coll",
    "min_h": "min h",
    "max_penetration": "max pen",
    "intervention_rate": "interv",
    "mean_correction": "mean |du|",
    "relaxed_steps": "relax",
    "infeasible_steps": "infea",
    "success_rate": "succ",
    "return": "return",
    "shield_us": "µs/step",
}


def format_table(summary: list[dict]) -> str:
    """Fixed-width text table of the summary rows."""
    head = []
    for key, fmt in COLUMNS:
        width = int(fmt[3:-1].split(".")[0].rstrip("sdfg"))
        head.append(HEADERS[key].rjust(width) if ">" in fmt else HEADERS[key].ljust(width))
    lines = [" ".join(head)]
    lines += [" ".join(fmt.format(row[key]) for key, fmt in COLUMNS) for row in summary]
    return "\n".join(lines)


def plot_trace(path: Path, env_id: str, traces: dict[str, dict], barrier_names: tuple[str, ...]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, tr in traces.items():
        h = np.asarray(tr["h"])
        t = np.asarray(tr["t"])
        style = "-" if "on" in label else "--"
        for j in range(h.shape[1]):
            axes[0].plot(t, h[:, j], style, label=f"{barrier_names[j]} ({label})")
        u = np.asarray(tr["u"])
        for j in range(u.shape[1]):
            axes[1].plot(t[1:], u[:, j], style, label=f"u{j} applied ({label})")
        if "on" in label:
            ur = np.asarray(tr["u_req"])
            for j in range(ur.shape[1]):
                axes[1].plot(t[1:], ur[:, j], ":", label=f"u{j} requested ({label})")
    axes[0].axhline(0.0, color="k", lw=0.8)
    axes[0].set_ylabel("h (true state)")
    axes[0].legend(fontsize=7)
    axes[1].set_ylabel("action")
    axes[1].set_xlabel("step")
    axes[1].legend(fontsize=7)
    fig.suptitle(env_id)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def evaluate(cfg: EvalConfig) -> tuple[list[dict], list[dict]]:
    """Run every combination; return (per-episode rows, summary rows)."""
    cfg.validate()
    runs = [
        (e, p, s, cfg.seed0 + k)
        for e in cfg.envs
        for p in cfg.policies
        for s in cfg.shield
        for k in range(cfg.seeds)
    ]
    rows: list[dict] = []
    traces: dict[str, dict[str, dict]] = {}
    envs: dict[tuple[str, str], gym.Env] = {}
    plot_policy = "max" if "max" in cfg.policies else cfg.policies[0]
    for env_id, policy, shield, seed in tqdm(runs, desc="episodes", disable=not cfg.progress):
        key = (env_id, shield)
        if key not in envs:
            envs[key] = make_env(env_id, shield == "on", cfg.solver, cfg.env_kwargs)
        record = cfg.out is not None and policy == plot_policy and seed == cfg.seed0
        ep, trace = run_episode(envs[key], policy, seed, record)
        if trace is not None:
            traces.setdefault(env_id, {})[f"{policy}, shield {shield}"] = trace
        rows.append({"env": env_id, "policy": policy, "shield": shield, "seed": seed, **ep})
    for env in envs.values():
        env.close()
    summary = []
    for e in cfg.envs:
        for p in cfg.policies:
            for s in cfg.shield:
                sel = [r for r in rows if r["env"] == e and r["policy"] == p and r["shield"] == s]
                summary.append({"env": e, "policy": p, "shield": s, **summarise(sel)})
    if cfg.out is not None:
        write_outputs(Path(cfg.out), cfg, rows, summary, traces)
    return rows, summary


def write_outputs(out: Path, cfg: EvalConfig, rows, summary, traces) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name, data in (("episodes.csv", rows), ("summary.csv", summary)):
        with open(out / name, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(data[0]))
            writer.writeheader()
            writer.writerows(data)
    with open(out / "summary.json", "w") as fh:
        json.dump({"config": asdict(cfg), "summary": summary}, fh, indent=2, default=float)
    for env_id, tr in traces.items():
        slug = env_id.split("/")[-1]
        names = gym.make(env_id, **cfg.env_kwargs).unwrapped.safety_model.barrier_names
        plot_trace(out / f"{slug}_trace.png", env_id, tr, names)
        save_frame(out / f"{slug}_frame.png", env_id, cfg)


def save_frame(path: Path, env_id: str, cfg: EvalConfig) -> None:
    """Save one rendered frame (shielded nominal policy, mid-episode) if the env renders rgb_array."""
    spec = gym.spec(env_id)
    env_cls = gym.envs.registration.load_env_creator(spec.entry_point)
    modes = getattr(env_cls, "metadata", {}).get("render_modes", [])
    if "rgb_array" not in modes:
        return
    env = make_env(env_id, True, cfg.solver, cfg.env_kwargs, render=True)
    _, info = env.reset(seed=cfg.seed0)
    for _ in range(20):
        _, _, term, trunc, info = env.step(policy_action("nominal", env, info))
        if term or trunc:
            break
    frame = env.render()
    env.close()
    if frame is None:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(path, np.asarray(frame))


def parse_args(argv: list[str] | None = None) -> EvalConfig:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", nargs="+", default=["safe_envs/ACC-v0"], help="env ids, or 'all'")
    ap.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    ap.add_argument("--shield", nargs="+", default=["off", "on"], choices=["on", "off"])
    ap.add_argument("--seeds", type=int, default=10, help="episodes per combination (seeds seed0…)")
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument(
        "--solver",
        default="auto",
        help="QP backend: auto, native, daqp, quadprog, proxsuite, qpsolvers:<name>",
    )
    ap.add_argument("--env-kwargs", default="{}", help="JSON dict of constructor arguments for every env")
    ap.add_argument("--out", default=None, help="directory for CSV/JSON and plots")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    envs = sorted(safe_envs.ENV_IDS) if args.envs == ["all"] else args.envs
    try:
        env_kwargs = json.loads(args.env_kwargs)
    except json.JSONDecodeError as exc:
        ap.error(f"--env-kwargs must be a JSON object: {exc}")
    if not isinstance(env_kwargs, dict):
        ap.error(f"--env-kwargs must be a JSON object, got {args.env_kwargs!r}")
    return EvalConfig(
        envs=envs,
        policies=args.policies,
        shield=args.shield,
        seeds=args.seeds,
        seed0=args.seed0,
        solver=args.solver,
        env_kwargs=env_kwargs,
        out=args.out,
        progress=not args.no_progress,
    )


def main(argv: list[str] | None = None) -> None:
    cfg = parse_args(argv)
    _, summary = evaluate(cfg)
    print(format_table(summary))
    if cfg.out:
        print(f"\nwrote {cfg.out}/episodes.csv, summary.csv, summary.json and plots")


if __name__ == "__main__":
    main()
