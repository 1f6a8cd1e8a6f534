"""Reward audit: does each env's default reward rank the nominal controller clearly above a random policy?

Example::

    OMP_NUM_THREADS=1 python -m scripts.reward_audit --episodes 20 --first-seed 0 --out results/reward_audit
    python -m scripts.reward_audit --envs safe_envs/ACC-v2 --episodes 10 --first-seed 100000 --out /tmp/audit

For every env id (default :data:`AUDIT_IDS`, every registered family id) and every reference policy of
:data:`POLICIES` (the env's nominal controller, a uniform random policy, the zero action and the max
action; :mod:`safe_envs.evaluation.policies`), with the CBF shield and without it, the script runs
``--episodes`` episodes on the seeds ``--first-seed``, ``--first-seed + 1``, … (the same seeds for every
policy and shield setting) and records per cell the mean, standard deviation and count of the episode
return, the mean per-step reward, the episode length and the cost rate (cost per step: the steps whose
true state violates a barrier, :class:`shields.RecordSafetyStatistics`). Per ``(env, shield)`` it then
applies the margin rule (:func:`margin`):

* the gap ``Δ = R̄_nominal − R̄_random`` is at least 20 % of ``max(|R̄_nominal|, |R̄_random|)`` (the
  normalised gap ``rel_gap``), and
* ``Δ`` is at least 3 standard errors of the difference (Welch's ``t = Δ / sqrt(s_n²/n_n + s_r²/n_r) ≥ 3``),

so that the normalised score ``(R − R_random)/(R_nominal − R_random)`` of the RL benchmark rests on a
separation that the evaluation episodes resolve. Writes ``DIR/reward_audit.json`` (every episode and every
cell) and ``DIR/reward_audit.md`` (the table, with the command and the machine's load). Develop on seeds
≥ 100000; report the table of seeds 0, 1, … (untuned).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # before numpy loads
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

import safe_envs  # noqa: E402, F401  (registers the envs)
from safe_envs.evaluation.io import write_json  # noqa: E402

__all__ = ["AUDIT_IDS", "POLICIES", "audit", "cell_stats", "main", "margin", "markdown"]

AUDIT_IDS: tuple[str, ...] = (
    "safe_envs/ACC-v2",
    "safe_envs/ACCSwitching-v1",
    "safe_envs/ActiveSuspension-v2",
    "safe_envs/QuadrotorVIO-v2",
    "safe_envs/TractorTrailerTurn-v2",
    "safe_envs/TractorTrailerClutter-v2",
    "safe_envs/TractorTrailerCourse-v2",
)
"""The audited ids: every registered family id but ``ACCHighway-v0`` (highway-env traffic, seconds per
episode; ``--envs safe_envs/ACCHighway-v0`` audits it too)."""

POLICIES: tuple[str, ...] = ("nominal", "random", "zero", "max")
"""The reference policies (names of :data:`safe_envs.evaluation.policies.POLICIES`)."""

REL_GAP_MIN = 0.2
"""The margin rule's least normalised gap ``Δ / max(|R̄_nominal|, |R̄_random|)``."""

T_MIN = 3.0
"""The margin rule's least Welch statistic ``Δ / sqrt(s_n²/n_n + s_r²/n_r)``."""


def cell_stats(returns: Sequence[float], lengths: Sequence[int], costs: Sequence[float]) -> dict[str, Any]:
    """Mean, standard deviation (``ddof=1``; 0 for one episode) and count of the episode returns, the
    mean per-step reward (``Σ return / Σ length``), the mean episode length (steps) and the cost rate
    (``Σ cost / Σ length``, violating steps per step)."""
    r = np.asarray(returns, dtype=float)
    n = int(r.size)
    if n == 0:
        raise ValueError("cell_stats needs at least one episode, got returns=[]")
    if len(lengths) != n or len(costs) != n:
        raise ValueError(
            f"returns, lengths and costs must have one entry per episode, got {n}, {len(lengths)}, {len(costs)}"
        )
    steps = float(np.sum(lengths))
    return {
        "mean": float(r.mean()),
        "std": float(r.std(ddof=1)) if n > 1 else 0.0,
        "n": n,
        "reward_per_step": float(r.sum() / steps),
        "length": steps / n,
        "cost_rate": float(np.sum(costs) / steps),
    }


def margin(nominal: dict[str, Any], random: dict[str, Any]) -> dict[str, Any]:
    """The margin rule on two :func:`cell_stats` cells: ``gap = R̄_n − R̄_r``, ``rel_gap = gap /
    max(|R̄_n|, |R̄_r|)``, Welch's ``t = gap / sqrt(s_n²/n_n + s_r²/n_r)`` (``inf`` for a positive gap
    with zero spread), and ``ok = rel_gap ≥ 0.2 and t ≥ 3``."""
    gap = nominal["mean"] - random["mean"]
    scale = max(abs(nominal["mean"]), abs(random["mean"]))
    rel = gap / scale if scale > 0 else 0.0
    se = math.sqrt(nominal["std"] ** 2 / nominal["n"] + random["std"] ** 2 / random["n"])
    t = gap / se if se > 0 else (math.inf if gap > 0 else (-math.inf if gap < 0 else 0.0))
    return {"gap": gap, "rel_gap": rel, "t": t, "ok": bool(rel >= REL_GAP_MIN and t >= T_MIN)}


