"""µs per env step, bare and shielded, next to Gymnasium's Pendulum-v1 in the same process.

Example::

    OMP_NUM_THREADS=1 python -m scripts.bench_step --envs safe_envs/ACC-v2 --steps 2000 --repeats 7

The library function is :func:`safe_envs.tools.step_bench.step_times` (its docstring says what is
timed and how); this script prints its table (and ``--json PATH`` writes the rows).
"""

from __future__ import annotations

from safe_envs.tools.step_bench import main, step_times

__all__ = ["main", "step_times"]

if __name__ == "__main__":
    main()
