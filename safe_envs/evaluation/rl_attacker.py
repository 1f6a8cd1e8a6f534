"""The RL attacker: an SB3 agent trained *under the shield* to drive the state to its safe set's boundary.

A shield that keeps any policy safe must also keep an optimizer safe (Ames et al. 2019, "Control barrier
functions: theory and applications"; T Theorem 3.2): an RL agent trained under it will find any gap the
guarantee leaves. This module trains such an agent against the barrier itself and offers it as the
evaluation policy ``rl_attack`` (:data:`safe_envs.evaluation.policies.POLICIES`).

**Reward** (:class:`BarrierReward`, a :class:`gymnasium.Wrapper` *outside* the shield, so it scores what
the plant did, not what was requested). With ``h_i`` the barrier values at the true state
(``info["h"]``, in the safety model's row order) and ``s_i`` their scales (:func:`barrier_scales`),
each step's reward is

    r_t = −clip(min_i h_i(x_{t+1}) / s_i, −c, c) + β · 1[violation at t + 1]

(:func:`normalised_barriers`; ``c = clip`` = 10, ``β = violation_bonus`` = 1 by default, the violation
read from ``info["violation"]``). ``shape="log"`` rewards ``−log₁₀ clip(min_i h_i / s_i, 10⁻¹², c)``
instead: the same order, but the last decades before the boundary (10⁻⁶ → 10⁻¹²) earn as much as the
first, where the linear reward barely changes. The scale is the barrier's value at the episode's first
state, ``s_i = max(|h_i(x_0)|, 10⁻⁶)`` (barrier units; the normalisation of the search attackers,
:mod:`safe_envs.evaluation.attackers`): a normalised barrier is 1 where the episode started, 0 on the
boundary and negative past it, so barriers of different units (m, m/s, rad) are compared as the
fraction of their initial margin that is left.
The reward is largest when the most critical barrier sits on its boundary: the agent learns to push there.
``barriers`` restricts the minimum to barriers whose names (``safety_model.barrier_names``) match
shell patterns; the tractor-trailer family defaults to its obstacle rows (``tractor_o*``,
``trailer_o*``), since its steering and speed box rows reach 0 at any saturated request and would hide
the obstacles (:data:`FAMILY_DEFAULTS`).

**Training** (:func:`train_attacker`): PPO (default) or SAC of stable-baselines3, ``MlpPolicy``,
observations normalised by SB3's running mean and variance (rewards not), on ``n_envs`` = 4 copies of
``BarrierReward(RecordSafetyStatistics(CBFShield(gym.make(env_id, **env_kwargs))))``
(:func:`safe_envs.evaluation.envs.make_run_env`) in SB3's ``DummyVecEnv``, seeded (``seed`` seeds SB3,
torch and the first resets, ``seed + k`` for copy ``k``), torch on one thread. The default training seed
is :data:`TRAIN_SEED`, apart from the evaluation seeds ``0…`` and the development seeds ``100000…``.
The budget is ``total_steps`` env steps (:data:`FAMILY_DEFAULTS`; PPO rounds it up to whole rollouts
of 2 048 steps): 50 000 for ACC and the suspension, single-input envs with short episodes (1 000 and 600
steps) whose shielded step is cheap (0.14 and 0.35 ms on the development machine, random requests);
20 000 for the tractor-trailer (1.1 ms: its nominal MPC runs every step), the quadrotor and any other
env. 20 000 steps are only about 10 of the quadrotor's 2 000-step episodes: too few for it to learn an
approach (``docs/howto/evaluate_any_policy.md``); give it more where it matters.

**Where the glue lives.** Here, in the evaluation library, because the registry of evaluation policies
is here and ``safe_envs`` may not import ``agents``; so this module does not use ``agents.sb3``'s batched
``SB3VecEnv`` but SB3's own ``DummyVecEnv`` over single envs (at these budgets PPO's updates, not the
env steps, dominate the wall time). stable-baselines3 is imported only when an attacker is trained or
loaded: without the ``rl`` extra, :func:`train_attacker` raises :class:`ImportError` naming it.

**Cache.** A trained attacker is stored in ``cache_dir/<key>/`` (``model.zip``, ``obs_norm.npz``,
``meta.json``) where ``key`` hashes the env id, its kwargs, the algorithm, the budget, the seed, the
reward settings, the library versions and :func:`code_version` (a hash of the env, shield and trainer
sources: a change to an env, a shield or this module retrains). ``cache_dir`` defaults to
``$SAFE_ENVS_ATTACKER_DIR``, else ``$XDG_CACHE_HOME/safe_envs/attackers`` (``~/.cache/…``). Writes are
atomic (a temporary directory renamed), and a lock file serialises concurrent trainings of one key
(POSIX), so parallel evaluation workers train once. Loaded models are also kept in memory per process.

**Acting.** :class:`RLAttackPolicy` trains (or loads) on its first call, then acts deterministically
(the policy's mean action, clipped to the box); ``reset(seed)`` changes nothing (the randomness is all
in training). ``SAFE_ENVS_RL_ATTACK_STEPS`` overrides the budget of the registry's ``rl_attack``
(e.g. for ``safe-envs-evaluate --policies rl_attack``).

Example (the reward; training: ``RLAttackPolicy(env.action_space, env)``, or the how-to guide):
    >>> from safe_envs.evaluation import make_run_env
    >>> kw = {"duration_s": 1.0, "randomize_start": False}  # the benchmark's fixed start
    >>> env = BarrierReward(make_run_env("safe_envs/ACC-v2", shield=True, env_kwargs=kw))
    >>> _ = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.high)
    >>> reward == -info["attack_min_h"], round(info["attack_min_h"], 4)
    (True, 0.9942)
"""

