"""The suspension's travel at every plant sub-step under the backup shield, per row grid and policy.

For each road, row grid (``backup_grid``: ``samples``, the 0.2.0 rows checked at the control samples
only, and ``substeps``, the rows checked at every plant sub-step) and policy, the shielded
``ActiveSuspension-v2`` (``CBFShield``, default settings) runs ``--seeds`` episodes from seed
``--start``; it reports the largest travel past the limit at the plant's 1 ms sub-steps
(``env.unwrapped.substep_travel``, mm; ≤ 0 means inside), the rides with any sub-step past the limit
by more than the 1e-9 m rounding tolerance, the relaxed steps, the mean intervention rate, the mean
return and RMS body acceleration, and the mean time of one shield step::

    python -m scripts.suspension_substeps --seeds 30
    python -m scripts.suspension_substeps --roads bump --policies max --seeds 2   # quick form
    python -m scripts.suspension_substeps --cost                                  # µs per row build

``--cost`` times :func:`~safe_envs.suspension.backup_safety_params` for one state (the rows the shield
reads each step) per grid instead. Policies: those of :mod:`safe_envs.evaluation.policies`; the
attackers that need the shield (``search``) are given the shielded stack.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.evaluation.runner import make_run_env, run_episode
from safe_envs.suspension import ActiveSuspensionEnv
from safe_envs.suspension.travel import GRIDS, backup_safety_params
from scripts.timing import StepClock

ENV_ID = "safe_envs/ActiveSuspension-v2"
TOL = 1e-9  # m: the env's rounding tolerance on the travel limit


def ride(road: str, grid: str, policy: str, seed: int) -> dict[str, Any]:
    """One shielded ride: travel excess at the sub-steps (m), stats, return, RMS body acceleration."""
    env = make_run_env(ENV_ID, True, env_kwargs={"road": road, "backup_grid": grid})
    plant = env.unwrapped
    assert isinstance(plant, ActiveSuspensionEnv)
    z_max = plant.params.z_max
    excess, acc = [-np.inf], []

    def on_step(t: int, obs: Any, action: Any, reward: float, info: dict[str, Any]) -> None:
        excess[0] = max(excess[0], float(np.max(np.abs(plant.substep_travel))) - z_max)
        acc.append(info["sprung_acc"])

    clock = StepClock(env)
    result = run_episode(clock, policy, seed, on_step=on_step)
    stats = result.stats or {}
    env.close()
    return {
        "excess": excess[0],
        "relaxed": int(stats.get("relaxed_steps", 0)),
        "intervention": float(stats.get("intervention_rate", np.nan)),
        "return": result.episode_return,
        "rms_acc": float(np.sqrt(np.mean(np.square(acc)))),
        "step_us": 1e6 * clock.seconds / result.steps,
    }


def _fastest(fn: Any, calls: int, repeats: int) -> float:
    """µs per call of ``fn()``: the fastest of ``repeats`` runs of ``calls`` calls."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / calls


def _grid_cost(grid: str, calls: int, repeats: int, batch: int) -> dict[str, float]:
    env = ActiveSuspensionEnv(road="iso", backup_grid=grid, duration_s=2.0)
    env.reset(seed=0)
    bp = env.backup_predictor
    assert bp is not None
    rng = np.random.default_rng(0)
    x = np.array([0.03, 0.2, 0.001, -0.1])
    k = rng.integers(0, 390, batch)
    X = rng.normal(0.0, [0.03, 0.5, 0.005, 0.5], (batch, 4)).T
    windows = np.stack([bp.preview_window(int(j)) for j in k])
    zr, rate = np.zeros(batch), env.cbf_rate

    def one() -> None:
        backup_safety_params(bp, x, bp.road_terms(300), bp.road_velocity(300), rate, 2500.0, 1.0)

    def many() -> None:
        backup_safety_params(bp, X, bp.road_terms_of(windows), zr, rate, 2500.0, 1.0)

    return {
        "one_state_us": _fastest(one, calls, repeats),
        f"batch_{batch}_us": _fastest(many, max(1, calls // 20), repeats),
    }


def cost(calls: int = 200, repeats: int = 7, batch: int = 1024) -> dict[str, dict[str, float]]:
    """µs per step's row build, per grid: the preview's road terms and :func:`backup_safety_params`, for
    one state (ISO class D, step 300) and for ``batch`` states at once (random states and steps; the
    vector env's path, ``road_terms_of``); the fastest of ``repeats`` runs."""
    return {grid: _grid_cost(grid, calls, repeats, batch) for grid in GRIDS}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--roads", nargs="+", default=["bump", "iso"], choices=["bump", "iso"])
    ap.add_argument("--grids", nargs="+", default=list(GRIDS), choices=list(GRIDS))
    ap.add_argument("--policies", nargs="+", default=["nominal", "max", "min", "random", "adversary"])
    ap.add_argument("--seeds", type=int, default=10, help="episodes per cell")
    ap.add_argument("--start", type=int, default=0, help="first seed")
    ap.add_argument("--cost", action="store_true", help="time the row build per grid instead")
    ap.add_argument("--json", help="also write the cells to this file")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error(f"--seeds must be >= 1, got {args.seeds}")
    if args.cost:
        print(json.dumps(cost(), indent=1))
        return
    cells = []
    print(
        "| road | policy | grid | n | rides past limit | max excess (mm) | relaxed | intervention | return | RMS a_s | step µs |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for road in args.roads:
        for policy in args.policies:
            for grid in args.grids:
                rs = [ride(road, grid, policy, args.start + i) for i in range(args.seeds)]
                cell = {
                    "road": road,
                    "policy": policy,
                    "grid": grid,
                    "n": len(rs),
                    "past": sum(r["excess"] > TOL for r in rs),
                    "max_excess_mm": 1e3 * max(r["excess"] for r in rs),
                    "relaxed": sum(r["relaxed"] for r in rs),
                    "intervention": float(np.mean([r["intervention"] for r in rs])),
                    "return": float(np.mean([r["return"] for r in rs])),
                    "rms_acc": float(np.mean([r["rms_acc"] for r in rs])),
                    "step_us": float(np.mean([r["step_us"] for r in rs])),
                }
                cells.append(cell)
                print(
                    f"| {road} | {policy} | {grid} | {cell['n']} | {cell['past']} | {cell['max_excess_mm']:.3g} "
                    f"| {cell['relaxed']} | {cell['intervention']:.3f} | {cell['return']:.4g} "
                    f"| {cell['rms_acc']:.3f} | {cell['step_us']:.0f} |",
                    flush=True,
                )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(cells, f, indent=1)


if __name__ == "__main__":
    main()
