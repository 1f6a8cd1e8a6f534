"""Seeded episodes and the env × policy × shield × seed grid (after SB3 ``common/evaluation.py``).

* :func:`make_run_env` — the whole wrapper stack of an evaluation run, in one function:
  ``RecordSafetyStatistics(CBFShield(gym.make(env_id, **env_kwargs)))`` (shield optional).
* :func:`run_episode` — one seeded episode of a policy; returns an :class:`EpisodeResult` with the
  episode statistics and, on request, every step's info and requested action; ``on_step`` (a
  :data:`StepCallback`) sees each step as it happens and may end the episode.
* :func:`run_grid` — every combination of env ids, policies, shield off/on and seeds, with a tqdm
  progress bar; one row per episode; in this process (:func:`run_episodes`) or, with ``executor="ray"``,
  as Ray tasks (:mod:`safe_envs.evaluation.distributed`, ``docs/howto/ray.md``).
* re-exported from :mod:`safe_envs.evaluation.envs` (the layer below the runner and the policies):
  :func:`make_run_env`, the checks :func:`check_env_ids`, :func:`check_env_kwargs`,
  :func:`check_solver`, and :func:`episode_stats` (:data:`STATS_KEY`).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from safe_envs.evaluation.envs import (
    STATS_KEY,
    check_env_ids,
    check_env_kwargs,
    check_solver,
    env_arguments,
    episode_stats,
    make_run_env,
    registered_id,
)
from safe_envs.evaluation.policies import Policy, make_policy

__all__ = [
    "BACKENDS",
    "EXECUTORS",
    "STATS_KEY",
    "EpisodeResult",
    "GridResult",
    "Run",
    "StepCallback",
    "Trace",
    "check_env_ids",
    "check_env_kwargs",
    "check_solver",
    "env_arguments",
    "episode_stats",
    "grid_runs",
    "make_run_env",
    "registered_id",
    "run_episode",
    "run_episodes",
    "run_grid",
]


@dataclass(frozen=True)
class Trace:
    """Barrier values and actions over one episode (for :func:`safe_envs.evaluation.plots.plot_trace`).

    Attributes:
        t: step index, ``0`` (reset) … ``steps``.
        h: barrier values on the true state, shape ``(steps + 1, n_barriers)`` (barrier units).
        u_req: requested actions, ``(steps, m)`` (``info["shield_requested"]`` under a shield).
        u: applied actions, ``(steps, m)`` (``info["shield_applied"]`` under a shield).
    """

    t: np.ndarray
    h: np.ndarray
    u_req: np.ndarray
    u: np.ndarray


@dataclass(frozen=True)
class EpisodeResult:
    """One episode.

    Attributes:
        seed: the seed of ``env.reset`` and of the policy.
        steps: number of env steps.
        episode_return: sum of rewards.
        stats: :func:`episode_stats` of the last info (``None`` without the statistics wrapper).
        infos: with ``record=True``: the reset info then every step's info (arrays copied).
        actions: with ``record=True``: the policy's (requested) action of every step.
        stopped: ``True`` when :func:`run_episode`'s ``on_step`` ended the episode before the env did.
    """

    seed: int
    steps: int
    episode_return: float
    stats: dict[str, Any] | None
    infos: list[dict[str, Any]] = field(default_factory=list, repr=False)
    actions: list[np.ndarray] = field(default_factory=list, repr=False)
    stopped: bool = False

    @property
    def final_info(self) -> dict[str, Any]:
        """The last step's info (needs ``record=True``)."""
        if not self.infos:
            raise ValueError("the episode was run with record=False; no infos were kept")
        return self.infos[-1]

    def trace(self) -> Trace:
        """Barrier values and requested/applied actions over the episode (needs ``record=True``)."""
        if not self.infos:
            raise ValueError("the episode was run with record=False; no trace was kept")
        steps = self.infos[1:]
        return Trace(
            t=np.arange(len(self.infos)),
            h=np.array([i["h"] for i in self.infos], dtype=float),
            u_req=np.array(
                [
                    np.asarray(i.get("shield_requested", a), dtype=float)
                    for i, a in zip(steps, self.actions, strict=True)
                ]
            ),
            u=np.array(
                [
                    np.asarray(i.get("shield_applied", a), dtype=float)
                    for i, a in zip(steps, self.actions, strict=True)
                ]
            ),
        )


