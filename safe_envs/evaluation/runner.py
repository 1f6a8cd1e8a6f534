"""Seeded episodes and the env × policy × shield × seed grid (after SB3 ``common/evaluation.py``).

* :func:`make_run_env` — the whole wrapper stack of an evaluation run, in one function:
  ``RecordSafetyStatistics(CBFShield(gym.make(env_id, **env_kwargs)))`` (shield optional).
* :func:`run_episode` — one seeded episode of a policy; returns an :class:`EpisodeResult` with the
  episode statistics and, on request, every step's info and requested action.
* :func:`run_grid` — every combination of env ids, policies, shield off/on and seeds, with a tqdm
  progress bar; one row per episode; in this process (:func:`run_episodes`) or, with ``backend="ray"``,
  as Ray tasks (:mod:`safe_envs.evaluation.distributed`, ``docs/howto/ray.md``).
* :func:`check_env_ids`, :func:`check_env_kwargs`, :func:`check_solver` — the commands' checks of
  their ``--envs``, ``--env-kwargs`` and ``--solver``, whose errors list what is allowed (the commands
  report them as one-line usage errors);
* :func:`episode_stats` — the one place that knows under which ``info`` key the safety statistics
  wrapper writes its per-episode aggregates (:data:`STATS_KEY`; ``docs/shields.md``).
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import load_env_creator
from tqdm.auto import tqdm

from safe_envs.evaluation.policies import Policy, make_policy
from shields import DEFAULT_STATS_KEY, CBFShield, RecordSafetyStatistics

__all__ = [
    "BACKENDS",
    "STATS_KEY",
    "EpisodeResult",
    "GridResult",
    "Run",
    "Trace",
    "check_env_ids",
    "check_env_kwargs",
    "check_solver",
    "env_arguments",
    "episode_stats",
    "grid_runs",
    "make_run_env",
    "run_episode",
    "run_episodes",
    "run_grid",
]

STATS_KEY = DEFAULT_STATS_KEY
"""``info`` key of :class:`shields.RecordSafetyStatistics`'s per-episode aggregates."""


def episode_stats(info: dict[str, Any]) -> dict[str, Any] | None:
    """A copy of the episode's safety statistics in ``info`` (last step), ``None`` if there are none.

    Keys (``shields.RecordSafetyStatistics``): ``r``, ``l``, ``violated``, ``collision``, ``min_h``,
    ``max_penetration``, ``intervention_rate``, ``mean_correction``, ``relaxed_steps``,
    ``infeasible_steps``, ``success``, ``mean_solve_time_s``, … (``docs/shields.md``).
    """
    stats = info.get(STATS_KEY)
    return dict(stats) if isinstance(stats, dict) else None


def registered_id(env_id: str) -> str:
    """``env_id`` without Gymnasium's ``"module:"`` prefix, the module imported (importing it registers
    the id, as ``gym.make("module:Id")`` does): ``"my_envs:Cart-v0"`` → ``"Cart-v0"``."""
    if ":" not in env_id:
        return env_id
    module, name = env_id.split(":", 1)
    importlib.import_module(module)
    return name


def check_env_ids(env_ids: Sequence[str], name: str = "envs") -> tuple[str, ...]:
    """``env_ids`` as a tuple if each is a registered env id the commands can shield themselves.

    A shielded twin (``safe_envs/<Name>Shielded-v<k>``, :data:`safe_envs.SHIELDED_IDS`) is refused with
    its base id: the commands put the shield on and off themselves, so the twin would be shielded twice
    (or its "shield off" row would still be shielded).

    Raises:
        ValueError: an unknown id (listing the registered ones) or a shielded twin (naming its base id).
    """
    import safe_envs

    ids = tuple(env_ids)
    twins = {e: safe_envs.SHIELDED_IDS[e] for e in ids if e in safe_envs.SHIELDED_IDS}
    if twins:
        which = "; ".join(
            f"{twin} is a shielded twin, pass its base id {base}" for twin, base in twins.items()
        )
        raise ValueError(
            f"{name}: {which} (this command wraps the env in the shield itself, so the twin would be shielded twice)"
        )
    unknown = [e for e in ids if registered_id(e) not in gym.registry]
    if unknown:
        raise ValueError(f"{name}: unknown env ids {unknown}; registered: {sorted(safe_envs.ENV_IDS)}")
    return ids


