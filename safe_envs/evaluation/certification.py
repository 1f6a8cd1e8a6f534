"""Certify a per-episode violation probability: run episodes until the bound is below a target.

:func:`certify` runs one (env, policy, shield) cell on the seeds ``first_seed, first_seed + 1, …`` and
stops at the first of

* **certified** — ``n`` episodes without a violation whose one-sided Clopper–Pearson upper bound
  (:func:`~safe_envs.evaluation.stats.upper_bound`, ``1 − α^{1/n}`` at no events) is below the target
  ``p``: ``n`` = :func:`~safe_envs.evaluation.stats.episodes_to_certify` ``(p)``, 299 for
  ``p = 0.01`` at 95 %;
* **refuted** — an episode with a violation (any step with a barrier ``h < 0`` on the true state):
  its seed is reported, and ``n`` counts the episodes up to and including it;
* **not certified** — ``max_episodes`` clean episodes whose bound is still at or above ``p``.

The stopping rule is fixed in advance (``n`` clean episodes, or stop at the first violation), so the
certified statement "``P[violation] < p`` with confidence ``1 − α``" is the fixed-``n`` test's: a run
that stops early has refuted, never certified.

Where the env id has a natively batched env (a registered ``vector_entry_point``; Gymnasium ≥ 1.0) and
the policy is one of :data:`BATCHED_POLICIES` (one cheap policy object per sub-env), episodes run
``batch_size`` at a time in one ``VectorRecordSafetyStatistics(VectorCBFShield(batched env))`` stack
(:func:`safe_envs.make_shielded_vector`): sub-env ``j`` is reset with seed ``s_j`` and driven by its
own policy reset with ``s_j``, which gives the episode the single env gives with that seed
(``tests/safe_envs/test_shielded.py``: the batched twin equals the ``SyncVectorEnv`` of single twins).
Every other policy (attackers that keep per-episode state, or query the shield) runs episode by
episode through :func:`~safe_envs.evaluation.runner.run_episode`, as ``safe-envs-evaluate`` does.

The bound is about the distribution the seeds sample: :attr:`CertifyResult.distinct_episodes` counts
the different episodes (as :func:`~safe_envs.evaluation.summary.summarise` does); a fixed scene under a
deterministic policy repeats one episode for every seed, and its certificate says nothing about
other scenes.

Example:
    >>> r = certify("safe_envs/ACC-v2", "max", p=0.5, env_kwargs={"duration_s": 1.0}, progress=False)
    >>> r.verdict, r.episodes, round(r.bound, 3)
    ('certified', 5, 0.451)
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from safe_envs.evaluation.policies import ConstantPolicy, Policy, make_policy
from safe_envs.evaluation.runner import STATS_KEY, check_env_ids, make_run_env, run_episode
from safe_envs.evaluation.stats import DEFAULT_CONFIDENCE, check_confidence, episodes_to_certify, upper_bound

__all__ = [
    "BATCHED_POLICIES",
    "DEFAULT_MAX_EPISODES",
    "VERDICTS",
    "CertifyResult",
    "certify",
    "has_batched_env",
]

BATCHED_POLICIES: frozenset[str] = frozenset(
    {"nominal", "random", "zero", "max", "min", "bangbang", "adversary"}
)
"""Policies :func:`certify` runs batched (one object per sub-env, each reset with its sub-env's seed)."""

DEFAULT_MAX_EPISODES = 100_000
"""The default cap of :func:`certify` (about ``p = 3e-5`` at 95 %)."""

VERDICTS = ("certified", "refuted", "not certified")
"""The outcomes of :func:`certify` (module docstring)."""

_DISTINCT_KEYS = ("r", "l", "min_h", "violation_steps", "relaxed_steps", "mean_correction")


@dataclass(frozen=True)
class CertifyResult:
    """The outcome of :func:`certify` for one (env, policy, shield) cell.

    Attributes:
        env, policy, shield: the cell (``shield`` ``"on"``/``"off"``); ``env_kwargs`` its env arguments.
        target: the probability ``p`` to certify; ``confidence``: ``1 − α``.
        verdict: one of :data:`VERDICTS`.
        episodes: episodes counted (up to and including the violating one when refuted).
        violating_episodes: 0, or 1 when refuted.
        bound: the upper bound on the per-episode violation probability after ``episodes``
            (``upper_bound(violating_episodes, episodes, confidence)``).
        needed: the clean episodes that certify ``target`` (:func:`episodes_to_certify`).
        first_seed: the first seed; ``violating_seed``: the refuting episode's seed (else ``None``).
        collision_episodes: episodes with a collision among those counted.
        distinct_episodes: different episodes among those counted (:func:`summarise`'s comparison).
        relaxed_steps, steps: relaxed shield steps and all steps over the episodes counted.
        batched: whether the episodes ran in a natively batched env; ``batch_size`` its sub-envs (at most).
        wall_s: wall time of the run (s).
    """

    env: str
    policy: str
    shield: str
    env_kwargs: dict[str, Any]
    target: float
    confidence: float
    verdict: str
    episodes: int
    violating_episodes: int
    bound: float
    needed: int
    first_seed: int
    violating_seed: int | None
    collision_episodes: int
    distinct_episodes: int
    relaxed_steps: int
    steps: int
    batched: bool
    batch_size: int
    wall_s: float

    def to_dict(self) -> dict[str, Any]:
        """The result as a JSON-ready dict."""
        return asdict(self)

    def markdown(self) -> str:
        """One Markdown line: the cell, the verdict, ``n``, the bound reached and the run's cost."""
        cell = f"`{self.env}`" + (f" `{self.env_kwargs}`" if self.env_kwargs else "")
        cell += f", `{self.policy}`, shield {self.shield}"
        how = f"batched ×{self.batch_size}" if self.batched else "serial"
        if self.verdict == "refuted":
            what = f"**refuted** at seed {self.violating_seed} (episode {self.episodes})"
        elif self.verdict == "certified":
            what = f"**certified** p < {self.target:g}"
        else:
            what = f"**not certified** p < {self.target:g} (cap {self.episodes} of {self.needed} needed)"
        return (
            f"- {cell}: {what}: {self.violating_episodes} violating of {self.episodes} episodes "
            f"(seeds {self.first_seed}…, {self.distinct_episodes} distinct), p ≤ {self.bound:.4g} at "
            f"{self.confidence:.0%}; {self.collision_episodes} collisions, relaxed "
            f"{self.relaxed_steps / self.steps if self.steps else float('nan'):.2%} of steps; "
            f"{self.wall_s:.0f} s {how}"
        )


def has_batched_env(env_id: str) -> bool:
    """Whether ``env_id`` registers a natively batched env and Gymnasium can make it (≥ 1.0)."""
    return gym.spec(env_id).vector_entry_point is not None and hasattr(gym.vector, "AutoresetMode")


def _check_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an integer >= {low}, got {value!r}")
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {value!r}")
    return int(value)


def _sub_info(infos: Mapping[str, Any], i: int) -> dict[str, Any]:
    """Sub-env ``i``'s info from a vector env's info dict: ``infos[key][i]`` for every array key whose
    mask ``infos["_key"]`` (where present) holds for ``i``."""
    out: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_") or not isinstance(value, np.ndarray):
            continue
        mask = infos.get(f"_{key}")
        if mask is None or bool(mask[i]):
            out[key] = value[i]
    return out


def _batched_episodes(
    env_id: str,
    policy: str,
    shield: bool,
    seeds: Sequence[int],
    solver: str,
    env_kwargs: dict[str, Any],
    shield_kwargs: dict[str, Any],
    bar: Any = None,
) -> list[dict[str, Any]]:
    """One episode per seed, all at once in a natively batched env: each sub-env's first episode's
    statistics (``VectorRecordSafetyStatistics``), in seed order; ``bar`` (a tqdm bar) counts the
    episodes as they end."""
    from safe_envs.shielded import make_shielded_vector
    from shields import VectorRecordSafetyStatistics

    spec = gym.spec(env_id)
    n = len(seeds)
    vector_entry = spec.vector_entry_point
    kwargs = {**spec.kwargs, **env_kwargs}
    if shield:
        venv = make_shielded_vector(
            n, base_vector_entry_point=str(vector_entry), shield={"solver": solver, **shield_kwargs}, **kwargs
        )
    else:
        venv = VectorRecordSafetyStatistics(
            gym.make_vec(env_id, n, vectorization_mode="vector_entry_point", **env_kwargs)
        )
    try:
        space = venv.single_action_space
        model = getattr(venv.unwrapped, "safety_model", None)
        policies: list[Policy] = [make_policy(policy, space, int(s), safety_model=model) for s in seeds]
        constant = all(isinstance(p, ConstantPolicy) for p in policies)
        obs, infos = venv.reset(seed=[int(s) for s in seeds])  # type: ignore[arg-type]  # per sub-env
        rows: list[dict[str, Any] | None] = [None] * n
        done = np.zeros(n, dtype=bool)
        while not done.all():
            if constant:
                actions = np.stack([p.action for p in policies])  # type: ignore[attr-defined]
            else:
                actions = np.stack([p(obs[i], _sub_info(infos, i)) for i, p in enumerate(policies)])
            obs, _, _, _, infos = venv.step(actions)
            if STATS_KEY in infos:
                stats = infos[STATS_KEY]
                ended = np.flatnonzero(np.asarray(infos[f"_{STATS_KEY}"]) & ~done)
                for i in ended:
                    rows[i] = {k: v[i].item() for k, v in stats.items() if not k.startswith("_")}
                    done[i] = True
                if bar is not None and ended.size:
                    bar.update(int(ended.size))
    finally:
        venv.close()
    return [r for r in rows if r is not None]


def certify(
    env_id: str,
    policy: str,
    p: float,
    *,
    shield: bool = True,
    confidence: float = DEFAULT_CONFIDENCE,
    first_seed: int = 0,
    max_episodes: int = DEFAULT_MAX_EPISODES,
    solver: str = "auto",
    env_kwargs: dict[str, Any] | None = None,
    shield_kwargs: dict[str, Any] | None = None,
    batch_size: int = 1000,
    progress: bool = True,
) -> CertifyResult:
    """Run ``policy`` on ``env_id`` until the violation probability is certified below ``p`` or a
    violation refutes it (module docstring).

    Args:
        env_id: a base env id (as :func:`~safe_envs.evaluation.runner.make_run_env`).
        policy: a policy name (:data:`~safe_envs.evaluation.policies.POLICIES`).
        p: the per-episode violation probability to certify, in (0, 1).
        shield: run under the CBF shield (``False``: the unshielded baseline).
        confidence: ``1 − α`` of the bound, in (0, 1).
        first_seed: the first episode's seed; episode ``j`` uses ``first_seed + j``.
        max_episodes: the cap; below :func:`episodes_to_certify` ``(p)`` the run can only refute or
            end "not certified".
        solver, env_kwargs, shield_kwargs: as :func:`~safe_envs.evaluation.runner.make_run_env`.
        batch_size: sub-envs per batch where the episodes run batched; 1 runs every cell serially.
        progress: show a tqdm bar of episodes.

    Raises:
        TypeError, ValueError: an argument outside the ranges above, naming it and its value.
    """
    check_env_ids([env_id], "env_id")
    needed = episodes_to_certify(p, confidence)
    confidence = check_confidence(confidence)
    first_seed = _check_int("first_seed", first_seed, 0)
    max_episodes = _check_int("max_episodes", max_episodes, 1)
    batch_size = _check_int("batch_size", batch_size, 1)
    if not isinstance(policy, str):
        raise TypeError(f"policy must be a policy name, got {policy!r}")
    kwargs = dict(env_kwargs or {})
    skw = dict(shield_kwargs or {})
    if skw and not shield:
        raise ValueError(f"shield_kwargs={skw!r} need shield=True")
    total = min(needed, max_episodes)
    batched = batch_size > 1 and policy in BATCHED_POLICIES and has_batched_env(env_id)
    rows: list[dict[str, Any]] = []
    violating_seed: int | None = None
    start = time.perf_counter()
    bar = tqdm(total=total, desc=f"certify {env_id} {policy}", unit="ep", disable=not progress)
    try:
        if batched:
            while len(rows) < total and violating_seed is None:
                seeds = [first_seed + len(rows) + j for j in range(min(batch_size, total - len(rows)))]
                batch = _batched_episodes(env_id, policy, shield, seeds, solver, kwargs, skw, bar)
                for seed, row in zip(seeds, batch, strict=True):
                    rows.append(row)
                    if row["violated"]:
                        violating_seed = seed
                        break
        else:
            env = make_run_env(env_id, shield, solver, kwargs, shield_kwargs=skw or None)
            try:
                for seed in range(first_seed, first_seed + total):
                    stats = run_episode(env, policy, seed).stats
                    if stats is None:  # pragma: no cover - make_run_env always records
                        raise RuntimeError(f"no episode statistics in info[{STATS_KEY!r}]")
                    rows.append(stats)
                    bar.update(1)
                    if stats["violated"]:
                        violating_seed = seed
                        break
            finally:
                env.close()
    finally:
        bar.close()
    wall = time.perf_counter() - start
    k = int(violating_seed is not None)
    n = len(rows)
    bound = upper_bound(k, n, confidence)
    verdict = "refuted" if k else ("certified" if bound < p else "not certified")
    return CertifyResult(
        env=env_id,
        policy=policy,
        shield="on" if shield else "off",
        env_kwargs=kwargs,
        target=float(p),
        confidence=confidence,
        verdict=verdict,
        episodes=n,
        violating_episodes=k,
        bound=bound,
        needed=needed,
        first_seed=first_seed,
        violating_seed=violating_seed,
        collision_episodes=int(sum(bool(r["collision"]) for r in rows)),
        distinct_episodes=len({tuple(float(r[key]).hex() for key in _DISTINCT_KEYS) for r in rows}),
        relaxed_steps=int(sum(int(r["relaxed_steps"]) for r in rows)),
        steps=int(sum(int(r["l"]) for r in rows)),
        batched=batched,
        batch_size=min(batch_size, total) if batched else 1,
        wall_s=wall,
    )