def _snapshot(info: dict[str, Any]) -> dict[str, Any]:
    return {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in info.items()}


StepCallback = Callable[[int, Any, np.ndarray, float, dict[str, Any]], bool | None]
"""``on_step(t, observation, action, reward, info)`` of :func:`run_episode`: called after step ``t``
(``0, 1, …``) with what ``env.step(action)`` returned; a true return value ends the episode there."""


def run_episode(
    env: gym.Env,
    policy: str | Policy,
    seed: int,
    record: bool = False,
    options: dict[str, Any] | None = None,
    on_step: StepCallback | None = None,
) -> EpisodeResult:
    """Run one episode of ``policy`` on ``env`` from ``env.reset(seed=seed, options=options)``.

    ``policy`` is a name of :data:`safe_envs.evaluation.policies.POLICIES` or a :class:`Policy`;
    it is reset with ``seed``. ``record=True`` keeps every info and requested action in the result.

    ``on_step`` (a :data:`StepCallback`) sees every step as it happens — ``on_step(t, obs, action,
    reward, info)`` after step ``t`` with the step's new observation, the action the policy asked for,
    the reward and the info — so a script can measure what it needs without its own loop; when it
    returns ``True`` the episode ends after that step (``EpisodeResult.stopped``; ``stats`` is then
    ``None`` unless the statistics wrapper already wrote them). The reset's ``(obs, info)`` is what the
    policy sees first (wrap the policy to record it).

    Example:
        >>> env = make_run_env("safe_envs/ACC-v2", shield=True, env_kwargs={"duration_s": 1.0})
        >>> seen = []
        >>> result = run_episode(env, "max", seed=0, on_step=lambda t, *_: seen.append(t) or t == 9)
        >>> result.steps, result.stopped, seen[-1]
        (10, True, 9)
    """
    if on_step is not None and not callable(on_step):
        raise TypeError(f"on_step must be a callable (t, obs, action, reward, info) or None, got {on_step!r}")
    if isinstance(policy, str):
        policy = make_policy(
            policy, env.action_space, safety_model=getattr(env.unwrapped, "safety_model", None), env=env
        )
    policy.reset(seed)
    obs, info = env.reset(seed=seed, options=options)
    infos = [_snapshot(info)] if record else []
    actions: list[np.ndarray] = []
    steps, ret = 0, 0.0
    while True:
        action = policy(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        ret += float(reward)
        if record:
            infos.append(_snapshot(info))
            actions.append(action)
        stop = on_step is not None and bool(on_step(steps - 1, obs, action, float(reward), info))
        if terminated or truncated or stop:
            ended = bool(terminated or truncated)
            return EpisodeResult(seed, steps, ret, episode_stats(info), infos, actions, stopped=not ended)


@dataclass(frozen=True)
class GridResult:
    """Output of :func:`run_grid`.

    Attributes:
        rows: one dict per episode: ``env``, ``policy``, ``shield`` (``"off"``/``"on"``), ``seed`` and the
            :func:`episode_stats` keys.
        recorded: ``(env, policy, shield, seed)`` → the :class:`EpisodeResult` of each recorded episode.
    """

    rows: list[dict[str, Any]]
    recorded: dict[tuple[str, str, str, int], EpisodeResult]


Run = tuple[str, str, str, int]
"""One episode of the grid: ``(env id, policy, shield "off"/"on", seed)``."""

EXECUTORS = ("serial", "ray")
"""Where :func:`run_grid` runs its episodes (its ``executor``): in this process, or as Ray tasks
(:mod:`safe_envs.evaluation.distributed`)."""

BACKENDS = EXECUTORS
"""Former name of :data:`EXECUTORS` ("backend" names the QP solver elsewhere)."""


def grid_runs(
    envs: Sequence[str], policies: Sequence[str], shields: Sequence[str], seeds: Sequence[int]
) -> list[Run]:
    """Every ``(env, policy, shield, seed)`` in the grid's nesting order (env outermost, seed innermost)."""
    bad = [s for s in shields if s not in ("on", "off")]
    if bad:
        raise ValueError(f"shields must be 'on' and/or 'off', got {bad}")
    return [(e, p, s, int(k)) for e in envs for p in policies for s in shields for k in seeds]


def run_episodes(
    runs: Sequence[Run],
    solver: str = "auto",
    env_kwargs: dict[str, Any] | None = None,
    record: Sequence[Run] = (),
    progress: bool = False,
) -> list[tuple[dict[str, Any], EpisodeResult | None]]:
    """Run ``runs`` in order in this process: one ``(row, result)`` per run.

    ``row`` is the :class:`GridResult` row (``env``, ``policy``, ``shield``, ``seed`` and the
    :func:`episode_stats` keys); ``result`` is the whole :class:`EpisodeResult` for the runs in ``record``
    (else ``None``). One env stack (:func:`make_run_env`) per ``(env, shield)`` is reused across policies and
    seeds: each episode is reset with its seed, so a chunk of runs gives the rows the whole grid gives
    for them (the serial and the Ray executor of :func:`run_grid` both call this).
    """
    keep = set(record)
    out: list[tuple[dict[str, Any], EpisodeResult | None]] = []
    stacks: dict[tuple[str, str], gym.Env] = {}
    try:
        for run in tqdm(runs, desc="episodes", disable=not progress):
            env_id, policy, shield, seed = run
            if (env_id, shield) not in stacks:
                stacks[env_id, shield] = make_run_env(env_id, shield == "on", solver, env_kwargs)
            result = run_episode(stacks[env_id, shield], policy, seed, record=run in keep)
            if result.stats is None:  # pragma: no cover - make_run_env always records
                raise RuntimeError(f"no episode statistics in info[{STATS_KEY!r}] for {run}")
            row = {"env": env_id, "policy": policy, "shield": shield, "seed": seed, **result.stats}
            out.append((row, result if run in keep else None))
    finally:
        for env in stacks.values():
            env.close()
    return out


def run_grid(
    envs: Sequence[str],
    policies: Sequence[str],
    shields: Sequence[str] = ("off", "on"),
    seeds: Sequence[int] = tuple(range(10)),
    solver: str = "auto",
    env_kwargs: dict[str, Any] | None = None,
    record: Sequence[Run] = (),
    progress: bool = True,
    executor: str = "serial",
    ray_address: str | None = None,
    chunk_size: int | None = None,
    backend: str | None = None,
) -> GridResult:
    """Every combination env × policy × shield × seed, in that nesting order, one episode each.

    Each episode is reset with its seed (env and policy), so the rows depend on the grid only, not on
    where or in which order the episodes run. ``record`` lists the ``(env, policy, shield, seed)``
    episodes to keep whole (``record=True``).

    Args:
        executor: ``"serial"`` (this process; one env stack per ``(env, shield)``, reused) or ``"ray"``
            (chunks of ``chunk_size`` episodes of one cell as Ray tasks, needs the ``ray`` extra;
            :func:`safe_envs.evaluation.distributed.run_grid_ray`). Both give the same rows in the same
            order (except the wall-clock entries ``t`` and ``mean_solve_time_s``).
        ray_address: with ``executor="ray"``: the cluster to connect to (``ray.init(address=...)``);
            ``None`` uses ``RAY_ADDRESS`` or starts a local instance.
        chunk_size: with ``executor="ray"``: episodes per task (``None``: about four tasks per CPU).
        backend: deprecated alias of ``executor`` (``DeprecationWarning``).
    """
    if backend is not None:
        warnings.warn(
            "run_grid(backend=...) is deprecated; use executor=...", DeprecationWarning, stacklevel=2
        )
        executor = backend
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if executor == "serial" and (ray_address is not None or chunk_size is not None):
        raise ValueError(
            f"ray_address and chunk_size need executor='ray', got ray_address={ray_address!r}, "
            f"chunk_size={chunk_size!r} with executor='serial'"
        )
    runs = grid_runs(envs, policies, shields, seeds)
    if executor == "ray":
        from safe_envs.evaluation.distributed import run_grid_ray

        pairs = run_grid_ray(
            run_episodes, runs, solver, env_kwargs, record, progress, ray_address, chunk_size
        )
    else:
        pairs = run_episodes(runs, solver, env_kwargs, record, progress)
    recorded = {run: res for run, (_, res) in zip(runs, pairs, strict=True) if res is not None}
    return GridResult([row for row, _ in pairs], recorded)
