"""Where the attackers find gaps: a few episodes of ``search`` and ``cem`` per env case, and their cost.

For each env case of :mod:`scripts.reproduce_any_policy` (``--envs``) and each attacker
(``--policies``, default ``search cem``), runs ``--episodes`` seeded episodes under the shield and
prints one line per episode and a summary per cell: violating episodes, violation steps, the minimum
true barrier value (``min_h``, barrier units, on the env's reported barriers), the relaxed steps, and
the attacker's wall time per step (ms, this machine, printed with its load). ``--barriers`` narrows the
barriers the attackers target (``fnmatch`` patterns, e.g. ``'*_o*'`` for the tractor-trailer's
obstacles), ``--candidates`` and ``--lookahead`` set the search attacker's K and H::

    OMP_NUM_THREADS=1 .venv/bin/python -m scripts.attack_findings --envs tt-clutter --policies search \\
        --episodes 3 --first-seed 100000 --barriers '*_o*'
    OMP_NUM_THREADS=1 .venv/bin/python -m scripts.attack_findings --envs acc-constant acc-random \\
        --episodes 3 --first-seed 100000

Writes ``--out`` (JSON: the configuration and the episode rows) when given.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.evaluation.attackers import CEMAttacker, SearchAttacker
from safe_envs.evaluation.config import option, parse_config
from safe_envs.evaluation.io import write_json
from safe_envs.evaluation.runner import make_run_env, run_episode
from scripts.reproduce_any_policy import ENVS


@dataclass(frozen=True)
class Args:
    envs: tuple[str, ...] = option(
        tuple(ENVS), "env cases (scripts.reproduce_any_policy)", choices=tuple(ENVS)
    )
    policies: tuple[str, ...] = option(("search", "cem"), "attackers", choices=("search", "cem"))
    episodes: int = option(3, "episodes per env case and attacker")
    first_seed: int = option(100000, "first seed (develop on seeds >= 100000)")
    barriers: tuple[str, ...] = option((), "targeted barriers (fnmatch patterns; default: all)")
    candidates: int = option(16, "search: candidate requests per step")
    lookahead: int = option(1, "search: periods each candidate is held")
    out: str | None = option(None, "JSON file for the configuration and the episode rows")


def make_attacker(name: str, env: Any, args: Args) -> SearchAttacker | CEMAttacker:
    """The attacker ``name`` on ``env`` with the options of ``args``."""
    targets = list(args.barriers) or None
    if name == "search":
        return SearchAttacker(
            env.action_space, env, candidates=args.candidates, lookahead=args.lookahead, barriers=targets
        )
    return CEMAttacker(env.action_space, env, barriers=targets)


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Run the episodes of ``argv``; print and return the episode rows."""
    args = parse_config(Args, argv, description=__doc__)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)
    rows: list[dict[str, Any]] = []
    for case in args.envs:
        spec = ENVS[case]
        for name in args.policies:
            env = make_run_env(spec.env_id, True, env_kwargs=spec.kwargs)
            attacker = make_attacker(name, env, args)
            cell = []
            for k in range(args.episodes):
                seed = args.first_seed + k
                t0 = time.perf_counter()
                res = run_episode(env, attacker, seed)
                wall = time.perf_counter() - t0
                s = res.stats or {}
                row = {
                    "env": case,
                    "policy": name,
                    "seed": seed,
                    "steps": res.steps,
                    "violated": bool(s.get("violated")),
                    "violation_steps": int(s.get("violation_steps", 0)),
                    "collision": bool(s.get("collision", False)),
                    "min_h": float(s.get("min_h", float("nan"))),
                    "relaxed_steps": int(s.get("relaxed_steps", 0)),
                    "ms_per_step": 1e3 * wall / max(res.steps, 1),
                }
                cell.append(row)
                print(row, flush=True)
            env.close()
            viol = sum(r["violated"] for r in cell)
            print(
                f"== {case} {name}: {viol}/{len(cell)} violating episodes, "
                f"{sum(r['violation_steps'] for r in cell)} violation steps, "
                f"min true h {min(r['min_h'] for r in cell):.4g}, "
                f"relaxed {sum(r['relaxed_steps'] for r in cell)}/{sum(r['steps'] for r in cell)} steps, "
                f"{sum(r['ms_per_step'] for r in cell) / len(cell):.2f} ms/step",
                flush=True,
            )
            rows += cell
    if args.out:
        write_json(args.out, {"config": asdict(args), "episodes": rows})
    return rows


if __name__ == "__main__":
    main()
