"""A Gymnasium ``VectorEnv`` (shielded or not) as a stable-baselines3 ``VecEnv``: :class:`SB3VecEnv`.

SB3 trains on its own ``VecEnv`` API (``reset() -> obs``, ``step_async``/``step_wait`` returning
``(obs, rewards, dones, infos)`` with one info dict per sub-env); Gymnasium's vector envs return batched
arrays and one info dict of arrays with ``_key`` masks. :class:`SB3VecEnv` converts one into the other, so
PPO, SAC, … train on a batched, shielded env, e.g. ``VectorCBFShield(gym.make_vec(...))`` or a natively
batched env (:mod:`safe_envs.core.vector`), with one batched shield solve per step (docs/howto/sb3_vector.md).

Episode ends follow SB3's convention (that of ``DummyVecEnv`` over ``Monitor``-wrapped envs): a finished
sub-env is reset **in the same step**, ``obs[i]`` is the new episode's first observation, and
``infos[i]["terminal_observation"]`` the last one of the old; ``infos[i]["TimeLimit.truncated"]`` is
``truncated and not terminated``. From the vector env's autoreset mode:

* ``SAME_STEP`` (Gymnasium 1.x) and Gymnasium 0.29's vector envs already reset in the step: the finished
  episode's observation and info are read from ``final_obs``/``final_info`` (0.29:
  ``final_observation``/``final_info``), and the reset info goes to ``reset_infos[i]``;
* ``NEXT_STEP`` (Gymnasium 1.x's default) resets a finished sub-env on the *next* ``step`` call: the
  adapter resets it at once instead, with ``reset(options={"reset_mask": done})``, which needs a vector
  env that resets a subset without touching the others (:class:`gymnasium.vector.SyncVectorEnv`, the
  natively batched envs): a :class:`gymnasium.vector.VectorWrapper` between the adapter and such an env
  raises ``ValueError`` at construction unless it declares ``supports_reset_mask = True``, because a
  wrapper that keeps per-step state (the shield's last estimates, the statistics' running episode)
  must treat a partial reset as one. :class:`shields.VectorCBFShield` and
  :class:`shields.VectorRecordSafetyStatistics` do; :func:`make_sb3_vec_env` uses ``SAME_STEP``
  unless told otherwise.

``info`` keys per sub-env: every key whose mask is set for that sub-env (nested dicts, such as
``final_info`` or the safety statistics, converted recursively), the ``shield_*`` keys of
:class:`shields.VectorCBFShield` included. For a finished sub-env, ``infos[i]`` is the finished
step's info (keys a wrapper added outside the sub-envs are taken from the step): under ``SAME_STEP``
its ``final_info`` entry (where :class:`shields.VectorCBFShield` and
:class:`shields.VectorRecordSafetyStatistics` put a finished sub-env's ``shield_*`` keys and safety
statistics), under ``NEXT_STEP`` the step's top level.

Episodes: ``SB3VecEnv(env, monitor=True)`` adds what SB3's ``Monitor``/``VecMonitor`` add, so SB3 logs
``rollout/ep_rew_mean`` and ``rollout/ep_len_mean``: ``infos[i]["episode"] = {"r", "l", "t"}`` when
sub-env ``i`` finishes (return of the rewards the adapter returns, rounded to 6 decimals as
``Monitor``; length in steps; seconds since the adapter was made). :func:`make_sb3_vec_env` turns it on
and adds :class:`shields.VectorRecordSafetyStatistics`, so ``infos[i]["safety"]`` holds the finished
episode's aggregates (:mod:`shields.statistics`) for :class:`agents.rl.SafetyLoggerCallback`.

Seeding as SB3's: ``seed(s)`` makes the next ``reset`` use ``s, s + 1, …``; ``set_options`` likewise
(Gymnasium's vector ``reset`` takes one options dict, so per-sub-env options must all be equal).
``get_attr``/``set_attr``/``env_method`` reach the sub-envs of a ``SyncVectorEnv`` (any ``indices``);
on any other vector env they act on the vector env itself (``get_attr`` returns its attribute once per
index; ``env_method`` calls it once, on all sub-envs). ``render()`` tiles the frames of
``VectorEnv.render()``.

Requires the ``rl`` extra (``pip install 'safe-envs[rl]'``).

Example:
    >>> import gymnasium as gym
    >>> import safe_envs
    >>> from shields import VectorCBFShield
    >>> venv = gym.make_vec("safe_envs/ACC-v2", num_envs=2, vectorization_mode="sync",
    ...                     vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP})
    >>> env = SB3VecEnv(VectorCBFShield(venv))
    >>> env.seed(0)
    [0, 1]
    >>> env.reset().shape
    (2, 3)
    >>> obs, rewards, dones, infos = env.step(np.ones((2, 1), np.float32))
    >>> infos[0]["shield_applied"].shape, bool(dones[0])
    ((1,), False)
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn
except ImportError as exc:  # pragma: no cover - depends on the extra
    raise ImportError("agents.sb3 needs stable-baselines3: pip install 'safe-envs[rl]'") from exc

from safe_envs.registration import SHIELDED_IDS

__all__ = ["SB3VecEnv", "make_sb3_vec_env", "split_infos"]

GYMNASIUM_1 = hasattr(gym.vector, "VectorWrapper")  # Gymnasium 1.x (0.29 has no vector wrappers)

NEXT_STEP, SAME_STEP = "next_step", "same_step"


def split_infos(infos: dict[str, Any], num_envs: int) -> list[dict[str, Any]]:
    """Gymnasium's batched ``infos`` (arrays with ``_key`` masks) → one dict per sub-env.

    A key without a mask counts as present in every sub-env; nested dicts are split recursively.

    Example:
        >>> split_infos({"h": np.array([1.0, 2.0]), "_h": np.array([True, False])}, 2)
        [{'h': np.float64(1.0)}, {}]
    """
    out: list[dict[str, Any]] = [{} for _ in range(num_envs)]
    for key, value in infos.items():
        if key.startswith("_") and key[1:] in infos:
            continue
        mask = infos.get(f"_{key}")
        parts = split_infos(value, num_envs) if isinstance(value, dict) else None
        for i in range(num_envs):
            if mask is not None and not mask[i]:
                continue
            out[i][key] = parts[i] if parts is not None else value[i]
    return out


def make_sb3_vec_env(
    env_id: str,
    num_envs: int,
    *,
    shield: bool = True,
    shield_kwargs: dict[str, Any] | None = None,
    stats_kwargs: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    autoreset_mode: Any = None,
    seed: int | None = None,
) -> SB3VecEnv:
    """``SB3VecEnv(VectorRecordSafetyStatistics(VectorCBFShield(gym.make_vec(env_id, num_envs))), monitor=True)``.

    The natively batched env when ``env_id`` registers a ``vector_entry_point`` (else a
    ``SyncVectorEnv``), with ``autoreset_mode`` (default ``SAME_STEP``: one reset per finished episode;
    ``NEXT_STEP`` works too, through partial resets; module docstring). ``shield=False`` drops the shield
    (the statistics stay). ``shield_kwargs`` go to :class:`shields.VectorCBFShield`, ``stats_kwargs`` to
    :class:`shields.VectorRecordSafetyStatistics` (``stats_key``), ``env_kwargs`` to the env; ``seed``
    seeds the first reset. Every finished episode's ``infos[i]`` holds ``"episode"`` (SB3's
    ``ep_rew_mean``) and the safety statistics (:class:`agents.rl.SafetyLoggerCallback`).

    A shielded twin (``safe_envs/<Name>Shielded-v<k>``) brings the shield and the statistics itself: it
    needs ``shield=False`` (else ``ValueError``: it would be shielded twice), and ``stats_kwargs`` go to
    its ``stats=`` (shield options to its ``shield=``, through ``env_kwargs``). The env is built without
    the nominal controller in its infos (:func:`agents.rl.training_env_kwargs`) unless ``env_kwargs``
    sets ``nominal_info``.
    """
    from agents.rl import training_env_kwargs
    from shields import VectorCBFShield, VectorRecordSafetyStatistics

    if not GYMNASIUM_1:  # pragma: no cover - SB3 needs gymnasium 1.x
        raise TypeError("make_sb3_vec_env needs gymnasium >= 1.0")
    modes = (gym.vector.AutoresetMode.SAME_STEP, gym.vector.AutoresetMode.NEXT_STEP)
    mode = modes[0] if autoreset_mode is None else autoreset_mode
    if mode not in modes:
        raise ValueError(
            f"autoreset_mode must be gym.vector.AutoresetMode.SAME_STEP or NEXT_STEP, got {autoreset_mode!r}"
        )
    kwargs = training_env_kwargs(env_id, env_kwargs)
    if shield_kwargs and not shield:
        raise ValueError(f"shield_kwargs={shield_kwargs!r} need shield=True")
    spec = gym.spec(env_id)
    twin = spec.id in SHIELDED_IDS
    if twin and shield:
        raise ValueError(
            f"env_id={env_id!r} is a shielded twin (shield and statistics included): pass its base id, or "
            "shield=False to use the twin as it is"
        )
    if twin and stats_kwargs is not None:
        kwargs["stats"] = dict(stats_kwargs)
    if spec.vector_entry_point is not None:
        venv = gym.make_vec(
            env_id, num_envs, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs
        )
    else:
        venv = gym.make_vec(
            env_id, num_envs, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **kwargs
        )
    if not twin:
        shielded = VectorCBFShield(venv, **(shield_kwargs or {})) if shield else venv
        venv = VectorRecordSafetyStatistics(shielded, **(stats_kwargs or {}))
    env = SB3VecEnv(venv, monitor=True)
    if seed is not None:
        env.seed(seed)
    return env


def _autoreset_mode(env: gym.vector.VectorEnv) -> str:
    if not GYMNASIUM_1:
        return SAME_STEP  # 0.29: reset in the step, final_observation / final_info
    mode = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
    if mode == gym.vector.AutoresetMode.SAME_STEP:
        return SAME_STEP
    if mode == gym.vector.AutoresetMode.NEXT_STEP:
        return NEXT_STEP
    raise ValueError(
        f"SB3VecEnv supports autoreset_mode NEXT_STEP or SAME_STEP, got {mode}; make the vector env with "
        "vector_kwargs={'autoreset_mode': gym.vector.AutoresetMode.SAME_STEP}"
    )


def _check_partial_reset(env: gym.vector.VectorEnv) -> None:
    layer: Any = env
    while layer is not env.unwrapped:
        if not getattr(layer, "supports_reset_mask", False):
            raise ValueError(
                f"SB3VecEnv: the vector env autoresets on the next step, so finished sub-envs are reset with "
                f"reset(options={{'reset_mask': ...}}), but {type(layer).__name__} does not declare "
                "supports_reset_mask = True (a wrapper with per-step state would take a partial reset for a "
                "whole one); make the vector env with vector_kwargs={'autoreset_mode': "
                "gym.vector.AutoresetMode.SAME_STEP}"
            )
        layer = layer.env


class SB3VecEnv(VecEnv):
    """SB3's ``VecEnv`` over a Gymnasium vector env (module docstring: autoreset, infos, seeding).

    Args:
        env: a ``gymnasium.vector.VectorEnv`` (possibly wrapped, e.g. in
            :class:`shields.VectorCBFShield`); autoreset ``SAME_STEP`` or ``NEXT_STEP``.
        monitor: add ``infos[i]["episode"]`` at episode ends, as SB3's ``Monitor`` (module docstring);
            ``ValueError`` at an episode end whose info already holds ``"episode"``.
    """

    def __init__(self, env: gym.vector.VectorEnv, *, monitor: bool = False, **kwargs: Any) -> None:
        if kwargs:
            raise TypeError(f"SB3VecEnv got unexpected keyword arguments {sorted(kwargs)}")
        if not isinstance(env, gym.vector.VectorEnv):
            raise TypeError(f"env must be a gymnasium.vector.VectorEnv, got {type(env).__name__}")
        if not isinstance(monitor, bool):
            raise TypeError(f"monitor must be a bool, got {monitor!r}")
        self.monitor = monitor
        self.t_start = time.time()
        self._returns = np.zeros(env.num_envs)
        self._lengths = np.zeros(env.num_envs, dtype=int)
        self.venv = env
        self.mode = _autoreset_mode(env)
        if self.mode == NEXT_STEP:
            _check_partial_reset(env)
        self._subenvs: list[gym.Env] | None = getattr(env.unwrapped, "envs", None)
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self._actions: np.ndarray | None = None

    # ------------------------------------------------------------------ reset / step
    def _reset_kwargs(self) -> dict[str, Any]:
        kwargs: dict[str, Any] = {}
        if any(s is not None for s in self._seeds):
            kwargs["seed"] = list(self._seeds)
        if any(self._options):
            first = self._options[0]
            if any(o != first for o in self._options):
                raise ValueError(
                    "SB3VecEnv: a Gymnasium vector reset takes one options dict for all sub-envs, got "
                    f"different ones {self._options}"
                )
            kwargs["options"] = dict(first)
        return kwargs

    def reset(self) -> np.ndarray:
        obs, infos = self.venv.reset(**self._reset_kwargs())
        self.reset_infos = split_infos(infos, self.num_envs)
        self._returns[:] = 0.0
        self._lengths[:] = 0
        self._reset_seeds()
        self._reset_options()
        return np.asarray(obs).copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("SB3VecEnv.step_wait() called without step_async()")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated, infos = self.venv.step(actions)
        obs = np.array(obs, copy=True)
        terminated, truncated = np.asarray(terminated, bool), np.asarray(truncated, bool)
        dones = terminated | truncated
        per_env = split_infos(infos, self.num_envs)
        if dones.any():
            if self.mode == SAME_STEP:
                per_env = self._same_step(per_env, dones)
            else:
                per_env = self._reset_now(obs, per_env, dones)
        for i in range(self.num_envs):
            per_env[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        if self.monitor:
            self._record_episodes(np.asarray(rewards, dtype=float), dones, per_env)
        return obs, np.asarray(rewards, dtype=np.float32), dones, per_env

    def _record_episodes(self, rewards: np.ndarray, dones: np.ndarray, per_env: list[dict[str, Any]]) -> None:
        """``Monitor``'s ``info["episode"]`` for the finished sub-envs; their counters start again."""
        self._returns += rewards
        self._lengths += 1
        for i in np.flatnonzero(dones):
            if "episode" in per_env[i]:
                raise ValueError(
                    f"SB3VecEnv(monitor=True): sub-env {i}'s info already holds 'episode' (a Monitor or "
                    "RecordEpisodeStatistics on the env?); remove it or pass monitor=False"
                )
            per_env[i]["episode"] = {
                "r": round(float(self._returns[i]), 6),
                "l": int(self._lengths[i]),
                "t": round(time.time() - self.t_start, 6),
            }
        self._returns[dones] = 0.0
        self._lengths[dones] = 0

    def _same_step(self, per_env: list[dict[str, Any]], dones: np.ndarray) -> list[dict[str, Any]]:
        obs_key = "final_obs" if GYMNASIUM_1 else "final_observation"
        for i in np.flatnonzero(dones):
            top = per_env[i]
            final = dict(top.pop("final_info", {}))
            terminal = top.pop(obs_key)
            for key in (obs_key, "final_info"):
                top.pop(f"_{key}", None)
            self.reset_infos[i] = {k: v for k, v in top.items() if k in final}
            final.update({k: v for k, v in top.items() if k not in final})  # keys added outside the sub-envs
            final["terminal_observation"] = np.asarray(terminal)
            per_env[i] = final
        return per_env

    def _reset_now(
        self, obs: np.ndarray, per_env: list[dict[str, Any]], dones: np.ndarray
    ) -> list[dict[str, Any]]:
        reset_obs, reset_infos = self.venv.reset(options={"reset_mask": dones.copy()})
        split = split_infos(reset_infos, self.num_envs)
        for i in np.flatnonzero(dones):
            per_env[i]["terminal_observation"] = obs[i].copy()
            obs[i] = reset_obs[i]
            self.reset_infos[i] = split[i]
        return per_env

    def close(self) -> None:
        self.venv.close()

    # ------------------------------------------------------------------ attributes and methods
    def _targets(self, indices: VecEnvIndices) -> list[int]:
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        targets = self._targets(indices)
        if self._subenvs is not None:
            return [self._subenvs[i].get_wrapper_attr(attr_name) for i in targets]
        value = getattr(self.venv, attr_name)
        return [value for _ in targets]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        targets = self._targets(indices)
        if self._subenvs is not None:
            for i in targets:
                self._subenvs[i].set_wrapper_attr(attr_name, value)
            return
        if len(targets) != self.num_envs:
            raise ValueError(
                f"set_attr on a {type(self.venv.unwrapped).__name__} sets the batched env's attribute; "
                f"indices must be all sub-envs, got {targets}"
            )
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        targets = self._targets(indices)
        if self._subenvs is not None:
            return [
                self._subenvs[i].get_wrapper_attr(method_name)(*method_args, **method_kwargs) for i in targets
            ]
        if len(targets) != self.num_envs:
            raise ValueError(
                f"env_method on a {type(self.venv.unwrapped).__name__} calls the batched env once; indices "
                f"must be all sub-envs, got {targets}"
            )
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in targets]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        targets = self._targets(indices)
        if self._subenvs is None:
            return [False for _ in targets]
        from stable_baselines3.common.env_util import is_wrapped

        return [is_wrapped(self._subenvs[i], wrapper_class) for i in targets]

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render()
        if frames is None:
            return [None for _ in range(self.num_envs)]
        return list(_as_frames(frames))


def _as_frames(frames: Any) -> Iterable[np.ndarray]:
    array = np.asarray(frames) if not isinstance(frames, list | tuple) else None
    if array is not None and array.ndim == 4:  # a batched env's (N, H, W, 3)
        return list(array)
    return [np.asarray(f) for f in frames]
