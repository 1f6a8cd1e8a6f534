"""The tools built on the evaluation library: benchmarks, fuzzing and the command-line entry points.

* :mod:`~safe_envs.tools.cli` — ``safe-envs-evaluate`` and ``safe-envs-bench``;
* :mod:`~safe_envs.tools.bench` — the shield speed benchmark (``safe-envs-bench``);
* :mod:`~safe_envs.tools.step_bench` — the single-step cost against ``Pendulum-v1``;
* :mod:`~safe_envs.tools.throughput` — single-env and vector-env throughput tables;
* :mod:`~safe_envs.tools.fuzz` — ``safe-envs-fuzz``, the shield's stale-state fuzzer.

The evaluation proper (policies, episodes, grids, statistics, certification, summaries, outputs) is
:mod:`safe_envs.evaluation`; these modules sit on top of it and nothing in it imports them. The old
import paths ``safe_envs.evaluation.bench`` … ``safe_envs.evaluation.cli`` stay as aliases of these
modules.
"""
