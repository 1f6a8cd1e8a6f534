"""The quadrotor's derived sampled-data margin (ideal mode): its size along flights and its cost per step.

Flies ``--episodes`` seeded random start/goal pairs (seeds ``--first-seed`` …) of ``QuadrotorVIO-v2`` with
``ideal=True`` under the CBF shield and the env's nominal controller, and reports

* the derived margin ``μ(x_k)`` of :func:`safe_envs.quadrotor.model.hold_margin` at the steps where the
  shield's row is active (the QP moved the request): median, 95th percentile and maximum (1/s²), against
  the former constant 0.1;
* the cost of the safety model's rows per call (µs; ``SafetyModel.constraints`` at the recorded states)
  with the derived margin and with the constant one, and of one whole shielded env step (µs), each the
  median of ``--repeats`` timed passes, printed with the machine's load average.

Usage::

    OMP_NUM_THREADS=1 python -m scripts.quadrotor_margin --episodes 5 --first-seed 20000
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np

from safe_envs.evaluation.policies import make_policy
from safe_envs.evaluation.runner import run_episode
from safe_envs.quadrotor import QuadrotorVIOEnv, quad_safety_model
from safe_envs.quadrotor.model import SAMPLED_DATA_MARGIN, U_MAX, hold_margin
from scripts.timing import StepClock
from shields import CBFShield


class _Watched:
    """The env's nominal policy (:mod:`safe_envs.evaluation.policies`), keeping the state estimate it
    acted on (the state at which the step's shield row was built)."""

    name = "nominal"

    def __init__(self, env: Any) -> None:
        self.policy = make_policy("nominal", env.action_space)
        self.x = np.zeros(0)

    def reset(self, seed: int | None = None) -> None:
        self.policy.reset(seed)

    def __call__(self, observation: Any, info: dict[str, Any]) -> np.ndarray:
        self.x = np.asarray(info["state_estimate"], dtype=float)
        return self.policy(observation, info)


def _fly(seed: int, margin: float | str) -> tuple[list[np.ndarray], list[float], float, int]:
    """States at the active steps, their μ, wall time of the episode's steps (s) and the step count."""
    base = QuadrotorVIOEnv(ideal=True, sampled_data_margin=margin)
    env = StepClock(CBFShield(base))
    S = base.params.safe_set
    policy = _Watched(env)
    states, mus = [], []

    def on_step(t: int, obs: Any, action: Any, reward: float, info: dict[str, Any]) -> None:
        if info["shield_intervened"]:
            x = policy.x
            states.append(x)
            mus.append(float(hold_margin(x, base.obstacle, S.a1, S.a2, S.d_s, S.ecbf_gains, U_MAX, base.dt)))

    result = run_episode(env, policy, seed, on_step=on_step)
    return states, mus, env.seconds, result.steps


def _row_cost_us(model, states: np.ndarray, repeats: int) -> float:
    o = np.zeros(2)
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for x in states:
            model.constraints(x, o)
        runs.append((time.perf_counter() - t0) / len(states) * 1e6)
    return float(np.median(runs))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    states, mus = [], []
    step_us = {}
    for margin in ("derived", SAMPLED_DATA_MARGIN):
        wall, steps = 0.0, 0
        for s in seeds:
            st, mu, w, n = _fly(s, margin)
            wall, steps = wall + w, steps + n
            if margin == "derived":
                states += st
                mus += mu
        step_us[margin] = wall / steps * 1e6
    X = np.array(states) if states else np.zeros((1, 4))
    dt = QuadrotorVIOEnv(ideal=True).dt
    derived = quad_safety_model(hold_s=dt)
    constant = quad_safety_model(margin=SAMPLED_DATA_MARGIN)
    rows = {name: _row_cost_us(m, X, args.repeats) for name, m in (("derived", derived), ("0.1", constant))}
    m = np.array(mus) if mus else np.zeros(1)
    print(f"seeds {seeds.start}-{seeds.stop - 1}, load average {os.getloadavg()[0]:.1f}")
    print(
        f"derived mu at {len(mus)} active steps: median {np.median(m):.4f}, p95 {np.percentile(m, 95):.4f}, "
        f"max {m.max():.4f} 1/s^2 (former constant {SAMPLED_DATA_MARGIN})"
    )
    print(f"rows per call: derived {rows['derived']:.1f} us, constant {rows['0.1']:.1f} us")
    print(
        f"shielded step: derived {step_us['derived']:.1f} us, constant {step_us[SAMPLED_DATA_MARGIN]:.1f} us"
    )


if __name__ == "__main__":
    main()
