"""The template of a natively batched env: :class:`BatchedSafeEnv`, numpy over the batch.

A ``gymnasium.vector.VectorEnv`` that holds the state of all ``N`` sub-envs in arrays and advances them
in one vectorised call per step, instead of ``N`` Python envs in a ``SyncVectorEnv``. It is the batched
twin of :class:`~safe_envs.core.env.SafeEnv` and keeps its contract sub-env by sub-env: a
``BatchedSafeEnv`` reset with ``seed=[s_0, …, s_{N-1}]`` gives, step by step, what ``N`` single envs reset
with those seeds give in a ``SyncVectorEnv`` (observations, rewards, terminations, truncations, the
``info`` arrays and their ``_key`` masks), up to rounding in the last bits where a vectorised numpy
function replaces a scalar one (``tests/safe_envs/test_vector_native.py`` checks 1e-12).

What the template owns, per step:

1. action validation for the whole batch (shape ``(N, m)``, real, finite; as
   :func:`~safe_envs.core.validation.clip_action` row by row): a sub-env's finite action outside the
   box is clipped to it and flagged in ``info["action_clipped"]`` — or, with the single env's
   ``strict_actions=True``, raises ``ValueError`` naming the sub-envs;
2. autoreset as Gymnasium 1.x's vector envs (``metadata["autoreset_mode"]``): ``NEXT_STEP`` (default) —
   a sub-env that finished in the last step is reset by this one, its action ignored, reward 0 and
   ``terminated = truncated = False``; ``SAME_STEP`` — a finished sub-env is reset in the step that
   ends it, its last observation and info in ``info["final_obs"]`` / ``info["final_info"]``;
   ``reset(options={"reset_mask": mask})`` resets only the masked sub-envs (any mode);
3. the hooks below on the index array ``idx`` of the sub-envs concerned, then the info contract of
   :class:`~safe_envs.core.env.SafeEnv` as arrays (``h``, ``cost``, ``violation``, ``success``,
   ``state_estimate``, ``nominal_action`` (with ``nominal_info``), ``action_clipped``, ``safety_params``,
   ``collision``, then the extra keys), each
   with its ``_key`` mask, in the dtype ``SyncVectorEnv`` gives the single env's values (a Python
   ``float`` becomes ``float64``, a ``bool`` ``bool``, an array keeps its dtype).

Random numbers: sub-env ``i`` draws from its own generator ``self.np_randoms[i]`` (seeded as
``gym.Env.reset(seed=...)`` seeds ``np_random``), in the same order as the single env, so the batched env
and the single envs meet the same noise. The order *across* sub-envs does not matter.

Hooks (``idx``: sorted int array of distinct sub-env indices, ``np.arange(N)`` when every sub-env is
concerned: :meth:`BatchedSafeEnv._rows` turns that case into a plain slice; arrays returned are stacked
over ``idx``):
``_reset_state(idx, options)``, ``_apply_action(idx, a)``, ``_true_state(idx)``, ``_true_params(idx)``,
``_estimate(idx)``, ``_shield_params(idx, estimate)``, ``_collision(idx)``,
``_extra_info(idx, estimate, h)``, ``_is_terminated(idx, info)``, ``_step_limits(idx)``,
``_is_success(idx, info, terminated,
truncated)``, ``_reward(idx, a, info)``, ``_observation(idx, estimate)``, ``nominal_policy(idx,
estimate)``. ``info`` given to the hooks holds the arrays of ``idx`` only.

Fast path: when every sub-env steps (no sub-env restarts in this step), the template skips the
scatter of the info arrays (each is the hook's ``(N, …)`` array itself, each mask a fresh all-``True``
array, the layout and dtypes the scatter gives), and an env may implement the optional public hook
:meth:`~BatchedSafeEnv.fused_step`: one call that advances every sub-env and returns the barriers and
the rewards (:class:`FusedStep`; e.g. a compiled kernel, :mod:`safe_envs.acc.fused`). It replaces
``_apply_action``, ``_barriers`` and ``_reward`` of that step and must equal them (its ``_reward`` may
then not depend on ``info``); random draws stay in the NumPy hooks (``_estimate`` etc.), made before or
after it as in the hooks' path. Hooks hand out new arrays (as fancy indexing with ``idx`` makes them):
the fast path puts them in ``info`` without copying.

Register with Gymnasium's ``vector_entry_point`` (``gym.make_vec(id, num_envs=N,
vectorization_mode="vector_entry_point")``; docs/howto/add_env.md). Needs gymnasium >= 1.0.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, TypeVar, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector.utils import batch_space

from safe_envs.core.env import VIOLATION_TOL, SafeEnv, render_fps, time_limit, true_barriers
from safe_envs.core.validation import action_tolerance, check_bool, check_options, check_positive_int
from safe_envs.typing import ArrayLike
from shields import SafetyModel
from shields import info_keys as K

__all__ = ["BatchedSafeEnv", "FusedStep", "batched_barriers"]

T = TypeVar("T")
E = TypeVar("E", bound=SafeEnv)

Info = dict[str, np.ndarray]


class FusedStep(NamedTuple):
    """What :meth:`BatchedSafeEnv.fused_step` returns after advancing every sub-env by one period."""

    h: np.ndarray
    """The reported barriers on the true state after the step, ``(N, n_barriers)`` float64 (what
    :meth:`BatchedSafeEnv._barriers` gives for all sub-envs)."""
    reward: np.ndarray
    """The rewards ``(N,)`` float64 (what :meth:`BatchedSafeEnv._reward` gives for all sub-envs)."""


def _all_finite(a: np.ndarray) -> bool:
    """Whether every entry of the float array ``a`` is finite: one sum (NaN and ±inf propagate), the
    element-wise test only when the sum is not finite (an overflow)."""
    with np.errstate(over="ignore", invalid="ignore"):
        if math.isfinite(float(np.sum(a))):
            return True
    return bool(np.isfinite(a).all())


def _rows_at_least(h: np.ndarray, bound: float) -> np.ndarray:
    """``(N,)`` mask of the rows of ``h (N, k)`` whose every entry is ``≥ bound`` (NaN fails): a loop
    over the few columns, cheaper than NumPy's reduction along a short last axis."""
    if h.shape[1] > 16:
        return np.all(h >= bound, axis=1)
    ok = h[:, 0] >= bound if h.shape[1] else np.ones(h.shape[0], dtype=bool)
    for j in range(1, h.shape[1]):
        ok &= h[:, j] >= bound
    return ok