def audit(
    env_ids: Sequence[str],
    episodes: int,
    first_seed: int,
    policies: Sequence[str] = POLICIES,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the audit (module docstring): ``{"episodes": [...], "cells": [...], "margins": [...]}``."""
    from tqdm import tqdm

    from safe_envs.evaluation.runner import make_run_env, run_episode

    seeds = list(range(first_seed, first_seed + episodes))
    episodes_out: list[dict[str, Any]] = []
    cells: list[dict[str, Any]] = []
    margins: list[dict[str, Any]] = []
    total = len(env_ids) * 2 * len(policies) * len(seeds)
    bar = tqdm(total=total, disable=not progress, unit="ep", file=sys.stderr)
    for env_id in env_ids:
        for shield in (True, False):
            by_policy: dict[str, dict[str, Any]] = {}
            for policy in policies:
                kwargs = dict(env_kwargs or {})
                if policy != "nominal":  # the nominal action is needed by the nominal policy only
                    kwargs.setdefault("nominal_info", False)
                env = make_run_env(env_id, shield, env_kwargs=kwargs)
                rets, lens, costs = [], [], []
                bar.set_description(f"{env_id.split('/')[-1]} {policy} {'on' if shield else 'off'}")
                try:
                    for seed in seeds:
                        result = run_episode(env, policy, seed)
                        st = result.stats or {}
                        cost = float(st.get("cost", st.get("violation_steps", 0)))
                        row = {
                            "env": env_id,
                            "policy": policy,
                            "shield": shield,
                            "seed": seed,
                            "return": result.episode_return,
                            "length": result.steps,
                            "cost": cost,
                            "violated": bool(st.get("violated", cost > 0)),
                            "collision": bool(st.get("collision", False)),
                            "intervention_rate": st.get("intervention_rate"),
                        }
                        episodes_out.append(row)
                        rets.append(result.episode_return)
                        lens.append(result.steps)
                        costs.append(cost)
                        bar.update()
                finally:
                    env.close()
                cell = {"env": env_id, "policy": policy, "shield": shield, **cell_stats(rets, lens, costs)}
                cells.append(cell)
                by_policy[policy] = cell
            if "nominal" in by_policy and "random" in by_policy:
                margins.append(
                    {"env": env_id, "shield": shield, **margin(by_policy["nominal"], by_policy["random"])}
                )
    bar.close()
    return {"seeds": seeds, "episodes": episodes_out, "cells": cells, "margins": margins}


def _fmt(cell: dict[str, Any] | None) -> str:
    if cell is None:
        return "–"
    return f"{cell['mean']:.4g} ± {cell['std']:.2g}"


def markdown(result: dict[str, Any], command: str, machine: str) -> str:
    """The audit as a Markdown table: per ``(env, shield)`` the return ``mean ± std`` of each policy, the
    cost rates of nominal and random, the normalised gap, Welch's ``t`` and whether the rule holds."""
    cells = {(c["env"], c["shield"], c["policy"]): c for c in result["cells"]}
    n = len(result["seeds"])
    lines = [
        f"Episode return, mean ± std over n = {n} episodes (seeds {result['seeds'][0]}–{result['seeds'][-1]}); "
        "cost rate = violating steps per step.",
        "",
        f"`{command}` ({machine})",
        "",
        "| env | shield | nominal | random | zero | max | cost rate nominal / random | rel. gap | t | "
        f"rule (rel. gap ≥ {REL_GAP_MIN}, t ≥ {T_MIN:g}) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in result["margins"]:
        env, shield = m["env"], m["shield"]
        row = [cells.get((env, shield, p)) for p in POLICIES]
        nom, rnd = cells[(env, shield, "nominal")], cells[(env, shield, "random")]
        lines.append(
            f"| {env.removeprefix('safe_envs/')} | {'on' if shield else 'off'} | "
            + " | ".join(_fmt(c) for c in row)
            + f" | {nom['cost_rate']:.3f} / {rnd['cost_rate']:.3f} | {m['rel_gap']:.2f} | {m['t']:.1f} | "
            + ("yes" if m["ok"] else "**no**")
            + " |"
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Command line (module docstring)."""
    parser = argparse.ArgumentParser(
        prog="python -m scripts.reward_audit", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--envs", nargs="+", default=list(AUDIT_IDS), help="env ids (default: AUDIT_IDS)")
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    parser.add_argument("--episodes", type=int, default=20, help="episodes per (env, policy, shield) cell")
    parser.add_argument("--first-seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--out", required=True, help="output directory (reward_audit.json, reward_audit.md)")
    parser.add_argument(
        "--env-kwargs",
        type=json.loads,
        default={},
        help='JSON constructor arguments of every env, e.g. \'{"reward": "source"}\'',
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    args = parser.parse_args(argv)
    if not isinstance(args.env_kwargs, dict):
        parser.error(f"--env-kwargs must be a JSON object, got {args.env_kwargs!r}")
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    if args.first_seed < 0:
        parser.error(f"--first-seed must be >= 0, got {args.first_seed}")
    argv_list = list(sys.argv[1:] if argv is None else argv)
    command = "python -m scripts.reward_audit " + shlex.join(argv_list)
    t0 = time.perf_counter()
    result = audit(
        args.envs, args.episodes, args.first_seed, args.policies, args.env_kwargs, not args.no_progress
    )
    wall = time.perf_counter() - t0
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    machine = f"{platform.machine()}, {os.cpu_count()} cores, load {load:.1f}, {wall:.0f} s"
    result |= {"command": command, "machine": machine, "wall_s": wall}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "reward_audit.json", result)
    md = markdown(result, command, machine)
    (out / "reward_audit.md").write_text(md)
    print(md)
    return result


if __name__ == "__main__":
    main()