def env_arguments(env_id: str) -> tuple[str, ...] | None:
    """The constructor arguments of ``env_id``'s entry point, sorted (``None`` when it takes ``**kwargs``
    other than the deprecated flat keywords it lists in ``deprecated_kwargs``, or is not inspectable, so the
    names cannot be listed). ``"module:Id"`` imports ``module`` first (which
    registers ``Id``), as ``gym.make`` does."""
    entry = gym.spec(registered_id(env_id)).entry_point
    creator = load_env_creator(entry) if isinstance(entry, str) else entry
    if creator is None:  # pragma: no cover - a spec without an entry point
        return None
    try:
        params = inspect.signature(creator).parameters
    except (TypeError, ValueError):  # pragma: no cover - a builtin
        return None
    names = [n for n, p in params.items() if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        deprecated = getattr(creator, "deprecated_kwargs", None)  # an env's deprecated flat keywords
        if deprecated is None:
            return None
        names += list(deprecated)
    return tuple(sorted(names))


def check_env_kwargs(env_ids: Sequence[str], env_kwargs: dict[str, Any], name: str = "env_kwargs") -> None:
    """Every key of ``env_kwargs`` is a constructor argument of every env in ``env_ids`` (they are passed
    to each).

    Raises:
        TypeError: ``env_kwargs`` is not a dict with string keys.
        ValueError: a key that some env does not take, listing what that env takes.
    """
    if not isinstance(env_kwargs, dict) or not all(isinstance(k, str) for k in env_kwargs):
        raise TypeError(f"{name} must be a dict with string keys, got {env_kwargs!r}")
    for env_id in env_ids:
        allowed = env_arguments(env_id)
        if allowed is None:
            continue
        unknown = sorted(set(env_kwargs) - set(allowed))
        if unknown:
            raise ValueError(f"{name}: {env_id} takes no arguments {unknown}; it takes {list(allowed)}")


def check_solver(solver: Any, name: str = "solver") -> str:
    """``solver`` if :func:`shields.backends.get_backend` can build it here, else ``ValueError`` with the
    names installed here (``auto``, the registered backends, the ``qpsolvers:<name>`` solvers found)."""
    from shields.backends import available_backends, get_backend

    try:
        get_backend(solver)
    except (ValueError, TypeError, ImportError) as exc:
        installed = ", ".join(["auto", *available_backends()])
        raise ValueError(f"{name}: {exc} (installed here: {installed})") from None
    return str(solver)


def make_run_env(
    env_id: str,
    shield: bool,
    solver: str = "auto",
    env_kwargs: dict[str, Any] | None = None,
    render: bool = False,
    shield_kwargs: dict[str, Any] | None = None,
) -> gym.Env:
    """The wrapper stack of one evaluation run: statistics outside the (optional) shield.

    ``render=True`` asks the env for ``render_mode="rgb_array"``; ``shield_kwargs`` are further
    :class:`shields.CBFShield` arguments (``margin``, ``weights``, …; a sweep: docs/howto/ray.md).
    ``env_id`` must be a base id: its shielded twin is refused (:func:`check_env_ids`).
    """
    check_env_ids([env_id], "env_id")  # a shielded twin would be shielded twice
    kwargs = dict(env_kwargs or {})
    if render:
        kwargs["render_mode"] = "rgb_array"
    if shield_kwargs and not shield:
        raise ValueError(f"shield_kwargs={shield_kwargs!r} need shield=True")
    env = gym.make(env_id, **kwargs)
    if shield:
        env = CBFShield(env, solver=solver, **(shield_kwargs or {}))
    return RecordSafetyStatistics(env)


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
    """

    seed: int
    steps: int
    episode_return: float
    stats: dict[str, Any] | None
    infos: list[dict[str, Any]] = field(default_factory=list, repr=False)
    actions: list[np.ndarray] = field(default_factory=list, repr=False)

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


def run_episode(
    env: gym.Env,
    policy: str | Policy,
    seed: int,
    record: bool = False,
    options: dict[str, Any] | None = None,
) -> EpisodeResult:
    """Run one episode of ``policy`` on ``env`` from ``env.reset(seed=seed, options=options)``.

    ``policy`` is a name of :data:`safe_envs.evaluation.policies.POLICIES` or a :class:`Policy`;
    it is reset with ``seed``. ``record=True`` keeps every info and requested action in the result.
    """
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
        if terminated or truncated:
            return EpisodeResult(seed, steps, ret, episode_stats(info), infos, actions)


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

BACKENDS = ("serial", "ray")
"""Where :func:`run_grid` runs its episodes: in this process, or as Ray tasks
(:mod:`safe_envs.evaluation.distributed`)."""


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
    for them (the serial and the Ray backend of :func:`run_grid` both call this).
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
    backend: str = "serial",
    ray_address: str | None = None,
    chunk_size: int | None = None,
) -> GridResult:
    """Every combination env × policy × shield × seed, in that nesting order, one episode each.

    Each episode is reset with its seed (env and policy), so the rows depend on the grid only, not on
    where or in which order the episodes run. ``record`` lists the ``(env, policy, shield, seed)``
    episodes to keep whole (``record=True``).

    Args:
        backend: ``"serial"`` (this process; one env stack per ``(env, shield)``, reused) or ``"ray"``
            (chunks of ``chunk_size`` episodes of one cell as Ray tasks, needs the ``ray`` extra;
            :func:`safe_envs.evaluation.distributed.run_grid_ray`). Both give the same rows in the same
            order (except the wall-clock entries ``t`` and ``mean_solve_time_s``).
        ray_address: with ``backend="ray"``: the cluster to connect to (``ray.init(address=...)``); ``None``
            uses ``RAY_ADDRESS`` or starts a local instance.
        chunk_size: with ``backend="ray"``: episodes per task (``None``: about four tasks per CPU).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "serial" and (ray_address is not None or chunk_size is not None):
        raise ValueError(
            f"ray_address and chunk_size need backend='ray', got ray_address={ray_address!r}, "
            f"chunk_size={chunk_size!r} with backend='serial'"
        )
    runs = grid_runs(envs, policies, shields, seeds)
    if backend == "ray":
        from safe_envs.evaluation.distributed import run_grid_ray

        pairs = run_grid_ray(runs, solver, env_kwargs, record, progress, ray_address, chunk_size)
    else:
        pairs = run_episodes(runs, solver, env_kwargs, record, progress)
    recorded = {run: res for run, (_, res) in zip(runs, pairs, strict=True) if res is not None}
    return GridResult([row for row, _ in pairs], recorded)
