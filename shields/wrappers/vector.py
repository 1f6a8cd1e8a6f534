"""``gymnasium.vector`` adapters: the batched CBF shield and the per-episode safety statistics."""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np

from shields import info_keys as K
from shields._compat import GYMNASIUM_1, VectorActionWrapper, VectorWrapper, stack_infos
from shields.core import BackupPolicy, check_kwargs, get_backup_policy, get_safety_model
from shields.options import ShieldOptions
from shields.safety_model import SafetyModel
from shields.stale import VectorStepCounter
from shields.statistics import DEFAULT_STATS_KEY, SafetyStatistics, check_stats_key, claim_stats_key
from shields.typing import ArrayLike
from shields.wrappers._access import ShieldAccess, check_action_path, env_name, shield_record_time

__all__ = ["VectorCBFShield", "VectorRecordSafetyStatistics", "add_sub_env_keys"]


def _vector_safety_model(env: gym.vector.VectorEnv) -> SafetyModel:
    base = env.unwrapped  # through vector wrappers: the vector env itself
    own = getattr(base, "safety_model", None)
    if isinstance(own, SafetyModel):  # a natively batched env holds its sub-envs' model
        return own
    try:
        if isinstance(base, gym.vector.SyncVectorEnv):
            return get_safety_model(base.envs[0])
        return cast(Any, env).get_attr("safety_model")[0]  # AsyncVectorEnv: pickled back from worker 0
    except Exception as exc:
        raise TypeError(
            "could not read `safety_model` from the sub-envs "
            f"({type(exc).__name__}: {exc}); pass safety_model=... explicitly"
        ) from exc


def _vector_backup(env: gym.vector.VectorEnv) -> BackupPolicy | None:
    """The sub-envs' declared backup policy (:func:`~shields.core.get_backup_policy`): sub-env 0's for a
    ``SyncVectorEnv``, the batched env's own attribute, or, for an ``AsyncVectorEnv`` (whose
    ``get_attr`` would call a callable attribute in the worker), that of one sub-env built here from its
    first ``env_fns`` entry, as ``AsyncVectorEnv`` builds one to read the spaces; else ``None``."""
    base: Any = env.unwrapped
    if isinstance(base, gym.vector.SyncVectorEnv):
        return get_backup_policy(base.envs[0])
    if hasattr(base, "backup_policy"):
        return get_backup_policy(base)
    fns = getattr(base, "env_fns", None)
    if not fns:
        return None
    probe = fns[0]()
    try:
        return get_backup_policy(probe)
    finally:
        probe.close()


def _vector_name(env: gym.vector.VectorEnv) -> str:
    if isinstance(env.unwrapped, gym.vector.SyncVectorEnv):
        return f"{type(env.unwrapped).__name__} of {env_name(env.unwrapped.envs[0])}"
    spec = getattr(env, "spec", None)
    return f"{type(env.unwrapped).__name__}" + (f" of {spec.id}" if spec is not None else "")


def reset_mask_of(options: dict[str, Any] | None, n: int) -> np.ndarray | None:
    """The ``(n,)`` bool mask of a partial reset (``options["reset_mask"]``, Gymnasium 1.x), or ``None``
    for a whole one; ``ValueError`` for a mask of another shape or dtype (the vector env would reject it
    too, but a wrapper must not update its state from a malformed one first)."""
    mask = (options or {}).get("reset_mask")
    if mask is None:
        return None
    arr = np.asarray(mask)
    if arr.dtype != np.bool_ or arr.shape != (n,):
        raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},), got {mask!r}")
    return arr