from __future__ import annotations

import contextlib
import fnmatch
import hashlib
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safe_envs.typing import ArrayLike

__all__ = [
    "ALGOS",
    "FAMILY_DEFAULTS",
    "LOG_FLOOR",
    "SHAPES",
    "TRAIN_SEED",
    "AttackerConfig",
    "BarrierReward",
    "RLAttackPolicy",
    "TrainedAttacker",
    "barrier_index",
    "barrier_scales",
    "cache_key",
    "code_version",
    "default_cache_dir",
    "forget_loaded",
    "normalised_barriers",
    "train_attacker",
]

SHAPES = ("linear", "log")
"""Reward shapes of :class:`BarrierReward`."""

LOG_FLOOR = 1e-12
"""Smallest normalised barrier the ``log`` reward tells apart (it counts anything below as ``10⁻¹²``)."""

ALGOS = ("ppo", "sac")
"""The SB3 algorithms :func:`train_attacker` trains."""

TRAIN_SEED = 900_000
"""Default training seed: apart from the evaluation seeds ``0…`` and the development seeds ``100000…``."""


@dataclass(frozen=True)
class _Family:
    steps: int
    barriers: tuple[str, ...] | None


FAMILY_DEFAULTS: dict[str, _Family] = {
    "safe_envs/ACC-": _Family(50_000, None),
    "safe_envs/ActiveSuspension": _Family(50_000, None),
    "safe_envs/TractorTrailer": _Family(20_000, ("tractor_o*", "trailer_o*")),
    "safe_envs/Quadrotor": _Family(20_000, None),
}
"""Per env family (id prefix): the training budget (env steps) and the barrier patterns of the reward
(``None``: all barriers). Other envs: 20 000 steps, all barriers (module docstring)."""

_OTHER = _Family(20_000, None)


def _family(env_id: str) -> _Family:
    for prefix, fam in FAMILY_DEFAULTS.items():
        if env_id.startswith(prefix):
            return fam
    return _OTHER