def batched_barriers(model: SafetyModel, X: np.ndarray, P: np.ndarray | None) -> np.ndarray:
    """``h_i(x, p)`` at ``N`` states, shape ``(N, n_barriers)``: one native call
    (:meth:`shields.SafetyModel.barrier_values_batch`, the barriers without their rows); rows with a non-finite state or parameter give NaN
    through :func:`~safe_envs.core.env.true_barriers`, as the single env (a violation, never hidden)."""
    if _all_finite(X) and (P is None or _all_finite(P)):  # the common case: one call, no row gathers
        return model.barrier_values_batch(X, P)
    finite = np.all(np.isfinite(X), axis=1)
    if P is not None:
        finite &= np.all(np.isfinite(P), axis=1)
    h = np.empty((X.shape[0], model.n_barriers))
    if finite.any():
        rows = np.flatnonzero(finite)
        h[rows] = model.barrier_values_batch(X[rows], None if P is None else P[rows])
    for i in np.flatnonzero(~finite):
        h[i] = true_barriers(model, X[i], None if P is None else P[i])
    return h


class BatchedSafeEnv(gym.vector.VectorEnv):
    """Template batched env; subclasses fill the hooks (module docstring).

    A subclass's ``__init__`` calls :meth:`_setup` with the batch size, the single spaces, the safety
    model, the time base and the autoreset mode.
    """

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": None}
    has_bodies: bool = False
    """Whether ``info`` carries ``collision`` (from :meth:`_collision`)."""
    fast_path: bool = True
    """Whether a step in which every sub-env steps takes the fast path (module docstring; the same
    results); ``False`` runs the hooks and the scatter for every step (the reference of the tests)."""

    single_action_space: spaces.Box
    single_observation_space: spaces.Box
    safety_model: SafetyModel
    single: Any
    """The single env whose settings and hooks the batch uses (:meth:`_setup_from`)."""

    @property
    def backup_policy(self) -> Any:
        """The single env's backup policy (:attr:`safe_envs.core.SafeEnv.backup_policy`), per sub-env."""
        return getattr(getattr(self, "single", None), "backup_policy", None)

    # ------------------------------------------------------------------ set-up
    def _single_env(self, env_cls: type[T], kwargs: dict[str, Any]) -> T:
        """One ``env_cls(**kwargs)``: it checks every argument, and its settings are the batch's (a
        batched env does not render: ``render_mode`` must be ``None``)."""
        if kwargs.get("render_mode") is not None:
            raise ValueError(
                f"{type(self).__name__} does not render, got render_mode={kwargs['render_mode']!r}"
            )
        return env_cls(**kwargs)

    def _setup_from(self, env_cls: type[E], kwargs: dict[str, Any], num_envs: int, autoreset_mode: Any) -> E:
        """Build the single env (:meth:`_single_env`; exactly ``env_cls``, whose physics the subclass
        batches), keep it as ``self.single`` and :meth:`_setup` the batch from its spaces, safety model
        and time base (``duration_s``, ``dt``)."""
        one = self._single_env(env_cls, kwargs)
        if type(one) is not env_cls:  # pragma: no cover - a factory returning a subclass
            raise TypeError(
                f"{type(self).__name__} batches {env_cls.__name__} itself, got {type(one).__name__}"
            )
        self.single = one
        self._setup(
            num_envs,
            one.observation_space,
            one.action_space,
            one.safety_model,
            one.duration_s,
            one.dt,
            autoreset_mode,
            strict_actions=one.strict_actions,
            nominal_info=one.nominal_info,
        )
        return one

    def _setup(
        self,
        num_envs: int,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        safety_model: SafetyModel,
        duration_s: float,
        dt: float,
        autoreset_mode: Any,
        *,
        strict_actions: bool = False,
        nominal_info: bool = True,
    ) -> None:
        if not hasattr(gym.vector, "AutoresetMode"):  # pragma: no cover - gymnasium 0.29
            raise TypeError(f"{type(self).__name__} needs gymnasium >= 1.0 (gymnasium.vector.AutoresetMode)")
        check_positive_int("num_envs", num_envs)
        modes = (gym.vector.AutoresetMode.NEXT_STEP, gym.vector.AutoresetMode.SAME_STEP)
        try:
            mode = gym.vector.AutoresetMode(autoreset_mode)
        except ValueError:
            mode = None
        if mode not in modes:
            raise ValueError(
                f"autoreset_mode must be one of {[m.value for m in modes]}, got {autoreset_mode!r}"
            )
        self.num_envs = int(num_envs)
        self.single_observation_space = observation_space
        self.single_action_space = action_space
        self.observation_space = batch_space(observation_space, self.num_envs)
        self.action_space = batch_space(action_space, self.num_envs)
        self.safety_model = safety_model
        #: as the single env's ``strict_actions``: out-of-box actions raise instead of being clipped
        self.strict_actions = check_bool("strict_actions", strict_actions)
        #: as the single env's ``nominal_info``: ``False`` leaves ``nominal_action`` out of the infos
        self.nominal_info = check_bool("nominal_info", nominal_info)
        self.dt, self.duration_s, self.max_steps = time_limit(duration_s, dt)
        self.metadata = {**self.metadata, "autoreset_mode": mode, "render_fps": render_fps(self.dt)}
        self.autoreset_mode = mode
        self.render_mode = None
        self.np_randoms: list[np.random.Generator | None] = [None] * self.num_envs
        self._t = np.zeros(self.num_envs, dtype=np.int64)
        self._step_index = np.zeros(self.num_envs, dtype=np.int64)
        self._estimate_all: np.ndarray | None = None  # every sub-env's latest estimate
        self._violated = np.zeros(self.num_envs, dtype=bool)
        self._started = np.zeros(self.num_envs, dtype=bool)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._obs = np.zeros((self.num_envs, *observation_space.shape), dtype=np.float32)
        self._closed = False

    @property
    def step_index(self) -> np.ndarray:
        """Per sub-env, how many times its state was changed by a reset (autoresets included) or a step
        since construction, ``(N,)`` int64 (a copy; never decreases): what the single env's
        :attr:`~safe_envs.core.env.SafeEnv.step_index` counts, sub-env by sub-env. A vector shield
        refuses to filter the sub-envs whose counter moved behind it (:mod:`shields.stale`)."""
        return self._step_index.copy()

    def _rows(self, idx: np.ndarray) -> np.ndarray | slice:
        """What the hooks index the batch's arrays with for ``idx`` (sorted, distinct: as the template
        passes it): ``slice(None)`` when ``idx`` is every sub-env (a view, no gather: ~4x cheaper than
        ``x[idx]``; copy what goes into ``info``), else ``idx`` itself (fancy indexing: a copy)."""
        return slice(None) if len(idx) == self.num_envs else idx

    def rng(self, i: int) -> np.random.Generator:
        """Sub-env ``i``'s generator (its ``np_random``), seeded from entropy if it never was."""
        gen = self.np_randoms[i]
        if gen is None:
            gen, _ = seeding.np_random()
            self.np_randoms[i] = gen
        return gen

    # ------------------------------------------------------------------ hooks
    def _reset_state(self, idx: np.ndarray, options: dict[str, Any]) -> None:
        """Sample the start states of ``idx`` (each from :meth:`rng`); reject unknown ``options``."""
        if options:
            raise ValueError(f"{type(self).__name__}.reset takes no options, got {sorted(options)}")

    def _apply_action(self, idx: np.ndarray, actions: np.ndarray) -> None:
        """Advance sub-envs ``idx`` by one control period (``actions``: validated, ``(len(idx), m)``)."""
        raise NotImplementedError

    def fused_step(self, actions: np.ndarray) -> FusedStep | None:
        """Optional: advance *every* sub-env by one period under the validated actions ``(N, m)`` and
        return the barriers and rewards after it (:class:`FusedStep`), equal to ``_apply_action``,
        ``_barriers`` and ``_reward`` on all sub-envs; or ``None`` (the default) to run those hooks.
        Called only when no sub-env restarts in the step (module docstring)."""
        return None

    def _true_state(self, idx: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _true_params(self, idx: np.ndarray) -> np.ndarray | None:
        return None

    def _estimate(self, idx: np.ndarray) -> np.ndarray:
        return self._true_state(idx).copy()

    def _shield_params(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray | None:
        return self._true_params(idx)

    def _barriers(self, idx: np.ndarray) -> np.ndarray:
        return batched_barriers(self.safety_model, self._true_state(idx), self._true_params(idx))

    def _collision(self, idx: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _extra_info(self, idx: np.ndarray, estimate: np.ndarray, h: np.ndarray) -> Info:
        return {}

    def _is_terminated(self, idx: np.ndarray, info: Info) -> np.ndarray:
        return np.zeros(len(idx), dtype=bool)

    def _step_limits(self, idx: np.ndarray) -> int | np.ndarray:
        """The step counts at which sub-envs ``idx`` truncate: ``max_steps`` (one time limit,
        :func:`~safe_envs.core.env.time_limit`), or an array where sub-envs have their own limits."""
        return self.max_steps

    def _is_success(
        self, idx: np.ndarray, info: Info, terminated: np.ndarray, truncated: np.ndarray
    ) -> np.ndarray:
        return truncated & ~(self._violated if len(idx) == self.num_envs else self._violated[idx])

    def _reward(self, idx: np.ndarray, actions: np.ndarray, info: Info) -> np.ndarray:
        raise NotImplementedError

    def _observation(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def nominal_policy(self, idx: np.ndarray, estimate: np.ndarray) -> np.ndarray:
        """The nominal actions of sub-envs ``idx`` at ``estimate`` ``(len(idx), n)``, action units.

        Must not change the batch's state (as :meth:`safe_envs.core.SafeEnv.nominal_policy`)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ bookkeeping
    def _nominal_info(self, idx: np.ndarray, estimate: np.ndarray) -> dict[str, Any]:
        """The info keys of the nominal controller for ``idx`` (``nominal_action``), when ``nominal_info``."""
        return {K.NOMINAL_ACTION: self.nominal_policy(idx, estimate)}

    def nominal_actions(self) -> np.ndarray:
        """The nominal actions of every sub-env at its current estimate ``(num_envs, m)``, computed now
        (what ``infos["nominal_action"]`` holds with ``nominal_info=True``)."""
        estimate = self._estimate_all
        if estimate is None:
            raise gym.error.ResetNeeded(f"{type(self).__name__}.nominal_actions() needs reset() first")
        return self.nominal_policy(np.arange(self.num_envs), estimate)

    def _check_actions(self, actions: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(a, clipped)``: the ``(N, m)`` float64 actions clipped to the box and, per sub-env, whether its
        action lay outside it beyond the rounding tolerance (:func:`~safe_envs.core.validation.clip_action`
        row by row; with ``strict_actions`` such a row raises)."""
        raw = np.asarray(actions)
        if raw.dtype.kind not in "iuf":
            raise TypeError(f"actions must be a real numeric array, got dtype {raw.dtype}")
        a = raw.astype(np.float64, copy=False)
        space = self.single_action_space
        if a.shape != (self.num_envs, *space.shape):
            raise ValueError(f"actions must have shape {(self.num_envs, *space.shape)}, got {a.shape}")
        if not _all_finite(a):
            raise ValueError(f"actions must be finite, got {a!r}")
        tol = action_tolerance(space)
        out = (a < space.low - tol) | (a > space.high + tol)
        if out.ndim == 2 and out.shape[1] <= 16:  # a loop over the few columns: no short-axis reduction
            bad = out[:, 0].copy()
            for j in range(1, out.shape[1]):
                bad |= out[:, j]
        else:
            bad = np.any(out, axis=tuple(range(1, a.ndim)))
        if self.strict_actions and bad.any():
            raise ValueError(
                f"actions of sub-envs {np.flatnonzero(bad).tolist()} are outside the action space "
                f"[{space.low.tolist()}, {space.high.tolist()}] and strict_actions=True; clip them, shield "
                f"them, or leave strict_actions=False to have the env clip them"
            )
        clipped = np.maximum(a, space.low)  # np.clip's values on finite actions, without its overhead
        np.minimum(clipped, space.high, out=clipped)
        return clipped, bad

    def _observe(
        self, idx: np.ndarray, clipped: np.ndarray | None = None, h: np.ndarray | None = None
    ) -> tuple[np.ndarray, Info, np.ndarray]:
        """Estimate, barriers, info and observation of ``idx`` after their state changed (``clipped``:
        ``info["action_clipped"]`` of ``idx``, all ``False`` when ``None``: a reset; ``h``: the barriers
        when :meth:`fused_step` computed them)."""
        estimate = self._estimate(idx)
        h = self._barriers(idx) if h is None else h
        violation = ~_rows_at_least(h, -VIOLATION_TOL)
        every = len(idx) == self.num_envs  # idx is sorted and unique: all sub-envs, no gathers needed
        if every:
            self._violated |= violation
        else:
            self._violated[idx] |= violation
        info: Info = {
            K.H: np.array(h, dtype=np.float64),
            K.COST: violation.astype(np.float64),
            K.VIOLATION: violation,
            K.SUCCESS: np.zeros(len(idx), dtype=bool),
            K.STATE_ESTIMATE: estimate,
        }
        if self.nominal_info:
            info.update(self._nominal_info(idx, estimate))
        if self._estimate_all is None or self._estimate_all.shape[1:] != estimate.shape[1:]:
            self._estimate_all = np.full((self.num_envs, *estimate.shape[1:]), np.nan)
        if every:  # for nominal_actions(), the controller on demand
            self._estimate_all[...] = estimate
        else:
            self._estimate_all[idx] = estimate
        info[K.ACTION_CLIPPED] = np.zeros(len(idx), dtype=bool) if clipped is None else clipped
        if self.safety_model.param_dim:
            params = self._shield_params(idx, estimate)
            if params is None:
                raise TypeError(
                    f"{type(self).__name__}._shield_params returned None for a model with parameters"
                )
            info[K.SAFETY_PARAMS] = params
        if self.has_bodies:
            info[K.COLLISION] = np.asarray(self._collision(idx), dtype=bool)
        info.update(self._extra_info(idx, estimate, h))
        space = self.single_observation_space
        low, high = self._observation_box() if every else (space.low, space.high)
        obs = np.maximum(np.asarray(self._observation(idx, estimate), np.float32), low)  # a new array
        np.minimum(obs, high, out=obs)  # np.clip's values (NaN stays NaN), without its overhead
        return obs, info, violation

    def _observation_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The observation box's bounds repeated for every sub-env, ``(N, *shape)`` C-ordered (built once):
        NumPy broadcasts a ``(d,)`` bound over ``(N, d)`` one short row at a time, ~5x slower."""
        box = getattr(self, "_obs_box", None)
        if box is None:
            space = self.single_observation_space
            shape = (self.num_envs, *space.shape)
            box = (np.ascontiguousarray(np.broadcast_to(space.low, shape)),
                   np.ascontiguousarray(np.broadcast_to(space.high, shape)))  # fmt: skip
            self._obs_box = box
        return box

    def _begin(self, idx: np.ndarray, options: dict[str, Any]) -> tuple[np.ndarray, Info]:
        self._step_index[idx] += 1
        self._t[idx] = 0
        self._violated[idx] = False
        self._reset_state(idx, dict(options))
        obs, info, _ = self._observe(idx)
        self._started[idx] = True
        self._autoreset[idx] = False
        return obs, info

    def _scatter(
        self, parts: list[tuple[np.ndarray, Info]], infos: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """Batch the per-subset infos into arrays of length ``N`` with ``_key`` masks (SyncVectorEnv's layout)."""
        out: dict[str, Any] = {} if infos is None else infos
        for idx, info in parts:
            for key, value in info.items():
                if key not in out:
                    shape = (self.num_envs, *value.shape[1:])
                    # SyncVectorEnv's fill: None in an object array (e.g. strings), zeros otherwise
                    out[key] = (
                        np.full(shape, None, dtype=object)
                        if value.dtype == object
                        else np.zeros(shape, dtype=value.dtype)
                    )
                    out[f"_{key}"] = np.zeros(self.num_envs, dtype=bool)
                out[key][idx] = value
                out[f"_{key}"][idx] = True
        return out

    # ------------------------------------------------------------------ VectorEnv API
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        options = check_options(type(self).__name__, options)
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (self.num_envs,)):
            raise ValueError(
                f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), got {mask!r}"
            )
        if not mask.any():
            raise ValueError(f"options['reset_mask'] must select at least one sub-env, got {mask!r}")
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(cast(list, seed))
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be None, an int or {self.num_envs} seeds, got {seed!r}")
        for i in np.flatnonzero(mask):
            if seeds[i] is not None:
                self.np_randoms[i], _ = seeding.np_random(seeds[i])
        self._closed = self.closed = False
        idx = np.flatnonzero(mask)
        obs, info = self._begin(idx, options)
        self._obs[idx] = obs
        return self._obs.copy(), self._scatter([(idx, info)])

    def step(
        self, actions: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._closed:
            raise gym.error.ClosedEnvironmentError(f"{type(self).__name__} was closed; make a new env")
        if not self._started.all():
            raise gym.error.ResetNeeded(f"{type(self).__name__}: call reset() before step()")
        a, clipped = self._check_actions(actions)
        n = self.num_envs
        if self.fast_path and not self._autoreset.any():  # every sub-env steps: the fast path (module doc)
            rewards, terminated, truncated, infos, obs = self._step_all(a, clipped)
            return self._finish(rewards, terminated, truncated, infos, obs)
        rewards = np.zeros(n, dtype=np.float64)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        restart = np.flatnonzero(self._autoreset)
        live = np.flatnonzero(~self._autoreset)
        parts = []
        if len(restart):
            obs_r, info_r = self._begin(restart, {})
            self._obs[restart] = obs_r
            parts.append((restart, info_r))
        if len(live):
            self._step_index[live] += 1
            self._apply_action(live, a[live])
            self._t[live] += 1
            obs_l, info_l, _ = self._observe(live, clipped[live])
            term = np.asarray(self._is_terminated(live, info_l), dtype=bool)
            trunc = (self._t[live] >= self._step_limits(live)) & ~term
            info_l[K.SUCCESS] = np.asarray(self._is_success(live, info_l, term, trunc), dtype=bool)
            rewards[live] = self._reward(live, a[live], info_l)
            terminated[live], truncated[live] = term, trunc
            self._obs[live] = obs_l
            parts.append((live, info_l))
        return self._finish(rewards, terminated, truncated, self._scatter(parts))

    def _step_all(
        self, a: np.ndarray, clipped: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Info, np.ndarray]:
        """One step of every sub-env (none restarts): :meth:`fused_step` or the hooks, the info arrays
        as they come (no scatter), each mask a fresh all-``True`` array; last, the observations (a new
        array, equal to the batch's own ``_obs``)."""
        n = self.num_envs
        idx = np.arange(n)
        self._step_index += 1
        fused = self.fused_step(a)
        if fused is None:
            self._apply_action(idx, a)
        self._t += 1
        obs, info, _ = self._observe(idx, clipped, None if fused is None else fused.h)
        term = np.array(self._is_terminated(idx, info), dtype=bool)  # a copy: never an info array
        trunc = (self._t >= self._step_limits(idx)) & ~term
        info["success"] = np.asarray(self._is_success(idx, info, term, trunc), dtype=bool)
        if fused is None:
            rewards = np.asarray(self._reward(idx, a, info), dtype=np.float64)
        else:
            rewards = np.asarray(fused.reward, dtype=np.float64)
        self._obs[:] = obs
        infos: dict[str, Any] = {}
        masks = np.ones((len(info), n), dtype=bool)  # one block; each mask a row of it (own memory)
        for j, (key, value) in enumerate(info.items()):
            infos[key] = value
            infos[f"_{key}"] = masks[j]
        return rewards, term, trunc, infos, obs

    def _finish(
        self,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        infos: dict[str, Any],
        obs: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Autoreset bookkeeping after a step (``SAME_STEP``: reset the finished sub-envs now); ``obs``: a
        new array equal to ``_obs`` (the fast path's observations), returned instead of a copy of
        ``_obs`` when no sub-env is reset here."""
        n = self.num_envs
        ended_now = terminated | truncated
        done = np.flatnonzero(ended_now)
        if self.autoreset_mode == gym.vector.AutoresetMode.SAME_STEP and len(done):
            ended = np.zeros(n, dtype=bool)
            ended[done] = True
            final_info: dict[str, Any] = {}
            for key, value in infos.items():  # as SyncVectorEnv: entries (and masks) of the ended only
                final_info[key] = (
                    np.full(value.shape, None, dtype=object)
                    if value.dtype == object
                    else np.zeros_like(value)
                )
                final_info[key][done] = value[done]
            final_obs = np.full(n, None, dtype=object)
            for i in done:
                final_obs[i] = self._obs[i].copy()
            obs_d, info_d = self._begin(done, {})
            self._obs[done] = obs_d
            final = {
                "final_obs": final_obs,
                "_final_obs": ended,
                "final_info": final_info,
                "_final_info": ended.copy(),
            }
            merged = self._scatter([(done, info_d)], {k: v.copy() for k, v in infos.items()})
            infos = {**final, **merged} if ended[0] else {**merged, **final}  # SyncVectorEnv's key order
            return self._obs.copy(), rewards, terminated, truncated, infos
        self._autoreset = ended_now
        return (self._obs.copy() if obs is None else obs), rewards, terminated, truncated, infos

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """The batched env's attribute ``name`` once per sub-env (``SyncVectorEnv.get_attr``'s shape: the
        sub-envs share their settings, e.g. ``safety_model``)."""
        value = getattr(self, name)
        return tuple(value for _ in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        """Called once by ``VectorEnv.close()``; a later :meth:`reset` starts the batch again."""
        self._closed = True