def merge_partial_infos(old: dict[str, Any], new: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
    """The infos after a partial reset: ``new``'s entries for the reset sub-envs (``mask``), ``old``'s
    (the last step's) for the others. Keys whose arrays do not line up are taken from ``new``."""
    merged = dict(old)
    for key, value in new.items():
        if key.startswith("_") and key[1:] in new:
            continue
        prev = old.get(key)
        if (
            isinstance(value, np.ndarray)
            and isinstance(prev, np.ndarray)
            and value.shape == prev.shape
            and value.dtype == prev.dtype
        ):
            rows = np.asarray(new.get(f"_{key}", mask), dtype=bool) & mask
            out = prev.copy()
            out[rows] = value[rows]
            merged[key] = out
            merged[f"_{key}"] = np.asarray(old.get(f"_{key}", np.zeros_like(mask)), dtype=bool) | rows
        else:
            merged[key] = value
            if f"_{key}" in new:
                merged[f"_{key}"] = new[f"_{key}"]
    return merged


def _autoreset_mode(env: gym.vector.VectorEnv) -> Any:
    """The vector env's ``AutoresetMode`` (Gymnasium 1.x; ``NEXT_STEP`` when undeclared), ``None`` on 0.29."""
    if not GYMNASIUM_1:
        return None
    return env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)


def add_sub_env_keys(infos: dict[str, Any], items: dict[str, Any], rows: np.ndarray) -> dict[str, Any]:
    """``infos`` with the per-sub-env entries ``items`` (arrays with a leading ``(N,)`` axis) of the sub-envs
    ``rows``, laid out as ``SyncVectorEnv`` collects the infos of single envs that add those keys: values
    at ``rows``, zeros (``None`` in object arrays; strings become objects) elsewhere, masks ``_key`` =
    ``rows``, and the keys where the first such sub-env puts them. A wrapper on a ``SyncVectorEnv`` of
    single wrapped envs and one on a natively batched env then return the same infos.

    The base keys are taken to come from sub-env 0 (as the natively batched envs lay them out): the new
    keys follow them, before ``final_obs``/``final_info`` unless sub-env 0 ended this step (then those
    came first). No ``rows``: ``infos`` unchanged, as no sub-env added the keys."""
    if not rows.any():
        return infos
    every = bool(rows.all())
    block: dict[str, Any] = {}
    masks = np.empty((len(items), len(rows)), dtype=bool)  # one block; each mask a row of it (own memory)
    masks[...] = rows
    for j, (key, value) in enumerate(items.items()):
        arr = np.asarray(value)
        if arr.dtype.kind in "US":
            arr = arr.astype(object)
        if every:
            out = arr
        else:
            out = np.full(arr.shape, None, dtype=object) if arr.dtype == object else np.zeros_like(arr)
            out[rows] = arr[rows]
        block[key] = out
        block[f"_{key}"] = masks[j]
    final = infos.get("_final_obs")
    if final is not None and not bool(final[0]):  # sub-env 0 went on: its keys precede final_*
        keys = list(infos)
        cut = keys.index("final_obs")
        return {**{k: infos[k] for k in keys[:cut]}, **block, **{k: infos[k] for k in keys[cut:]}}
    return {**infos, **block}


def _check_vector_action_path(env: gym.vector.VectorEnv, shield: str) -> None:
    layer: Any = env
    while layer is not env.unwrapped:
        if isinstance(layer, VectorActionWrapper) and not isinstance(layer, VectorCBFShield):
            raise ValueError(
                f"{shield}: {type(layer).__name__} sits between the shield and the vector env and transforms "
                "the actions, but the safety model's constraints are in the sub-envs' action units; put the "
                "shield directly on the vector env and transform outside it"
            )
        layer = getattr(layer, "env", env.unwrapped)
    if isinstance(env.unwrapped, gym.vector.SyncVectorEnv):
        check_action_path(env.unwrapped.envs[0], shield)