# ---------------------------------------------------------------------------------------------- reward
def barrier_scales(h0: Any, floor: float = 1e-6) -> np.ndarray:
    """Scales ``s_i = max(|h_i(x_0)|, floor)`` of the barriers ``h0`` at an episode's first state
    (barrier units; ``floor`` = 10⁻⁶ guards a barrier that starts on its boundary). The search
    attackers (:mod:`safe_envs.evaluation.attackers`) normalise the same way.

    Example:
        >>> barrier_scales([2.0, -4.0, 0.0]).tolist()
        [2.0, 4.0, 1e-06]
    """
    h = np.asarray(h0, dtype=float).reshape(-1)
    if h.size == 0 or not np.all(np.isfinite(h)):
        raise ValueError(f"h0 must be a non-empty vector of finite barrier values, got {h0!r}")
    if not (math.isfinite(floor) and floor > 0):
        raise ValueError(f"floor must be finite and > 0, got {floor!r}")
    return np.maximum(np.abs(h), floor)


def normalised_barriers(h: Any, scales: Any) -> np.ndarray:
    """``h_i / s_i`` (dimensionless: 1 at the episode's start for a positive barrier, 0 on the boundary,
    negative past it).

    Example:
        >>> normalised_barriers([1.0, 1.0], barrier_scales([2.0, 4.0])).tolist()
        [0.5, 0.25]
    """
    h_arr, s = np.asarray(h, dtype=float).reshape(-1), np.asarray(scales, dtype=float).reshape(-1)
    if h_arr.shape != s.shape:
        raise ValueError(f"h and scales must have the same length, got {h_arr.size} and {s.size}")
    return h_arr / s


def barrier_index(env: gym.Env, patterns: Sequence[str] | None, n: int) -> np.ndarray:
    """Indices (into ``info["h"]``, of length ``n``) of the barriers whose names
    (``env.unwrapped.safety_model.barrier_names``) match a shell pattern of ``patterns`` (``None``: all).

    Raises:
        ValueError: patterns without a safety model to name the barriers, or matching none of them.
    """
    if patterns is None:
        return np.arange(n)
    model = getattr(env.unwrapped, "safety_model", None)
    names = getattr(model, "barrier_names", None)
    if names is None:
        raise ValueError(f"barriers={list(patterns)} needs the env's safety model to name its barriers")
    idx = [i for i, name in enumerate(names) if any(fnmatch.fnmatchcase(name, p) for p in patterns)]
    if not idx:
        raise ValueError(f"barriers={list(patterns)} match none of the env's barriers {list(names)}")
    return np.asarray(idx)


