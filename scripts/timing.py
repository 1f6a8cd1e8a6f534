"""Timing helpers shared by the scripts."""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym


class StepClock(gym.Wrapper):
    """Adds up the wall time of ``env.step`` alone (``seconds``, s), so that a policy's own time run by
    :func:`safe_envs.evaluation.runner.run_episode` is left out of a per-step cost."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.seconds = 0.0

    def step(self, action: Any) -> Any:
        t0 = time.perf_counter()
        out = self.env.step(action)
        self.seconds += time.perf_counter() - t0
        return out
