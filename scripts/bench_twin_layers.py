"""Where the single shielded ACC step's time goes: CPU µs per step of each layer of the registered twin
``gym.make("safe_envs/ACCShielded-v2")``, next to ``gym.make("Pendulum-v1")`` in the same process.

Example::

    OMP_NUM_THREADS=1 python -m scripts.bench_twin_layers --steps 2000 --repeats 5

Stacks, each reset with ``--seed`` and stepped with one fixed action sampled from its action space
(reset inside a block when an episode ends): ``pendulum`` (``gym.make("Pendulum-v1")``), ``bare``
(``gym.make("safe_envs/ACC-v2")``), ``shield`` (``CBFShield(ACC)``), ``stats``
(``RecordSafetyStatistics(CBFShield(ACC))``) and ``twin`` (the registered twin: the ``stats`` stack under
Gymnasium's ``OrderEnforcing`` and ``PassiveEnvChecker``). Blocks of ``--steps`` steps alternate stack
by stack for ``--repeats`` rounds after a warm-up round; the medians of :func:`time.process_time` per
block and their ratios to Pendulum are printed. The difference of two neighbouring rows is the cost of
the layer between them.
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.tools.bench import step_times_cpu
from shields import CBFShield
from shields.wrappers.single import RecordSafetyStatistics

__all__ = ["layer_times", "main"]


def layer_times(steps: int = 2000, repeats: int = 5, seed: int = 0) -> dict[str, float]:
    """Median CPU µs per step of each stack (module docstring)."""
    envs: dict[str, Any] = {
        "pendulum": gym.make("Pendulum-v1"),
        "bare": gym.make("safe_envs/ACC-v2"),
        "shield": CBFShield(gym.make("safe_envs/ACC-v2").unwrapped),
        "stats": RecordSafetyStatistics(CBFShield(gym.make("safe_envs/ACC-v2").unwrapped)),
        "twin": gym.make("safe_envs/ACCShielded-v2"),
    }
    return step_times_cpu(envs, steps, repeats, seed)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per timed block")
    parser.add_argument("--repeats", type=int, default=5, help="timed rounds after the warm-up round")
    parser.add_argument("--seed", type=int, default=0, help="reset and action-space seed")
    args = parser.parse_args(argv)
    us = layer_times(args.steps, args.repeats, args.seed)
    ref = us["pendulum"]
    for name, value in us.items():
        print(f"{name:9s} {value:7.1f} µs  {value / ref:5.2f}x Pendulum-v1")


if __name__ == "__main__":
    main()