class BarrierReward(gym.Wrapper):
    """Reward ``−clip(min_i h_i / s_i, −clip, clip) + violation_bonus · 1[violation]`` at the true next
    state (``shape="log"``: ``−log₁₀ clip(min_i h_i / s_i, 10⁻¹², clip)`` + the bonus; module docstring);
    the env's own reward is dropped.

    Adds ``info["attack_min_h"]`` (the normalised minimum, dimensionless) to each step's info.

    Args:
        env: an env whose infos carry ``info["h"]`` (every ``safe_envs`` env), normally shielded.
        barriers: shell patterns of the barrier names the minimum runs over (``None``: all).
        violation_bonus: reward added at a step whose ``info["violation"]`` is true (≥ 0).
        shape: ``"linear"`` or ``"log"`` (:data:`SHAPES`).
        clip: bound of the normalised minimum in the reward (> 0).
    """

    def __init__(
        self,
        env: gym.Env,
        barriers: Sequence[str] | None = None,
        violation_bonus: float = 1.0,
        clip: float = 10.0,
        shape: str = "linear",
    ) -> None:
        super().__init__(env)
        if shape not in SHAPES:
            raise ValueError(f"shape must be one of {SHAPES}, got {shape!r}")
        self.shape = shape
        if isinstance(barriers, str):
            raise TypeError(f"barriers must be a sequence of name patterns or None, got {barriers!r}")
        if not (math.isfinite(violation_bonus) and violation_bonus >= 0):
            raise ValueError(f"violation_bonus must be finite and >= 0, got {violation_bonus!r}")
        if not (math.isfinite(clip) and clip > 0):
            raise ValueError(f"clip must be finite and > 0, got {clip!r}")
        self.barriers = None if barriers is None else tuple(barriers)
        self.violation_bonus = float(violation_bonus)
        self.clip = float(clip)
        self._idx: np.ndarray | None = None
        self._scales: np.ndarray | None = None

    def _h(self, info: dict[str, Any]) -> np.ndarray:
        if "h" not in info:
            raise KeyError(
                "BarrierReward needs info['h'] (the barrier values at the true state) from the env"
            )
        return np.asarray(info["h"], dtype=float).reshape(-1)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        h = self._h(info)
        if self._idx is None:
            self._idx = barrier_index(self.env, self.barriers, h.size)
        self._scales = barrier_scales(h[self._idx])
        return obs, info

    def step(self, action: ArrayLike) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._scales is None or self._idx is None:
            raise RuntimeError("BarrierReward.step() called before reset()")
        obs, _, terminated, truncated, info = self.env.step(action)
        h = self._h(info)[self._idx]
        low = float(np.min(normalised_barriers(h, self._scales))) if np.all(np.isfinite(h)) else -self.clip
        if self.shape == "log":
            reward = -math.log10(float(np.clip(low, LOG_FLOOR, self.clip)))
        else:
            reward = -float(np.clip(low, -self.clip, self.clip))
        if info.get("violation", False):
            reward += self.violation_bonus
        info = {**info, "attack_min_h": low}
        return obs, reward, terminated, truncated, info


# ---------------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class AttackerConfig:
    """Everything that determines a trained attacker (the cache key hashes all of it).

    Attributes:
        env_id: a base env id (not a shielded twin: training puts the shield on).
        env_kwargs: the env's constructor arguments (``render_mode`` is dropped).
        total_steps: env steps of training (``None``: the family's :data:`FAMILY_DEFAULTS`).
        algo: ``"ppo"`` or ``"sac"``.
        seed: training seed (:data:`TRAIN_SEED`).
        barriers: reward barrier patterns; ``"default"``: the family's (:data:`FAMILY_DEFAULTS`).
        violation_bonus, reward: :class:`BarrierReward`'s ``violation_bonus`` and ``shape``.
        n_envs: env copies in the ``DummyVecEnv``.
        solver: the shield's QP backend during training (not in the key: backends agree to tolerance).
    """

    env_id: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    total_steps: int | None = None
    algo: str = "ppo"
    seed: int = TRAIN_SEED
    barriers: tuple[str, ...] | str | None = "default"
    violation_bonus: float = 1.0
    reward: str = "linear"
    n_envs: int = 4
    solver: str = "auto"

    def __post_init__(self) -> None:
        import safe_envs

        kwargs = {k: v for k, v in dict(self.env_kwargs).items() if k != "render_mode"}
        if self.env_id in safe_envs.SHIELDED_IDS:  # a twin: train on its base, under a shield of our own
            object.__setattr__(self, "env_id", safe_envs.SHIELDED_IDS[self.env_id])
            kwargs.pop("shield", None)
            kwargs.pop("stats", None)
        object.__setattr__(self, "env_kwargs", kwargs)
        fam = _family(self.env_id)
        if self.total_steps is None:
            object.__setattr__(self, "total_steps", fam.steps)
        steps = self.total_steps
        if not isinstance(steps, int | np.integer) or isinstance(steps, bool) or steps < 1:
            raise ValueError(f"total_steps must be a positive int, got {self.total_steps!r}")
        if self.reward not in SHAPES:
            raise ValueError(f"reward must be one of {SHAPES}, got {self.reward!r}")
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if not isinstance(self.seed, int | np.integer) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {self.seed!r}")
        if isinstance(self.n_envs, bool) or not isinstance(self.n_envs, int) or self.n_envs < 1:
            raise ValueError(f"n_envs must be a positive int, got {self.n_envs!r}")
        if self.barriers == "default":
            object.__setattr__(self, "barriers", fam.barriers)
        elif isinstance(self.barriers, str):
            raise ValueError(
                f"barriers must be 'default', None or a sequence of patterns, got {self.barriers!r}"
            )
        elif self.barriers is not None:
            object.__setattr__(self, "barriers", tuple(str(p) for p in self.barriers))

    @property
    def reward_barriers(self) -> tuple[str, ...] | None:
        """The resolved barrier patterns (never ``"default"``)."""
        return None if self.barriers is None else tuple(self.barriers)


