"""The invalid-state fallback under a state-estimate dropout: how often each env violates its safe set.

Each episode runs the shielded env (``CBFShield(on_invalid_state="fallback")``) under a policy that
always requests the top of the action box (full throttle for the ACC), and from step ``--start`` on
the ``state_estimate`` the shield reads is NaN (a sensor dropout that never ends), so the shield
applies its fallback for the rest of the episode. It reports, per env and fallback, the episodes
with a safety violation (``info["violation"]``) or a collision (``info["collision"]``) and the least
true barrier value after the dropout began.

    python -m scripts.fallback_dropout --envs safe_envs/ACC-v2 --episodes 10
    python -m scripts.fallback_dropout --fallback last_certified   # the old default, for comparison

The default seeds (5000, 5001, …) are the reported ones; the tractor-trailer's backup was adjusted on
seeds 20261223–20261225, which no report uses.

``--fallback default`` is the env's declared backup policy (:mod:`safe_envs.core.backup`);
``last_certified`` re-applies the last action certified ``optimal``; ``zero`` applies the zero action.
"""

from __future__ import annotations

import argparse
import json
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.evaluation.runner import run_episode
from shields import CBFShield

DEFAULT_ENVS = (
    "safe_envs/ACC-v2",
    "safe_envs/ACCSwitching-v1",
    "safe_envs/ActiveSuspension-v2",
    "safe_envs/QuadrotorVIO-v2",
    "safe_envs/TractorTrailerTurn-v2",
    "safe_envs/TractorTrailerClutter-v2",
)


class DropEstimate(gym.Wrapper):
    """From step ``start`` on, ``info["state_estimate"]`` is NaN (between the env and the shield)."""

    def __init__(self, env: gym.Env, start: int) -> None:
        super().__init__(env)
        self.start, self.t = int(start), 0

    def reset(self, **kwargs: Any):
        self.t = 0
        return self.env.reset(**kwargs)

    def step(self, action: Any):
        obs, r, term, trunc, info = self.env.step(action)
        self.t += 1
        if self.t >= self.start:
            info = dict(info, state_estimate=np.full(np.shape(info["state_estimate"]), np.nan))
        return obs, r, term, trunc, info


def run(env_id: str, episodes: int, seed: int, start: int, fallback: str, kwargs: dict) -> dict[str, Any]:
    """One cell: ``episodes`` episodes from seeds ``seed, seed + 1, …``; counts and the least ``h``."""
    fa: Any = {"default": None, "zero": np.zeros(1)}.get(fallback, fallback)
    violating = colliding = 0
    seen = {"min_h": np.inf, "violated": False, "collided": False}

    def on_step(t: int, obs: Any, action: Any, reward: float, info: dict[str, Any]) -> None:
        seen["violated"] |= bool(info.get("violation", False))
        seen["collided"] |= bool(info.get("collision", False))
        if t + 1 >= start:
            seen["min_h"] = min(seen["min_h"], float(np.min(info["h"])))

    for e in range(episodes):
        base = gym.make(env_id, **kwargs)
        if fallback == "zero":
            fa = np.zeros(base.action_space.shape)
        env = CBFShield(
            DropEstimate(base, start), on_invalid_state="fallback", fallback_action=fa, record_time=False
        )
        seen.update(violated=False, collided=False)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the one-time fallback warning
            run_episode(env, "max", seed + e, on_step=on_step)
        env.close()
        violating += seen["violated"]
        colliding += seen["collided"]
    min_h = seen["min_h"]
    return {
        "env": env_id,
        "fallback": fallback,
        "episodes": episodes,
        "violating": violating,
        "colliding": colliding,
        "min_h_after_dropout": min_h,
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS))
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument(
        "--seed",
        type=int,
        default=5000,
        help="first seed (episodes use seed, seed+1, …; tuning used 20261223…)",
    )
    ap.add_argument("--start", type=int, default=100, help="first step with a NaN estimate")
    ap.add_argument("--fallback", choices=("default", "last_certified", "zero"), default="default")
    ap.add_argument("--kwargs", type=json.loads, default={}, help="JSON env kwargs for every env")
    args = ap.parse_args(argv)
    print("| env | fallback | episodes | violating | colliding | min h after dropout |")
    print("|---|---|---:|---:|---:|---:|")
    for env_id in args.envs:
        r = run(env_id, args.episodes, args.seed, args.start, args.fallback, args.kwargs)
        print(
            f"| {r['env']} | {r['fallback']} | {r['episodes']} | {r['violating']} | {r['colliding']} | "
            f"{r['min_h_after_dropout']:.4g} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