class VectorCBFShield(VectorActionWrapper, ShieldAccess):
    """The CBF shield for a ``gymnasium.vector`` env: one batched constraint build and solve per step.

    Constraints for all ``N`` sub-envs come from one native call; the QPs are solved together by
    :func:`shields.batch.solve_batch` (one C call, or the closed forms there without a compiler). The
    info holds the same ``shield_*`` keys as :class:`~shields.wrappers.CBFShield`, built by the same
    :meth:`~shields.core.ShieldCore.shield_info`, as arrays of length ``N`` (with ``_shield_*``
    masks, Gymnasium's convention); ``shield_solve_time_s`` is the batch's time shared equally.

    Args:
        env: a vector env whose sub-envs provide ``state_estimate`` in their info.
        safety_model: the sub-envs' safety model; read from the first sub-env when omitted
            (``SyncVectorEnv`` directly, ``AsyncVectorEnv`` through ``get_attr``: safety models pickle).
        options: the shield options (:class:`~shields.options.ShieldOptions`), as for
            :class:`~shields.wrappers.CBFShield` (the penalty applies to each sub-env's reward); flat
            keywords (``margin=0.1``) replace its fields, any other keyword raises ``TypeError``.
        on_invalid_state (an option): as in :class:`~shields.wrappers.CBFShield`, per sub-env: ``"raise"`` names
            every invalid sub-env; ``"fallback"`` filters the valid sub-envs as usual and applies the
            fallback to the others (status ``invalid_input`` in their rows).
        fallback_action (an option): an action ``(m,)`` or ``(N, m)``, a callable ``(infos) -> (N, m) or (m,)``,
            ``"last_certified"`` (each sub-env's last action applied with status ``optimal``), or
            ``None``: the sub-envs' backup policy per sub-env, from its own last valid state (found as
            for :class:`~shields.wrappers.CBFShield`), else the box point nearest zero (warned once).
            Sub-envs whose rows are not finite or overflow take the fallback alone.

    The shield must see the sub-envs' own action space: ``ValueError`` at construction if a
    ``SyncVectorEnv``'s first sub-env has an ``ActionWrapper`` or a changed action space between it and
    its base env, or a vector ``ActionWrapper`` sits between the shield and the vector env.

    Partial resets (``reset(options={"reset_mask": mask})``, Gymnasium 1.x): the shield keeps the last
    step's state estimates of the sub-envs not reset and takes the reset ones' from the reset info, so
    the next step filters every sub-env at its own current state (``supports_reset_mask``).

    Autoreset (Gymnasium 1.x): the ``shield_*`` keys are laid out as a ``SyncVectorEnv`` of single
    :class:`~shields.wrappers.CBFShield` envs lays them out (:func:`add_sub_env_keys`). ``NEXT_STEP``: a
    sub-env that the step resets has no ``shield_*`` entry (mask ``False``, zero or ``None``) and no
    intervention penalty (its action is ignored); ``SAME_STEP``: a finished sub-env's entries are in
    ``info["final_info"]`` with its last step, the top level holds its reset info.
    """

    supports_reset_mask = True
    """Partial resets keep the state estimates of the sub-envs that were not reset."""

    def __init__(
        self,
        env: gym.vector.VectorEnv,
        *,
        options: ShieldOptions | None = None,
        safety_model: SafetyModel | None = None,
        **flat: Any,
    ) -> None:
        opts = ShieldOptions.resolve(type(self).__name__, options, flat)
        VectorActionWrapper.__init__(self, env)
        _check_vector_action_path(env, type(self).__name__)
        self._build_core(
            safety_model if safety_model is not None else _vector_safety_model(env),
            env.single_action_space,
            self.adjust_constraints,
            "the single action space",
            _vector_name(env),
            backup=_vector_backup(env),
            **opts.changed(),
        )
        self._infos: dict | None = None
        #: the stale-state guard, per sub-env (:mod:`shields.stale`): off for an ``AsyncVectorEnv`` or
        #: sub-envs without ``step_index``
        self.step_counter = VectorStepCounter(env, self.num_envs)
        self._mode = _autoreset_mode(env)
        self._restarting = np.zeros(self.num_envs, dtype=bool)  # NEXT_STEP: reset by the next step

    def adjust_constraints(
        self, A: np.ndarray, b: np.ndarray, X: np.ndarray, P: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hook for subclasses: the rows ``A (N, k, m)``, ``b (N, k)`` to enforce at states ``X (N, n)``."""
        return A, b

    def filter_actions(self, actions: ArrayLike) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter a batch ``(N, m)`` of actions at the last state estimates."""
        u_req = self.core.validate_actions(actions, self.num_envs)
        X, P, bad = self.current_states()
        if bad is None:
            return self.core.filter_actions(u_req, X, P)
        return self.core.filter_actions_masked(u_req, X, P, bad, self._infos)

    def current_states(self) -> tuple[np.ndarray, Any, np.ndarray | None]:
        """``(X, P, bad)`` read from the last infos (:meth:`~shields.core.ShieldCore.read_states`), with
        the stale sub-envs (:meth:`stale_sub_envs`) counted as bad; ``bad`` is ``None`` when every sub-env
        can be filtered. ``ResetNeeded`` before the first ``reset``."""
        if self._infos is None:
            raise gym.error.ResetNeeded(f"call reset() before step() on a {type(self).__name__}")
        stale = self.stale_sub_envs()
        X, P, bad = self.core.read_states(self._infos, self.num_envs)
        if stale is not None:
            bad = stale if bad is None else bad | stale
        return X, P, bad

    def stale_sub_envs(self) -> np.ndarray | None:
        """The ``(N,)`` mask of the sub-envs reset or stepped since the shield's last ``reset``/``step``
        (the stale-state guard, :mod:`shields.stale`), ``None`` if none was; in ``"raise"`` mode such
        sub-envs raise :class:`~shields.stale.StaleStateError` naming them."""
        stale = self.step_counter.stale()
        if stale is not None and self.core.on_invalid_state == "raise":
            raise self.step_counter.error(self.core.source, stale)
        return stale

    def actions(self, actions: ArrayLike) -> np.ndarray:
        return self.filter_actions(actions)[0]

    def reset(self, *, seed=None, options=None):
        mask = reset_mask_of(options, self.num_envs)
        obs, infos = self.env.reset(seed=seed, options=options)
        infos = stack_infos(infos)
        if mask is None or self._infos is None or mask.all():
            self._infos = infos
            self._restarting[:] = False
        else:
            self._infos = merge_partial_infos(self._infos, infos, mask)
            self._restarting[mask] = False
        self.step_counter.seen()
        return obs, infos

    def step(self, actions: ArrayLike):
        u, sinfo = self.filter_actions(actions)
        obs, rewards, terminations, truncations, infos = self.env.step(u)
        infos = stack_infos(infos)
        if self._mode is None:  # gymnasium 0.29: every sub-env stepped, the entries at the top level
            mask = np.ones(self.num_envs, dtype=bool)
            for key, value in sinfo.items():
                infos[key] = value
                infos[f"_{key}"] = mask
            rewards = self.core.penalised(rewards, sinfo[K.SHIELD_INTERVENTION])
            self._infos = infos
            self.step_counter.seen()
            return obs, rewards, terminations, truncations, infos
        stepped = ~self._restarting
        if self.core.intervention_penalty:  # no penalty for the sub-envs the step reset
            rewards = self.core.penalised(rewards, np.where(stepped, sinfo[K.SHIELD_INTERVENTION], 0.0))
        done = np.logical_or(terminations, truncations)
        if self._mode == gym.vector.AutoresetMode.SAME_STEP:
            infos = add_sub_env_keys(infos, sinfo, stepped & ~done)
            if done.any():
                infos["final_info"] = add_sub_env_keys(infos["final_info"], sinfo, done)
        else:
            infos = add_sub_env_keys(infos, sinfo, stepped)
            if self._mode == gym.vector.AutoresetMode.NEXT_STEP:
                self._restarting = done & stepped
        self._infos = infos
        self.step_counter.seen()  # with the infos they belong to
        return obs, rewards, terminations, truncations, infos


class VectorRecordSafetyStatistics(VectorWrapper, gym.utils.RecordConstructorArgs):
    """:class:`~shields.wrappers.RecordSafetyStatistics` for a ``gymnasium.vector`` env (Gymnasium 1.x).

    Put it outside :class:`VectorCBFShield` to include the shield statistics. When sub-env ``i``
    finishes, its aggregates are where a ``SyncVectorEnv`` of single-env
    :class:`~shields.wrappers.RecordSafetyStatistics` puts them, in the same layout: a dict of ``(N,)``
    arrays (zero where no episode ended) with per-field masks ``_r``, ``_l``, … and the mask
    ``_<stats_key>`` beside it (:func:`add_sub_env_keys`). By autoreset mode:

    * ``NEXT_STEP`` (Gymnasium's default): in ``infos[stats_key]`` of the step that ends the episode;
      the reset step that follows starts the next episode's statistics (its barrier values count, its
      zero reward and length do not), as in Gymnasium's vector ``RecordEpisodeStatistics``;
    * ``SAME_STEP``: in ``infos["final_info"][stats_key]``, next to the finished step's info; the
      step's top-level info of that sub-env (its reset info) starts the next episode.

    A partial reset (``reset(options={"reset_mask": mask})``) starts new episodes in the masked sub-envs;
    their unfinished episodes are dropped without a summary (as a whole reset drops all of them), the
    others go on (``supports_reset_mask``).

    Args:
        env: the (usually shielded) vector env, ``autoreset_mode`` ``NEXT_STEP`` or ``SAME_STEP``.
        stats_key: the info key of the aggregates (default ``"safety"``; ``"episode"`` is Gymnasium's).
        record_time: as in :class:`~shields.wrappers.RecordSafetyStatistics` (``None``: as the shield below).
    """

    supports_reset_mask = True
    """A partial reset restarts the statistics of the masked sub-envs only."""

    def __init__(
        self,
        env: gym.vector.VectorEnv,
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
        VectorWrapper.__init__(self, env)
        if not GYMNASIUM_1:
            raise TypeError(
                f"{type(self).__name__} needs gymnasium >= 1.0 (NEXT_STEP autoreset); on 0.29 wrap each "
                "sub-env in RecordSafetyStatistics instead"
            )
        mode = _autoreset_mode(env)
        if mode not in (gym.vector.AutoresetMode.NEXT_STEP, gym.vector.AutoresetMode.SAME_STEP):
            raise ValueError(
                f"{type(self).__name__} supports autoreset_mode NEXT_STEP (Gymnasium's default) or SAME_STEP, "
                f"got {mode}"
            )
        self._same_step = mode == gym.vector.AutoresetMode.SAME_STEP
        self.stats = SafetyStatistics(self.num_envs, record_time=shield_record_time(env, record_time))
        self._prev_done = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed=None, options=None):
        mask = reset_mask_of(options, self.num_envs)
        obs, infos = self.env.reset(seed=seed, options=options)
        self.stats.start(mask)
        if mask is None:
            self._prev_done[:] = False
        else:
            self._prev_done[mask] = False
        self.stats.observe_state(infos, mask)
        return obs, infos

    def _summary(self, done: np.ndarray) -> dict[str, Any]:
        """The finished episodes' aggregates, laid out as ``SyncVectorEnv`` collects the single wrapper's."""
        out: dict[str, Any] = {}
        for key, value in self.stats.summary().items():
            out[key] = np.where(done, value, np.zeros((), dtype=value.dtype))
            out[f"_{key}"] = done.copy()
        return out

    def step(self, actions: ArrayLike):
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        done = np.logical_or(terminations, truncations)
        if self._same_step:
            return obs, rewards, terminations, truncations, self._same_step_infos(rewards, infos, done)
        restarted = self._prev_done
        if restarted.any():  # NEXT_STEP: this step was a reset of those sub-envs
            self.stats.start(restarted)
            self.stats.observe_state(infos, restarted)
            live = ~restarted
            self.stats.observe_step(rewards, infos, live)
            done &= live
        else:
            self.stats.observe_step(rewards, infos)
        self._prev_done = done
        if done.any():
            claim_stats_key(infos, self.stats_key, type(self).__name__)
            infos = dict(infos)
            infos[self.stats_key] = self._summary(done)
            infos[f"_{self.stats_key}"] = done
        return obs, rewards, terminations, truncations, infos

    def _same_step_infos(self, rewards: Any, infos: dict[str, Any], done: np.ndarray) -> dict[str, Any]:
        if not done.any():
            self.stats.observe_step(rewards, infos)
            return infos
        self.stats.observe_step(rewards, infos, ~done)
        final = infos["final_info"]  # the finished sub-envs' last step; the top level is their reset
        self.stats.observe_step(rewards, final, done)
        claim_stats_key(final, self.stats_key, type(self).__name__)
        infos = dict(infos)
        infos["final_info"] = {
            **final,
            self.stats_key: self._summary(done),
            f"_{self.stats_key}": done.copy(),
        }
        self.stats.start(done)
        self.stats.observe_state(infos, done)
        return infos
