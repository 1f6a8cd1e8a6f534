"""Single-env Gymnasium adapters: the CBF shield and the per-episode safety statistics.

Data flow of one step: policy → ``action`` → :class:`CBFShield` reads ``info["state_estimate"]`` (and
``info["safety_params"]`` if the model has parameters) from the last ``reset``/``step`` → the
:class:`~shields.core.ShieldCore` builds ``A u ≤ b`` from ``env.unwrapped.safety_model`` and solves the
QP → ``env.step(u_safe)`` → ``info`` gains the ``shield_*`` keys (:data:`~shields.core.SHIELD_INFO_KEYS`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from shields import info_keys as K
from shields.core import InvalidStateError, check_kwargs, get_backup_policy, get_safety_model
from shields.options import ShieldOptions
from shields.overlay import draw_shield_overlay
from shields.safety_model import SafetyModel
from shields.stale import StepCounter
from shields.statistics import DEFAULT_STATS_KEY, SafetyStatistics, check_stats_key, claim_stats_key
from shields.typing import ArrayLike
from shields.wrappers._access import ShieldAccess, check_action_path, env_name, shield_record_time

__all__ = ["CBFShield", "RecordSafetyStatistics"]


class CBFShield(gym.ActionWrapper, ShieldAccess):
    """Filter any policy's action through the CBF-QP of the env's safety model (T eq. 3.44 / 4.38).

    Requested actions may lie outside the action space (the box is a QP constraint, so they are
    projected); NaN, infinite or wrongly shaped actions raise ``ValueError``, non-numeric or non-real
    ones (bool, str, complex, object, datetime) ``TypeError``. The state the shield reads is validated
    every step (``on_invalid_state``): a shield never filters at a NaN state. The shield must sit
    directly on the env (observation and info wrappers in between are fine): an ``ActionWrapper`` in
    between, or any change of the action space, raises ``ValueError`` at construction, since the
    safety model's constraints are in the base env's action units. Rescale *outside* the shield.

    Args:
        env: an environment providing ``env.unwrapped.safety_model`` and ``info["state_estimate"]``.
        options: the shield options (:class:`~shields.options.ShieldOptions`: ``solver``,
            ``solver_options``, ``weights``, ``slack_penalty``, ``margin``, ``intervention_tol``,
            ``intervention_penalty``, ``record_time``, ``on_invalid_state``, ``fallback_action``; their
            defaults, checks and meaning are documented there). ``fallback_action=None`` uses the env's
            backup policy ``env.unwrapped.backup_policy`` (:func:`~shields.core.get_backup_policy`).
        safety_model: override the env's safety model (e.g. a deliberately wrong nominal model).
        **flat: the same options as flat keywords (``CBFShield(env, margin=0.1)``), replacing the fields
            of ``options``; any other keyword raises ``TypeError`` naming it and the allowed names.

    Info keys added each step: ``shield_requested``, ``shield_applied``, ``shield_intervened``,
    ``shield_intervention``, ``shield_status``, ``shield_slack``, ``shield_solve_time_s`` (constraint
    build + QP, seconds), ``shield_h`` (barrier values on the *estimate*).

    Building blocks for subclasses and scripts: :meth:`validate_action`, :meth:`current_state`,
    :meth:`constraint_rows`, the hook :meth:`adjust_constraints`, :meth:`check_rows`,
    :meth:`shield_info`, :meth:`filter_action`; :attr:`last_info`, :attr:`filter` (the QP),
    :attr:`safety_model`, :attr:`margin`; :attr:`core` (the :class:`~shields.core.ShieldCore`). The
    one hook a subclass fills is :meth:`adjust_constraints` (the core calls it between the rows and
    the QP); the other methods delegate to the core, and :meth:`filter_action` calls the core
    directly, so overriding them does not change the filter.

    Example:
        >>> import gymnasium as gym, numpy as np, safe_envs
        >>> from shields import CBFShield, RecordSafetyStatistics
        >>> env = CBFShield(gym.make("safe_envs/ACC-v2"))
        >>> _ = env.reset(seed=0)
        >>> _, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))
        >>> info["shield_status"]
        'optimal'
        >>> env = RecordSafetyStatistics(CBFShield(gym.make("safe_envs/ACC-v2", duration_s=5.0)))
        >>> _ = env.reset(seed=0)
        >>> done = False
        >>> while not done:
        ...     _, _, terminated, truncated, info = env.step(env.action_space.high)
        ...     done = terminated or truncated
        >>> info["safety"]["violated"], info["safety"]["intervention_rate"] > 0
        (False, True)
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        options: ShieldOptions | None = None,
        safety_model: SafetyModel | None = None,
        **flat: Any,
    ) -> None:
        opts = ShieldOptions.resolve(type(self).__name__, options, flat)
        gym.ActionWrapper.__init__(self, env)
        check_action_path(env, type(self).__name__)
        # the core skips the hook (and the copies of the rows it would get) while it is the identity
        hook = (
            None if type(self).adjust_constraints is CBFShield.adjust_constraints else self.adjust_constraints
        )
        self._build_core(
            safety_model if safety_model is not None else get_safety_model(env),
            env.action_space,
            hook,
            "the env's action space",
            env_name(env),
            backup=get_backup_policy(env),
            **opts.changed(),
        )
        self._info: dict | None = None
        #: the stale-state guard (:mod:`shields.stale`): off when the env has no ``step_index``
        self.step_counter = StepCounter(env)

    @property
    def last_info(self) -> dict | None:
        """The info of the last reset/step the shield saw (read-only use)."""
        return self._info

    # ----------------------------------------------------------------- building blocks
    def validate_action(self, action: ArrayLike) -> np.ndarray:
        """The request as a float array of shape ``(m,)``; ``ValueError`` for NaN/inf or a wrong shape."""
        return self.core.validate_action(action)

    def current_state(self) -> tuple[np.ndarray, np.ndarray | None]:
        """``(info["state_estimate"], info.get("safety_params"))`` from the last reset/step, validated
        (:class:`~shields.core.InvalidStateError` for missing, non-finite or wrongly shaped values)."""
        if self._info is None:
            raise gym.error.ResetNeeded(f"call reset() before step() on a {type(self).__name__}")
        self.step_counter.check(self.core.source)
        return self.core.read_state(self._info)

    def constraint_rows(
        self, x: np.ndarray, p: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, A, b)`` at ``(x, p)``, with the ``margin`` option applied to ``b`` (new arrays)."""
        return self.core.rows(x, p)

    def adjust_constraints(
        self, A: np.ndarray, b: np.ndarray, x: np.ndarray, p: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hook for subclasses (robust margins, learned residuals…): return the rows to enforce."""
        return A, b

    def check_rows(self, A: np.ndarray) -> None:
        """Warn once per barrier whose decoupling row vanished at the current state."""
        self.core.check_rows(A)

    def shield_info(self, u_req: np.ndarray, u: np.ndarray, res, dt: float, h: np.ndarray) -> dict[str, Any]:
        """The ``shield_*`` keys for one filtered step (``res``: the :class:`~shields.qp.FilterResult`)."""
        return self.core.shield_info(u_req, u, res.status, res.slack, dt, h)

    def filter_action(self, action: ArrayLike) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter ``action`` at the last state estimate; returns ``(u_safe, shield info)``."""
        u_req = self.core.validate_action(action)
        try:
            x, p = self.current_state()
        except InvalidStateError as exc:
            return self.core.on_invalid(u_req, self._info, exc)
        return self.core.filter_action(u_req, x, p, self._info)

    # ----------------------------------------------------------------- gym API
    def action(self, action: ArrayLike) -> np.ndarray:
        return self.filter_action(action)[0]

    def render(self) -> Any:
        """The env's frame with the shield overlay (:mod:`shields.overlay`) when it is an RGB array:
        the last status, how much the shield intervened, and the most critical barrier, with a legend
        (status colours, the correction in action units, the critical barrier's name, value and units)."""
        frame = self.env.render()
        if isinstance(frame, np.ndarray) and frame.ndim == 3:
            lo, hi = self.filter.u_low, self.filter.u_high
            diagonal = float(np.linalg.norm(np.where(np.isfinite(hi - lo), hi - lo, 0.0)))
            model = self.safety_model
            units = tuple(b.units for b in model.barriers) if model.barriers is not None else ()
            return draw_shield_overlay(frame, self._info, diagonal, model.barrier_names, units)
        return frame

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._info = info
        self.step_counter.seen()
        return obs, info

    def step(self, action: ArrayLike):
        u, sinfo = self.filter_action(action)
        obs, reward, terminated, truncated, info = self.env.step(u)
        info = {**info, **sinfo}
        if self.core.intervention_penalty:
            reward = self.core.penalised(reward, sinfo[K.SHIELD_INTERVENTION])
        self._info = info
        self.step_counter.seen()  # with the info it belongs to
        return obs, reward, terminated, truncated, info


class RecordSafetyStatistics(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Per-episode safety aggregates in ``info[stats_key]`` (default ``"safety"``) at an episode's end.

    Put it *outside* the shield (``RecordSafetyStatistics(CBFShield(env))``) to see the shield keys.
    The aggregates (:data:`shields.statistics.STATS_FIELDS`, Python scalars) are described in
    :mod:`shields.statistics`. ``"episode"`` is left to Gymnasium's ``RecordEpisodeStatistics`` and
    SB3's ``Monitor``, which can wrap the same env in either order; choosing ``stats_key="episode"``
    warns, and an episode end raises ``ValueError`` rather than overwrite a key already in ``info``.

    Args:
        env: the (usually shielded) environment.
        stats_key: the info key of the aggregates.
        record_time: put the episode's wall time in ``t``; ``False`` writes 0.0 (deterministic
            aggregates); ``None`` (default): as the shield below (its ``record_time``), ``True`` without one.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        stats_key: str = DEFAULT_STATS_KEY,
        record_time: bool | None = None,
        **kwargs: Any,
    ) -> None:
        check_kwargs(type(self).__name__, kwargs)
        self.stats_key = check_stats_key(stats_key)
        gym.utils.RecordConstructorArgs.__init__(
            self, stats_key=stats_key, **({} if record_time is None else {"record_time": record_time})
        )
        gym.Wrapper.__init__(self, env)
        self.stats = SafetyStatistics(1, record_time=shield_record_time(env, record_time))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.stats.start()
        self.stats.observe_state(info)
        return obs, info

    def step(self, action: ArrayLike):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.stats.observe_step(reward, info)
        if terminated or truncated:
            claim_stats_key(info, self.stats_key, type(self).__name__)
            info = dict(info)
            info[self.stats_key] = {k: v[0].item() for k, v in self.stats.summary().items()}
        return obs, reward, terminated, truncated, info
