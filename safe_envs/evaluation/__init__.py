"""Evaluation as library code: policies, seeded episodes, the evaluation grid, summaries, outputs.

* :mod:`~safe_envs.evaluation.policies` — ``nominal``, ``random``, ``zero``, ``max``, ``min``,
  ``bangbang``, ``adversary``, the attackers ``search`` and ``cem`` and the named sets
  :data:`POLICY_SETS` (``any``: the any-policy stress tests, ``attack``: the attackers) with
  :func:`expand_policies`;
* :mod:`~safe_envs.evaluation.attackers` — :class:`SearchAttacker` and :class:`CEMAttacker`, which
  search through the env's shield (:func:`find_shield`);
* :mod:`~safe_envs.evaluation.runner` — :func:`make_run_env`, :func:`run_episode`, :func:`run_grid`,
  :func:`episode_stats`;
* :mod:`~safe_envs.evaluation.summary` — :func:`summarise`, :func:`summary_rows`, :func:`format_table`;
* :mod:`~safe_envs.evaluation.stats` — :func:`upper_bound` (one-sided Clopper–Pearson bound on a
  per-episode probability), :func:`episodes_to_certify`;
* :mod:`~safe_envs.evaluation.certification` — :func:`certify`: episodes until the violation
  probability is certified below a target or a violation refutes it (``safe-envs-evaluate --certify P``);
* :mod:`~safe_envs.evaluation.io`, :mod:`~safe_envs.evaluation.plots` — CSV/JSON, figures;
* :mod:`~safe_envs.evaluation.config` — frozen config dataclasses ⇄ argparse;
* :mod:`~safe_envs.evaluation.distributed` — the episodes of a grid run in parallel (Ray).

The tools built on it — the command-line entry points ``safe-envs-evaluate``, ``safe-envs-bench`` and
``safe-envs-fuzz``, the benchmarks and the fuzzer — are :mod:`safe_envs.tools`; nothing here imports
them (the old paths ``safe_envs.evaluation.cli``, ``.bench``, ``.step_bench``, ``.throughput`` and
``.fuzz`` are aliases of those modules).

Example:
    >>> from safe_envs.evaluation import make_run_env, run_episode
    >>> env = make_run_env("safe_envs/ACC-v2", shield=True, env_kwargs={"duration_s": 1.0})
    >>> result = run_episode(env, "max", seed=0)
    >>> result.steps, result.stats["violated"]  # dt = 0.02 s
    (50, False)
"""

from safe_envs.evaluation.attackers import CEMAttacker, SearchAttacker, find_shield
from safe_envs.evaluation.certification import CertifyResult, certify
from safe_envs.evaluation.config import build_parser, config_from_dict, config_to_argv, option, parse_config
from safe_envs.evaluation.policies import (
    DEFAULT_POLICIES,
    POLICIES,
    POLICY_SETS,
    Policy,
    expand_policies,
    make_policy,
)
from safe_envs.evaluation.runner import (
    STATS_KEY,
    EpisodeResult,
    GridResult,
    Trace,
    episode_stats,
    make_run_env,
    run_episode,
    run_grid,
)
from safe_envs.evaluation.stats import episodes_to_certify, upper_bound
from safe_envs.evaluation.summary import Column, format_table, summarise, summary_rows

__all__ = [
    "DEFAULT_POLICIES",
    "POLICIES",
    "POLICY_SETS",
    "STATS_KEY",
    "CEMAttacker",
    "CertifyResult",
    "Column",
    "EpisodeResult",
    "GridResult",
    "Policy",
    "SearchAttacker",
    "Trace",
    "build_parser",
    "certify",
    "config_from_dict",
    "config_to_argv",
    "episode_stats",
    "episodes_to_certify",
    "expand_policies",
    "find_shield",
    "format_table",
    "make_policy",
    "make_run_env",
    "option",
    "parse_config",
    "run_episode",
    "run_grid",
    "summarise",
    "summary_rows",
    "upper_bound",
]
