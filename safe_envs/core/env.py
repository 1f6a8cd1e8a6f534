"""The template every safe_envs environment fills: ``reset``/``step`` are written once, here.

An environment is its physics plus a few hooks (in the manner of HighwayEnv's ``AbstractEnv``). The
template owns the bookkeeping every env shares, in this order per step:

1. action validation (:func:`~safe_envs.core.validation.clip_action`; real numbers, shape, finite —
   these always raise); a finite action outside the box is clipped to it and flagged in
   ``info["action_clipped"]``, as Gymnasium's continuous envs clip, unless ``strict_actions=True``
   (:meth:`SafeEnv._set_strict_actions`), which raises ``ValueError`` instead;
2. ``_apply_action(a)`` — the subclass advances its plant by one control period ``dt``;
3. the step counter, then ``_estimate()`` — the state estimate the shield will read (noise, jumps, …);
4. ``_barriers()`` — the barrier values on the **true** state, and the violation flag with the one
   tolerance :data:`VIOLATION_TOL` (a NaN barrier value is a violation, never hidden);
5. the info contract: ``h``, ``cost``, ``violation``, ``success``, ``state_estimate``,
   ``nominal_action`` (computed before the extra keys; only with ``nominal_info=True``, the default —
   :meth:`SafeEnv._set_nominal_info`), ``action_clipped``, ``safety_params`` (when the safety model has
   parameters), ``collision`` (when the env has bodies), then ``_extra_info(estimate, h)``;
6. ``_is_terminated(info)``; truncation after ``max_steps`` control periods — the **one** source of the
   time limit (``duration_s / dt``; register envs without ``max_episode_steps``);
7. ``_is_success(info, terminated, truncated)`` and ``_reward(action, info)``;
8. the observation ``_observation(estimate)``, cast to float32 and clipped to the observation space.

``reset`` checks that ``options`` is a dict or ``None`` (``TypeError`` otherwise), calls
``_reset_state(options)`` (sample the start, reject unknown options) and then steps 3–5 and 8. Every
``reset`` and every accepted ``step`` adds one to :attr:`SafeEnv.step_index`, the counter a shield
checks to notice that the env moved without it (:mod:`shields.stale`). The time limit is 1 to
:data:`MAX_EPISODE_STEPS` control periods (:func:`time_limit`). Stepping before ``reset``, after the episode ended or after ``close`` raises Gymnasium's
``ResetNeeded`` / ``ClosedEnvironmentError``.

Random numbers must be drawn from ``self.np_random`` only, in the hooks above (dynamics, then estimate),
so that equal seeds give equal trajectories.

Rendering follows Gymnasium's conventions: an env that draws frames lists ``"rgb_array"`` and
``"human"`` in ``metadata["render_modes"]`` and implements ``_render_frame()`` (an ``(H, W, 3)``
``uint8`` array of a fixed, documented size, drawn from the state without touching ``np_random``);
:meth:`SafeEnv.render` is written once here. ``metadata["render_fps"]`` is ``1 / dt`` (real time).
In ``"human"`` mode ``reset`` and ``step`` show the frame in a window (:class:`~safe_envs.core.render.HumanViewer`).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safe_envs.core.validation import ActionCheck, check_bool, check_options, check_positive
from safe_envs.typing import ArrayLike
from shields import SafetyModel
from shields import info_keys as K

__all__ = ["MAX_EPISODE_STEPS", "RENDER_MODES", "VIOLATION_TOL", "SafeEnv", "is_violation", "true_barriers"]

RENDER_MODES = ["human", "rgb_array"]
"""The render modes of an env that implements ``_render_frame`` (``metadata["render_modes"]``)."""


VIOLATION_TOL = 1e-9
"""A barrier counts as violated when ``h < −VIOLATION_TOL`` (barrier units): a state held on the boundary
by the shield (``h → 0``) ends a few ulps below zero from rounding alone, which is not a violation."""


MAX_EPISODE_STEPS = 10_000_000
"""The most control periods one episode may have (``round(duration_s / dt)``): an env may keep a few
floats per period of an episode (a seeded lead profile: 8 bytes each, 80 MB at this limit), so longer
episodes are refused at construction instead of failing on memory at ``reset``."""


def time_limit(duration_s: float, dt: float) -> tuple[float, float, int]:
    """``(dt, duration_s, max_steps)``: the checked control period and episode length (s) and the number
    of periods, the one time limit of the single and the batched envs.

    Raises:
        TypeError: ``dt`` or ``duration_s`` is not a real number.
        ValueError: either is not finite and positive, or ``round(duration_s / dt)`` is below 1 (an
            episode shorter than half a period) or above :data:`MAX_EPISODE_STEPS`.
    """
    dt = check_positive("dt", dt)
    duration_s = check_positive("duration_s", duration_s)
    steps = duration_s / dt
    if not steps >= 0.5:
        raise ValueError(
            f"duration_s must be at least half a control period (dt/2 = {dt / 2!r} s) so that an episode "
            f"has one step, got duration_s={duration_s!r} with dt={dt!r}"
        )
    if steps > MAX_EPISODE_STEPS + 0.5:
        raise ValueError(
            f"duration_s / dt must be at most {MAX_EPISODE_STEPS:,} control periods (memory per episode is "
            f"bounded), got duration_s={duration_s!r} with dt={dt!r} ({steps:.3g} periods); the longest "
            f"episode at this dt is duration_s={MAX_EPISODE_STEPS * dt!r} s"
        )
    return dt, duration_s, round(steps)


def render_fps(dt: float) -> float:
    """``1 / dt`` (an int when it is one, within 1e-9): frames play in real time."""
    fps = 1.0 / dt
    return round(fps) if abs(fps - round(fps)) < 1e-9 else fps


def is_violation(h: np.ndarray) -> bool:
    """``True`` when any barrier value is below ``−VIOLATION_TOL`` or is not a number."""
    if h.ndim == 1 and h.size <= 16:  # a few barriers: Python floats, ~10x cheaper than np.all
        for v in h.tolist():
            if not v >= -VIOLATION_TOL:
                return True
        return False
    return not bool(np.all(h >= -VIOLATION_TOL))


def true_barriers(model: SafetyModel, x: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
    """``h_i(x, p)`` of every barrier (new array); a non-finite state gives NaN values (counted as a
    violation by :func:`is_violation`) instead of raising, so a diverged plant is reported, not hidden."""
    return model.evaluate_rows(x, p)[0].copy()


class SafeEnv(gym.Env[np.ndarray, np.ndarray]):
    """Template environment with a safety model; subclasses fill the hooks (module docstring).

    Attributes set by a subclass's ``__init__``: ``safety_model`` (a :class:`shields.SafetyModel` whose
    inputs are the env's actions), ``action_space`` and ``observation_space`` (``Box``), and the time
    base through :meth:`_set_time_limit` (``dt``, ``max_steps``), and the action handling through
    :meth:`_set_strict_actions` (``strict_actions``, default ``False``: out-of-box actions are clipped),
    and whether ``info`` carries the nominal action through :meth:`_set_nominal_info` (``nominal_info``,
    default ``True``).
    """

    metadata: dict[str, Any] = {"render_modes": [], "render_fps": None}
    has_bodies: ClassVar[bool] = False
    """Whether ``info`` carries ``collision`` (from :meth:`_collision`)."""

    action_space: spaces.Box
    observation_space: spaces.Box
    safety_model: SafetyModel
    dt: float
    max_steps: int
    _t: int = 0
    _step_index: int = 0
    _violated: bool = False
    _episode_over: bool = True
    _closed: bool = False
    _viewer: Any = None
    _estimate_now: np.ndarray
    _action_check: ActionCheck | None = None
    backup_policy: Any = None
    """What a shield applies while the state estimate is invalid (``on_invalid_state="fallback"``): a
    backup policy ``(x, p, u_last, k) -> action`` of :mod:`safe_envs.core.backup`, set by each env
    (found by :func:`shields.core.get_backup_policy`); ``None``: none declared."""
    strict_actions: bool = False
    """``True``: a finite action outside the action space raises ``ValueError``; ``False``: it is clipped to
    the box and ``info["action_clipped"]`` is ``True`` for that step."""
    nominal_info: bool = True
    """``True``: every ``info`` carries ``nominal_action`` (the nominal controller runs on every reset and
    step); ``False``: it does not — the controller runs only when :meth:`nominal_action` is called, so an
    agent that never reads it (an RL policy) does not pay for it (the tractor-trailer's LTV-MPC is most of
    its step time)."""

    @property
    def step_index(self) -> int:
        """How many times the state was changed by :meth:`reset` or :meth:`step` since construction
        (read-only; never decreases). A shield records it with each info it forwards and refuses to
        filter when it has moved since (the env was stepped behind it; :mod:`shields.stale`)."""
        return self._step_index

    # ------------------------------------------------------------------ set-up helpers
    def _set_time_limit(self, duration_s: float, dt: float) -> None:
        """Control period ``dt`` (s) and episode length ``duration_s`` (s) → ``max_steps`` periods."""
        self.dt, self.duration_s, self.max_steps = time_limit(duration_s, dt)
        self._set_render_fps(self.dt)

    def _set_strict_actions(self, strict_actions: bool) -> None:
        """The constructor's ``strict_actions`` (a bool): refuse out-of-box actions instead of clipping."""
        self.strict_actions = check_bool("strict_actions", strict_actions)

    def _set_nominal_info(self, nominal_info: bool) -> None:
        """The constructor's ``nominal_info`` (a bool): whether ``info`` carries ``nominal_action``."""
        self.nominal_info = check_bool("nominal_info", nominal_info)

    def _set_render_fps(self, dt: float) -> None:
        """``metadata["render_fps"] = 1 / dt`` (an int when it is one), so videos play in real time."""
        self.metadata = {**self.metadata, "render_fps": render_fps(dt)}

    def _check_render_mode(self, render_mode: str | None) -> None:
        modes = self.metadata.get("render_modes", [])
        if render_mode is not None and render_mode not in modes:
            raise ValueError(
                f"{type(self).__name__} supports render modes {modes}, got render_mode={render_mode!r}"
            )
        self.render_mode = render_mode

    # ------------------------------------------------------------------ hooks
    def _reset_state(self, options: dict[str, Any]) -> None:
        """Sample the start state from ``self.np_random``; reject unknown ``options``."""
        if options:
            raise ValueError(f"{type(self).__name__}.reset takes no options, got {sorted(options)}")

    def _apply_action(self, action: np.ndarray) -> None:
        """Advance the plant by one control period under ``action`` (validated, action units)."""
        raise NotImplementedError

    def _true_state(self) -> np.ndarray:
        """The true state in the safety model's coordinates."""
        raise NotImplementedError

    def _true_params(self) -> np.ndarray | None:
        """The true safety parameters (``None`` when the safety model has none)."""
        return None

    def _estimate(self) -> np.ndarray:
        """The state estimate the shield reads (default: the true state, exactly)."""
        return self._true_state().copy()

    def _shield_params(self, estimate: np.ndarray) -> np.ndarray | None:
        """``info["safety_params"]``, what the shield is told (default: the true parameters)."""
        return self._true_params()

    def _barriers(self) -> np.ndarray:
        """Barrier values on the true state (default: the safety model's barriers)."""
        return true_barriers(self.safety_model, self._true_state(), self._true_params())

    def _collision(self) -> bool:
        """Whether a body is in collision now (only called when ``has_bodies``)."""
        raise NotImplementedError

    def _extra_info(self, estimate: np.ndarray, h: np.ndarray) -> dict[str, Any]:
        """Env-specific info keys, added after the contract keys."""
        return {}

    def _is_terminated(self, info: dict[str, Any]) -> bool:
        """Whether the episode ends now (default: never)."""
        return False

    def _is_success(self, info: dict[str, Any], terminated: bool, truncated: bool) -> bool:
        """Default: the episode ran its full duration without any violation."""
        return truncated and not self._violated

    def _reward(self, action: np.ndarray, info: dict[str, Any]) -> float:
        """Reward of the step just taken."""
        raise NotImplementedError

    def _observation(self, estimate: np.ndarray) -> np.ndarray:
        """Observation from the estimate (the template casts to float32 and clips to the space)."""
        raise NotImplementedError

    def nominal_policy(self, estimate: np.ndarray) -> np.ndarray:
        """The env's nominal (performance, not safety-aware) action at ``estimate``, in action units.

        Must not change the env's state (it may run at any time: every step with ``nominal_info=True``,
        or only when :meth:`nominal_action` is called)."""
        raise NotImplementedError

    def _nominal_info(self, estimate: np.ndarray) -> dict[str, Any]:
        """The info keys of the nominal controller (``nominal_action``; an env may add its solver's
        status); called once per reset/step when ``nominal_info`` is ``True``."""
        return {K.NOMINAL_ACTION: self.nominal_policy(estimate)}

    def nominal_action(self) -> np.ndarray:
        """The nominal action at the current state estimate, computed now (what ``info["nominal_action"]``
        holds with ``nominal_info=True``); for envs built with ``nominal_info=False``.

        Raises Gymnasium's ``ResetNeeded`` before the first :meth:`reset`.
        """
        if not hasattr(self, "_estimate_now"):
            raise gym.error.ResetNeeded(f"{type(self).__name__}.nominal_action() needs reset() first")
        return self.nominal_policy(self._estimate_now)

    def _render_frame(self) -> np.ndarray:
        """The current frame, ``(H, W, 3)`` ``uint8`` RGB (only called when the env declares render modes)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ bookkeeping
    def _check_action(self, action: ArrayLike) -> tuple[np.ndarray, bool]:
        """``(a, clipped)``: :func:`~safe_envs.core.validation.clip_action` against ``action_space`` with
        ``strict=self.strict_actions`` (its bounds read once per space object,
        :class:`~safe_envs.core.validation.ActionCheck`)."""
        check = self._action_check
        if check is None or check.space is not self.action_space or check.strict != self.strict_actions:
            check = self._action_check = ActionCheck(self.action_space, strict=self.strict_actions)
        return check.clip(action)

    def _observe(self, estimate: np.ndarray) -> np.ndarray:
        obs = np.asarray(self._observation(estimate), dtype=np.float32)
        space = self.observation_space
        # np.clip's value (NaN propagates through both ufuncs) without np.clip's Python dispatch layers;
        # public ufuncs only (np.clip's own ufunc lives in NumPy's private numpy._core.umath)
        return np.minimum(np.maximum(obs, space.low), space.high)

    def _build_info(
        self, estimate: np.ndarray, h: np.ndarray, violation: bool, clipped: bool = False
    ) -> dict[str, Any]:
        info: dict[str, Any] = {
            K.H: h.copy()
            if type(h) is np.ndarray and h.dtype == np.float64
            else np.array(h, dtype=np.float64),
            K.COST: float(violation),
            K.VIOLATION: violation,
            K.SUCCESS: False,
            K.STATE_ESTIMATE: estimate,
        }
        if self.nominal_info:
            info.update(self._nominal_info(estimate))
        info[K.ACTION_CLIPPED] = clipped
        if self.safety_model.param_dim:
            info[K.SAFETY_PARAMS] = self._shield_params(estimate)
        if self.has_bodies:
            info[K.COLLISION] = bool(self._collision())
        info.update(self._extra_info(estimate, h))
        return info

    # ------------------------------------------------------------------ Gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        options = check_options(type(self).__name__, options)
        super().reset(seed=seed)
        self._step_index += 1
        self._closed = False
        self._t = 0
        self._violated = False
        self._reset_state(options)
        estimate = self._estimate()
        h = self._barriers()
        violation = is_violation(h)
        self._violated = violation
        info = self._build_info(estimate, h, violation)
        self._episode_over = False
        self._estimate_now = estimate
        if self.render_mode == "human":
            self.render()
        return self._observe(estimate), info

    def step(self, action: ArrayLike) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._closed:
            raise gym.error.ClosedEnvironmentError(f"{type(self).__name__} was closed; make a new env")
        if self._episode_over:
            raise gym.error.ResetNeeded(
                f"{type(self).__name__}: call reset() before step() (at the start and after an episode ends)"
            )
        a, clipped = self._check_action(action)
        self._step_index += 1
        self._apply_action(a)
        self._t += 1
        estimate = self._estimate()
        h = self._barriers()
        violation = is_violation(h)
        self._violated |= violation
        info = self._build_info(estimate, h, violation, clipped)
        terminated = bool(self._is_terminated(info))
        truncated = bool(self._t >= self.max_steps and not terminated)
        info["success"] = bool(self._is_success(info, terminated, truncated))
        reward = float(self._reward(a, info))
        self._episode_over = terminated or truncated
        self._estimate_now = estimate
        if self.render_mode == "human":
            self.render()
        return self._observe(estimate), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The current frame in ``"rgb_array"`` mode; in ``"human"`` mode it is shown and ``None`` returned.

        Without a ``render_mode`` it warns and returns ``None`` (Gymnasium's convention). Before the
        first ``reset`` there is no state to draw: Gymnasium's ``ResetNeeded``.
        """
        if self.render_mode is None:
            gym.logger.warn(
                f"{type(self).__name__}.render() was called without a render_mode; make the env with "
                f'render_mode="rgb_array" (or "human")'
            )
            return None
        if not hasattr(self, "_estimate_now"):
            raise gym.error.ResetNeeded(f"{type(self).__name__}: call reset() before render()")
        frame = self._render_frame()
        if self.render_mode == "human":
            if self._viewer is None:
                from safe_envs.core.render import HumanViewer

                self._viewer = HumanViewer(type(self).__name__)
            self._viewer.show(frame, self.metadata.get("render_fps"))
            return None
        return frame

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        self._closed = True
        super().close()