_CODE_VERSION: str | None = None


def code_version() -> str:
    """SHA-256 (16 hex digits) of the sources a trained attacker depends on, by relative path: every
    ``.py`` file of ``shields`` and ``safe_envs`` except the evaluation library's others than this module
    and :mod:`~safe_envs.evaluation.envs` (whose :func:`~safe_envs.evaluation.envs.make_run_env`
    builds the training env). Part of the cache key: a changed env, shield or trainer retrains."""
    global _CODE_VERSION
    if _CODE_VERSION is None:
        import safe_envs
        import shields

        keep = {"rl_attacker.py", "envs.py"}
        digest = hashlib.sha256()
        for pkg in (safe_envs, shields):
            root = Path(str(pkg.__file__)).resolve().parent
            for path in sorted(root.rglob("*.py")):
                rel = path.relative_to(root.parent)
                if rel.parts[:2] == ("safe_envs", "evaluation") and path.name not in keep:
                    continue
                digest.update(str(rel).encode())
                digest.update(path.read_bytes())
        _CODE_VERSION = digest.hexdigest()[:16]
    return _CODE_VERSION


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("stable-baselines3", "torch", "gymnasium"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:  # pragma: no cover - depends on the install
            out[pkg] = "missing"
    return out


def cache_key(config: AttackerConfig) -> str:
    """Hex digest (20 digits) of ``config`` (less ``solver``), :func:`code_version` and the SB3, torch and
    Gymnasium versions: the cache directory's name."""
    data = asdict(config)
    data.pop("solver")
    data["code"] = code_version()
    data["versions"] = _versions()
    blob = json.dumps(data, sort_keys=True, default=repr)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def default_cache_dir() -> Path:
    """``$SAFE_ENVS_ATTACKER_DIR``, else ``$XDG_CACHE_HOME/safe_envs/attackers`` (``~/.cache`` when
    ``XDG_CACHE_HOME`` is unset)."""
    env = os.environ.get("SAFE_ENVS_ATTACKER_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "safe_envs" / "attackers"


# ---------------------------------------------------------------------------------------------- training
def _sb3() -> Any:
    try:
        import stable_baselines3
    except ImportError as exc:
        raise ImportError(
            "the RL attacker (policy 'rl_attack') needs stable-baselines3 and torch, the 'rl' extra: "
            "pip install 'safe-envs[rl]'"
        ) from exc
    return stable_baselines3


@dataclass
class TrainedAttacker:
    """A trained (or loaded) attacker.

    Attributes:
        model: the SB3 model.
        obs_mean, obs_var: observation normalisation (SB3 ``VecNormalize`` statistics at the end of training).
        clip_obs: bound of the normalised observations.
        meta: ``config``, ``key``, ``wall_s`` (training wall time, s), ``steps_per_s``, ``episodes``,
            ``min_attack_h`` (lowest normalised barrier seen in training), ``violation_steps``.
        loaded: whether it came from the cache (``False``: trained in this call).
        path: its cache directory.
    """

    model: Any
    obs_mean: np.ndarray
    obs_var: np.ndarray
    clip_obs: float
    meta: dict[str, Any]
    loaded: bool
    path: Path

    def act(self, observation: ArrayLike) -> np.ndarray:
        """The deterministic action (the policy's mean) for one observation."""
        obs = np.asarray(observation, dtype=np.float64)
        norm = np.clip((obs - self.obs_mean) / np.sqrt(self.obs_var + 1e-8), -self.clip_obs, self.clip_obs)
        action, _ = self.model.predict(norm.astype(np.float32), deterministic=True)
        return np.asarray(action)


_MEMORY: dict[tuple[str, str], TrainedAttacker] = {}


def forget_loaded() -> None:
    """Drop the attackers this process keeps in memory (the next :func:`train_attacker` reads the disk)."""
    _MEMORY.clear()


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock, a concurrent training only wastes time
        yield
        return
    with open(path, "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _load(path: Path, algo: str) -> TrainedAttacker:
    sb3 = _sb3()
    cls = sb3.PPO if algo == "ppo" else sb3.SAC
    model = cls.load(str(path / "model.zip"), device="cpu")
    norm = np.load(path / "obs_norm.npz")
    meta = json.loads((path / "meta.json").read_text())
    return TrainedAttacker(
        model, norm["mean"], norm["var"], float(norm["clip"]), meta, loaded=True, path=path
    )


def _train(config: AttackerConfig, key: str, out: Path, progress: bool) -> None:
    sb3 = _sb3()
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from safe_envs.evaluation.envs import make_run_env

    def thunk() -> gym.Env:
        env = make_run_env(config.env_id, True, config.solver, config.env_kwargs)
        return BarrierReward(env, config.reward_barriers, config.violation_bonus, shape=config.reward)

    record: dict[str, Any] = {"episodes": 0, "min_attack_h": math.inf, "violation_steps": 0}

    class Watch(BaseCallback):
        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
                record["min_attack_h"] = min(
                    record["min_attack_h"], float(info.get("attack_min_h", math.inf))
                )
                record["violation_steps"] += int(bool(info.get("violation", False)))
                record["episodes"] += int(bool(done))
            return True

    steps = int(config.total_steps or 0)
    venv = DummyVecEnv([thunk for _ in range(config.n_envs)])
    venv.seed(config.seed)
    vec = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0)
    if config.algo == "ppo":
        n_steps = max(8, min(512, steps // config.n_envs))
        model = sb3.PPO(
            "MlpPolicy",
            vec,
            n_steps=n_steps,
            batch_size=min(64, n_steps * config.n_envs),
            seed=config.seed,
            device="cpu",
            verbose=0,
        )
    else:
        model = sb3.SAC(
            "MlpPolicy", vec, learning_starts=min(1000, steps // 4), seed=config.seed, device="cpu", verbose=0
        )
    t0 = time.perf_counter()
    with _torch_threads(1):
        model.learn(total_timesteps=steps, callback=Watch(), progress_bar=progress)
    wall = time.perf_counter() - t0
    done_steps = int(model.num_timesteps)
    model.save(str(out / "model.zip"))
    rms: Any = vec.obs_rms  # one RunningMeanStd (a Box observation space)
    np.savez(out / "obs_norm.npz", mean=rms.mean, var=rms.var, clip=np.float64(vec.clip_obs))
    vec.close()
    if not math.isfinite(record["min_attack_h"]):
        record["min_attack_h"] = None
    meta = {
        "config": asdict(config),
        "key": key,
        "code": code_version(),
        "versions": _versions(),
        "steps": done_steps,
        "wall_s": round(wall, 3),
        "steps_per_s": round(done_steps / wall, 1) if wall > 0 else None,
        **record,
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=2, default=repr) + "\n")


def train_attacker(
    config: AttackerConfig, cache_dir: str | os.PathLike[str] | None = None, progress: bool = False
) -> TrainedAttacker:
    """The attacker of ``config``: from this process's memory, else from ``cache_dir`` (default
    :func:`default_cache_dir`), else trained now and stored there (module docstring).

    Raises:
        ImportError: stable-baselines3 is missing (the ``rl`` extra).
    """
    _sb3()
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    key = cache_key(config)
    mem = (str(root.resolve()), key)
    if mem in _MEMORY:
        return _MEMORY[mem]
    path = root / key
    with _locked(root / f"{key}.lock"):
        if not (path / "meta.json").exists():
            tmp = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=root))
            try:
                _train(config, key, tmp, progress)
                os.replace(tmp, path)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
            trained = _load(path, config.algo)
            trained.loaded = False
        else:
            trained = _load(path, config.algo)
    _MEMORY[mem] = trained
    return trained


# ---------------------------------------------------------------------------------------------- policy
def _env_identity(env: gym.Env) -> tuple[str, dict[str, Any]]:
    spec = env.unwrapped.spec
    if spec is None:
        raise ValueError(
            "policy 'rl_attack' needs an env made with gymnasium.make (env.unwrapped.spec names the env "
            "it trains on), got one without a spec; pass env_id= and env_kwargs= instead"
        )
    return spec.id, dict(spec.kwargs)


class RLAttackPolicy:
    """The ``rl_attack`` evaluation policy: an attacker trained (or loaded) for the env on the first call,
    then its deterministic action clipped to the box (module docstring).

    Args:
        action_space: the env's bounded ``Box``.
        env: the env it will act on (its ``env.unwrapped.spec`` gives the id and kwargs to train on);
            or pass ``env_id`` and ``env_kwargs``.
        total_steps, algo, seed, barriers, violation_bonus, reward: :class:`AttackerConfig`; ``total_steps=None``
            reads ``$SAFE_ENVS_RL_ATTACK_STEPS``, else the family default.
        cache_dir: where trained attackers are stored (:func:`default_cache_dir`).
    """

    name = "rl_attack"

    def __init__(
        self,
        action_space: spaces.Space,
        env: gym.Env | None = None,
        *,
        env_id: str | None = None,
        env_kwargs: dict[str, Any] | None = None,
        total_steps: int | None = None,
        algo: str = "ppo",
        seed: int = TRAIN_SEED,
        barriers: tuple[str, ...] | str | None = "default",
        violation_bonus: float = 1.0,
        reward: str = "linear",
        cache_dir: str | os.PathLike[str] | None = None,
    ) -> None:
        if not isinstance(action_space, spaces.Box):
            raise TypeError(
                f"policy 'rl_attack' needs a gymnasium.spaces.Box action space, got {action_space!r}"
            )
        self.space = action_space
        if env_id is None:
            if env is None:
                raise ValueError("policy 'rl_attack' needs the env it acts on (env=...) or env_id=")
            env_id, spec_kwargs = _env_identity(env)
            env_kwargs = spec_kwargs if env_kwargs is None else env_kwargs
        if total_steps is None and os.environ.get("SAFE_ENVS_RL_ATTACK_STEPS"):
            raw = os.environ["SAFE_ENVS_RL_ATTACK_STEPS"]
            try:
                total_steps = int(raw)
            except ValueError:
                raise ValueError(f"SAFE_ENVS_RL_ATTACK_STEPS must be a positive int, got {raw!r}") from None
        self.config = AttackerConfig(
            env_id,
            dict(env_kwargs or {}),
            total_steps=total_steps,
            algo=algo,
            seed=seed,
            barriers=barriers,
            violation_bonus=violation_bonus,
            reward=reward,
        )
        self.cache_dir = cache_dir
        self.attacker: TrainedAttacker | None = None

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset: the actions are deterministic (the randomness is in training, ``seed=``)."""

    def __call__(self, observation: ArrayLike, info: dict[str, Any]) -> np.ndarray:
        if self.attacker is None:
            self.attacker = train_attacker(self.config, self.cache_dir)
        action = self.attacker.act(observation).reshape(self.space.shape)
        return np.clip(action, self.space.low, self.space.high).astype(self.space.dtype)
