"""Cost of one env step, next to Gymnasium's ``Pendulum-v1`` in the same process.

:func:`step_times` times ``gym.make(env_id)`` (Gymnasium's own wrappers included, as for Pendulum) and
``CBFShield(gym.make(env_id))`` for each id, and ``gym.make("Pendulum-v1")`` as the yardstick. Every
env repeats one fixed action, drawn once from its action space (seeded), and is reset when an episode
ends (the reset is inside the timed loop, as in a training loop). The envs are timed in blocks of
``steps`` steps, alternating (Pendulum, env 1, env 1 shielded, env 2, …), ``repeats`` rounds after
one untimed warm-up round, so that load on the machine hits all of them alike; each row reports the
median over the rounds and its ratio to Pendulum's median. Wall-clock numbers: compare rows of one
run only, never against a fixed threshold.

Run: ``python -m scripts.bench_step`` (``--envs``, ``--steps``, ``--repeats``, ``--seed``, ``--json``).
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.core.validation import check_positive_int
from safe_envs.evaluation.config import option
from safe_envs.evaluation.summary import Column, format_table

__all__ = ["BASELINE", "DEFAULT_ENVS", "StepBenchConfig", "format_rows", "step_times"]

BASELINE = "Pendulum-v1"
"""The yardstick: Gymnasium's classic-control pendulum (a 2-state plant stepped in NumPy)."""

DEFAULT_ENVS = (
    "safe_envs/ACC-v2",
    "safe_envs/ActiveSuspension-v2",
    "safe_envs/TractorTrailerTurn-v2",
    "safe_envs/QuadrotorVIO-v2",
)
"""ACC-v2 and one env of every other family."""


@dataclass(frozen=True)
class StepBenchConfig:
    """What :func:`step_times` times (command line of ``python -m scripts.bench_step``)."""

    envs: tuple[str, ...] = option(DEFAULT_ENVS, "env ids (each timed bare and under CBFShield)")
    steps: int = option(2000, "timed steps per block")
    repeats: int = option(7, "timed rounds (the report is the median over them)")
    seed: int = option(100000, "reset and action-space seed")
    json: str | None = option(None, "also write the rows to this JSON file")

    def __post_init__(self) -> None:
        for name in ("steps", "repeats"):
            check_positive_int(name, getattr(self, name))
        if not self.envs:
            raise ValueError("envs must name at least one env id")
        from safe_envs.evaluation.runner import check_env_ids

        object.__setattr__(self, "envs", check_env_ids(self.envs))  # registered, not shielded twice


def _make(env_id: str, shielded: bool) -> gym.Env:
    env = gym.make(env_id)
    if shielded:
        from shields import CBFShield

        env = CBFShield(env)
    return env


def _block(env: gym.Env, action: Any, steps: int) -> float:
    """Seconds for ``steps`` steps of ``action`` (reset, unseeded, when an episode ends)."""
    step, reset = env.step, env.reset
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = step(action)
        if terminated or truncated:
            reset()
    return time.perf_counter() - t0


def step_times(
    env_ids: Sequence[str] = DEFAULT_ENVS, steps: int = 2000, repeats: int = 7, seed: int = 100000
) -> list[dict[str, Any]]:
    """Median µs per step of each env bare and shielded, and of ``Pendulum-v1`` (module docstring).

    Args:
        env_ids: registered ids (``"safe_envs/ACC-v2"``, …); each is timed bare and under
            :class:`shields.CBFShield`.
        steps: steps per timed block.
        repeats: timed rounds (after one untimed warm-up round).
        seed: seed of the first reset and of the action spaces the fixed actions are drawn from.

    Returns:
        One row per env and shield setting, Pendulum first: ``env_id``, ``shielded`` (bool),
        ``us_per_step`` (median over the rounds, µs), ``us_min`` (the fastest round, µs),
        ``ratio`` (``us_per_step`` over Pendulum's), ``steps``, ``repeats``.
    """
    if steps < 1 or repeats < 1:
        raise ValueError(f"steps and repeats must be >= 1, got steps={steps!r}, repeats={repeats!r}")
    cases = [(BASELINE, False)] + [(env_id, s) for env_id in env_ids for s in (False, True)]
    runs: list[tuple[gym.Env, Any]] = []
    for env_id, shielded in cases:
        env = _make(env_id, shielded)
        env.reset(seed=seed)
        env.action_space.seed(seed)
        runs.append((env, env.action_space.sample()))
    times: list[list[float]] = [[] for _ in cases]
    try:
        for r in range(repeats + 1):
            for k, (env, action) in enumerate(runs):
                gc.collect()
                dt = _block(env, action, steps if r else min(steps, 200))
                if r:
                    times[k].append(dt / steps * 1e6)
    finally:
        for env, _ in runs:
            env.close()
    base = statistics.median(times[0])
    return [
        {
            "env_id": env_id,
            "shielded": shielded,
            "us_per_step": statistics.median(t),
            "us_min": min(t),
            "ratio": statistics.median(t) / base,
            "steps": steps,
            "repeats": repeats,
        }
        for (env_id, shielded), t in zip(cases, times, strict=True)
    ]


_COLUMNS = (
    Column("env_id", "env", "{:<34}"),
    Column("shielded", "shield", lambda v: f"{'on' if v else 'off':>6}"),
    Column("us_per_step", "µs/step", "{:>8.1f}"),
    Column("us_min", "min", "{:>7.1f}"),
    Column("ratio", "× Pendulum", "{:>10.2f}"),
)


def format_rows(rows: Sequence[dict[str, Any]], style: str = "fixed") -> str:
    """The rows of :func:`step_times` as a text table."""
    return format_table(rows, _COLUMNS, style=style)


def main(argv: Sequence[str] | None = None, out: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Parse ``argv`` (:class:`StepBenchConfig`), time, print the table; returns the rows."""
    from safe_envs.evaluation.config import parse_config
    from safe_envs.evaluation.io import write_json

    cfg = parse_config(StepBenchConfig, argv, description=__doc__)
    rows = step_times(cfg.envs, cfg.steps, cfg.repeats, cfg.seed)
    out(format_rows(rows))
    if cfg.json is not None:
        write_json(cfg.json, rows)
    return rows
