"""Gymnasium wrappers: the CBF shield (single and vector env) and per-episode safety statistics.

Data flow of one step (SPEC §1): policy → ``action`` → :class:`CBFShield` reads
``info["state_estimate"]`` (and ``info["safety_params"]`` if the model has parameters) from the last
``reset``/``step``, builds ``A u ≤ b`` from ``env.unwrapped.safety_model``, solves the QP →
``env.step(u_safe)`` → ``info`` gains the ``shield_*`` keys of SPEC §2.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from shields.batch import STATUS_NAMES, solve_batch
from shields.qp import QPFilter
from shields.safety_model import SafetyModel

__all__ = ["CBFShield", "RecordSafetyStatistics", "VectorCBFShield", "get_safety_model"]


def get_safety_model(env: gym.Env) -> SafetyModel:
    """The :class:`SafetyModel` an environment provides (``env.unwrapped.safety_model``)."""
    model = getattr(env.unwrapped, "safety_model", None)
    if not isinstance(model, SafetyModel):
        raise TypeError(
            f"{env.unwrapped.__class__.__name__} provides no safety model: give it an attribute "
            "`safety_model` (a shields.SafetyModel) and put `state_estimate` in the info of reset() "
            "and step() (SPEC §2), or pass safety_model=... to the shield"
        )
    return model


def _check_box(space: gym.Space, model: SafetyModel, what: str) -> spaces.Box:
    if not isinstance(space, spaces.Box):
        raise TypeError(f"{what} must be a gymnasium.spaces.Box, got {type(space).__name__}")
    if space.shape != (model.input_dim,):
        raise TypeError(
            f"{what} has shape {space.shape}, but the safety model {model.name!r} has "
            f"{model.input_dim} inputs; expected shape ({model.input_dim},)"
        )
    return space


def _bounds(space: spaces.Box, model: SafetyModel) -> tuple[np.ndarray, np.ndarray]:
    lo = np.maximum(space.low.astype(float), model.u_low)
    hi = np.minimum(space.high.astype(float), model.u_high)
    if np.any(lo > hi):
        raise ValueError(
            f"action space [{space.low}, {space.high}] and safety-model bounds "
            f"[{model.u_low}, {model.u_high}] do not intersect"
        )
    return lo, hi


def _check_kwargs(name: str, kwargs: dict) -> None:
    if kwargs:
        raise TypeError(f"{name} got unknown keyword arguments: {sorted(kwargs)}")


class CBFShield(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """Filter any policy's action through the CBF-QP of the env's safety model (SPEC §2–3).

    Requested actions may lie outside the action space (the box is a QP constraint, so they are
    projected); NaN, infinite or wrongly shaped actions raise ``ValueError``.

    Args:
        env: an environment providing ``env.unwrapped.safety_model`` and ``info["state_estimate"]``.
        solver: QP backend name: ``"auto"`` (default: ``"native"`` with a C compiler, else ``"daqp"``),
            ``"native"``, ``"daqp"``, ``"quadprog"``, ``"proxsuite"``, ``"qpsolvers:<name>"``.
            See :mod:`shields.qp`.
        weights: ``W`` of ``‖u − u_req‖²_W`` (vector or matrix, action units); default: the safety
            model's ``input_weights`` if it suggests some, else identity.
        slack_penalty: weight of the slack when the QP must be relaxed.
        margin: robustness margin subtracted from every (row-normalised) barrier row's ``b``, in
            action units: a worst-case robust CBF for a bounded residual of that size.
        intervention_tol: ``shield_intervened`` is ``‖applied − requested‖ > intervention_tol``.
        intervention_penalty: subtracted from the reward times ``‖applied − requested‖`` (SPEC §6).
        safety_model: override the env's safety model (e.g. a deliberately wrong nominal model).
        record_time: put the wall time in ``shield_solve_time_s``; ``False`` writes 0.0, which makes
            ``info`` deterministic (Gymnasium's ``check_env`` compares infos of equal-seed steps).

    Info keys added each step: ``shield_requested``, ``shield_applied``, ``shield_intervened``,
    ``shield_intervention``, ``shield_status``, ``shield_slack``, ``shield_solve_time_s`` (constraint
    build + QP, seconds), ``shield_h`` (barrier values on the *estimate*).

    Example:
        >>> import gymnasium as gym, numpy as np, safe_envs
        >>> from shields import CBFShield
        >>> env = CBFShield(gym.make("safe_envs/ACC-v0"))
        >>> _ = env.reset(seed=0)
        >>> _, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))
        >>> info["shield_status"]
        'optimal'
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        solver: str = "auto",
        weights: Any = None,
        slack_penalty: float = 1e6,
        margin: float = 0.0,
        intervention_tol: float = 1e-6,
        intervention_penalty: float = 0.0,
        safety_model: SafetyModel | None = None,
        record_time: bool = True,
        **kwargs: Any,
    ) -> None:
        _check_kwargs("CBFShield", kwargs)
        gym.utils.RecordConstructorArgs.__init__(
            self,
            solver=solver,
            weights=weights,
            slack_penalty=slack_penalty,
            margin=margin,
            intervention_tol=intervention_tol,
            intervention_penalty=intervention_penalty,
            record_time=record_time,
        )
        gym.ActionWrapper.__init__(self, env)
        model = safety_model if safety_model is not None else get_safety_model(env)
        if not isinstance(model, SafetyModel):
            raise TypeError(f"safety_model must be a shields.SafetyModel, got {type(model).__name__}")
        space = _check_box(env.action_space, model, "the env's action space")
        self.safety_model = model
        lo, hi = _bounds(space, model)
        if weights is None:
            weights = model.input_weights
        self.filter = QPFilter(lo, hi, weights=weights, solver=solver, slack_penalty=slack_penalty)
        for name, value in (
            ("margin", margin),
            ("intervention_tol", intervention_tol),
            ("intervention_penalty", intervention_penalty),
        ):
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        self.margin = float(margin)
        self.intervention_tol = float(intervention_tol)
        self.intervention_penalty = float(intervention_penalty)
        self.record_time = bool(record_time)
        self._dtype = space.dtype
        self._info: dict | None = None
        self._warned_rows: set[int] = set()
        nb, m = model.n_barriers, model.input_dim
        self._sl_A = slice(nb, nb + nb * m)
        self._sl_b = slice(nb + nb * m, nb + nb * m + nb)

    # ----------------------------------------------------------------- building blocks (for subclasses)
    def validate_action(self, action: Any) -> np.ndarray:
        """The request as a float array of shape ``(m,)``; ``ValueError`` for NaN/inf or a wrong shape."""
        u = np.asarray(action, dtype=float)
        m = self.safety_model.input_dim
        if u.shape != (m,):
            if u.size == m and u.ndim <= 2:
                u = u.reshape(m)
            else:
                raise ValueError(f"action must have shape ({m},), got {np.shape(action)}")
        if not np.all(np.isfinite(u)):
            raise ValueError(f"action must be finite, got {action!r}")
        return u

    def current_state(self) -> tuple[np.ndarray, np.ndarray | None]:
        """``(info["state_estimate"], info.get("safety_params"))`` from the last reset/step."""
        if self._info is None:
            raise gym.error.ResetNeeded("call reset() before step() on a CBFShield")
        try:
            x = self._info["state_estimate"]
        except KeyError:
            raise KeyError(
                "the env's info has no 'state_estimate'; SPEC §2 requires it on reset() and step()"
            ) from None
        return x, self._info.get("safety_params")

    @property
    def last_info(self) -> dict | None:
        """The info of the last reset/step the shield saw (read-only use)."""
        return self._info

    def constraint_rows(
        self, x: np.ndarray, p: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, A, b)`` at ``(x, p)``, with the ``margin`` option applied to ``b`` (new arrays)."""
        out = self.safety_model.evaluate(x, p)
        nb = self.safety_model.n_barriers
        A = out[self._sl_A].reshape(nb, -1).copy()
        b = out[self._sl_b].copy()
        if self.margin:
            b = b - self.margin * np.sqrt(np.einsum("ij,ij->i", A, A))
        return out[:nb].copy(), A, b

    def shield_info(self, u_req: np.ndarray, u: np.ndarray, res, dt: float, h: np.ndarray) -> dict[str, Any]:
        """The SPEC §2 ``shield_*`` keys for one filtered step."""
        corr = float(np.linalg.norm(u - u_req))
        return {
            "shield_requested": u_req,
            "shield_applied": u.copy(),
            "shield_intervened": corr > self.intervention_tol,
            "shield_intervention": corr,
            "shield_status": res.status,
            "shield_slack": res.slack,
            "shield_solve_time_s": dt if self.record_time else 0.0,
            "shield_h": h,
        }

    def filter_action(self, action: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter ``action`` at the last state estimate; returns ``(u_safe, shield info)``."""
        u_req = self.validate_action(action)
        x, p = self.current_state()
        t0 = time.perf_counter()
        h, A, b = self.constraint_rows(x, p)
        A, b = self.adjust_constraints(A, b, x, p)
        res = self.filter.solve(u_req, A, b)
        dt = time.perf_counter() - t0
        self.check_rows(A)
        u = res.u.astype(self._dtype)
        return u, self.shield_info(u_req, u, res, dt, h)

    def adjust_constraints(
        self, A: np.ndarray, b: np.ndarray, x: np.ndarray, p: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hook for subclasses (robust margins, learned residuals…): return the rows to enforce."""
        return A, b

    def check_rows(self, A: np.ndarray) -> None:
        """Warn once per barrier whose decoupling row vanished at the current state."""
        zero = np.flatnonzero(np.abs(A).max(axis=1) < 1e-12)
        for i in zero:
            if i not in self._warned_rows:
                self._warned_rows.add(int(i))
                warnings.warn(
                    f"barrier {self.safety_model.barrier_names[i]!r}: its decoupling row vanished at "
                    "the current state, so no input can change its constraint (SPEC §3)",
                    RuntimeWarning,
                    stacklevel=3,
                )

    # ----------------------------------------------------------------- gym API
    def action(self, action: Any) -> np.ndarray:
        return self.filter_action(action)[0]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._info = info
        return obs, info

    def step(self, action: Any):
        u, sinfo = self.filter_action(action)
        obs, reward, terminated, truncated, info = self.env.step(u)
        info = dict(info)
        info.update(sinfo)
        if self.intervention_penalty:
            reward = float(reward) - self.intervention_penalty * sinfo["shield_intervention"]
        self._info = info
        return obs, reward, terminated, truncated, info


class VectorCBFShield(gym.vector.VectorActionWrapper):
    """The CBF shield for a ``gymnasium.vector`` env: one batched constraint build and solve per step.

    Constraints for all ``N`` sub-envs come from one native call; the QPs are solved by the closed
    forms of :mod:`shields.batch` where they apply (one input; one barrier with a box), otherwise per
    env. Shield info keys are arrays of length ``N`` (with ``_shield_*`` masks, Gymnasium's
    convention).

    Args:
        env: a vector env whose sub-envs provide ``state_estimate`` in their info.
        safety_model: the sub-envs' safety model; read from the first sub-env when omitted
            (``SyncVectorEnv`` directly, ``AsyncVectorEnv`` through ``get_attr``: safety models pickle).
        solver, weights, slack_penalty, margin, intervention_tol: as in :class:`CBFShield`.
    """

    def __init__(
        self,
        env: gym.vector.VectorEnv,
        *,
        safety_model: SafetyModel | None = None,
        solver: str = "auto",
        weights: Any = None,
        slack_penalty: float = 1e6,
        margin: float = 0.0,
        intervention_tol: float = 1e-6,
        **kwargs: Any,
    ) -> None:
        _check_kwargs("VectorCBFShield", kwargs)
        super().__init__(env)
        if safety_model is None:
            try:
                if isinstance(env, gym.vector.SyncVectorEnv):
                    safety_model = get_safety_model(env.envs[0])
                else:  # AsyncVectorEnv: the model is pickled back from worker 0
                    safety_model = env.get_attr("safety_model")[0]
            except Exception as exc:
                raise TypeError(
                    "could not read `safety_model` from the sub-envs "
                    f"({type(exc).__name__}: {exc}); pass safety_model=... explicitly"
                ) from exc
        if not isinstance(safety_model, SafetyModel):
            raise TypeError(f"safety_model must be a shields.SafetyModel, got {type(safety_model).__name__}")
        space = _check_box(env.single_action_space, safety_model, "the single action space")
        self.safety_model = safety_model
        lo, hi = _bounds(space, safety_model)
        if weights is None:
            weights = safety_model.input_weights
        self.filter = QPFilter(lo, hi, weights=weights, solver=solver, slack_penalty=slack_penalty)
        if not np.isfinite(margin) or margin < 0:
            raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")
        self.margin = float(margin)
        self.intervention_tol = float(intervention_tol)
        self._dtype = space.dtype
        self._infos: dict | None = None

    def filter_actions(self, actions: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter a batch ``(N, m)`` of actions at the last state estimates."""
        N, m = self.num_envs, self.safety_model.input_dim
        u_req = np.asarray(actions, dtype=float)
        if u_req.shape != (N, m):
            raise ValueError(f"actions must have shape ({N}, {m}), got {u_req.shape}")
        if not np.all(np.isfinite(u_req)):
            raise ValueError("actions must be finite (found NaN or inf)")
        if self._infos is None:
            raise gym.error.ResetNeeded("call reset() before step() on a VectorCBFShield")
        t0 = time.perf_counter()
        X = np.asarray(self._infos["state_estimate"], dtype=float)
        P = self._infos.get("safety_params") if self.safety_model.param_dim else None
        c = self.safety_model.constraints_batch(X, P)
        b = c.b
        if self.margin:
            b = b - self.margin * np.sqrt(np.einsum("ijk,ijk->ij", c.A, c.A))
        res = solve_batch(self.filter, u_req, c.A, b)
        dt = time.perf_counter() - t0
        u = res.u.astype(self._dtype)
        corr = np.linalg.norm(u - u_req, axis=1)
        info = {
            "shield_requested": u_req,
            "shield_applied": u.copy(),
            "shield_intervened": corr > self.intervention_tol,
            "shield_intervention": corr,
            "shield_status": STATUS_NAMES[res.status],
            "shield_slack": res.slack,
            "shield_solve_time_s": np.full(N, dt / N),
            "shield_h": c.h,
        }
        return u, info

    def actions(self, actions: Any) -> np.ndarray:
        return self.filter_actions(actions)[0]

    def reset(self, *, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self._infos = infos
        return obs, infos

    def step(self, actions: Any):
        u, sinfo = self.filter_actions(actions)
        obs, rewards, terminations, truncations, infos = self.env.step(u)
        infos = dict(infos)
        mask = np.ones(self.num_envs, dtype=bool)
        for key, value in sinfo.items():
            infos[key] = value
            infos[f"_{key}"] = mask
        self._infos = infos
        return obs, rewards, terminations, truncations, infos


class RecordSafetyStatistics(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Per-episode safety aggregates in ``info["episode"]`` at the end of an episode (SPEC §2).

    Put it *outside* the shield (``RecordSafetyStatistics(CBFShield(env))``) to see shield keys.

    ``info["episode"]`` holds: ``r`` (return), ``l`` (length), ``t`` (wall time, s), ``cost`` (sum of
    ``info["cost"]``), ``violation_steps``, ``violated`` (any step with ``info["cost"] > 0``), ``min_h`` (minimum over
    all barriers and steps, reset included, true state), ``max_penetration`` (``info["penetration"]``
    if the env reports it in metres, else ``max(0, −min_h)`` in barrier units), ``collision``,
    ``success``, ``intervention_rate``, ``mean_correction`` (mean ``‖applied − requested‖``),
    ``relaxed_steps``, ``infeasible_steps``, ``mean_solve_time_s``.
    """

    def __init__(self, env: gym.Env, **kwargs: Any) -> None:
        _check_kwargs("RecordSafetyStatistics", kwargs)
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        self._reset_stats()

    def _reset_stats(self) -> None:
        self._t0 = time.perf_counter()
        self._ret = 0.0
        self._len = 0
        self._cost = 0.0
        self._viol = 0
        self._min_h = np.inf
        self._pen = 0.0
        self._collision = False
        self._success = False
        self._interv = 0
        self._corr = 0.0
        self._relaxed = 0
        self._infeasible = 0
        self._solve = 0.0
        self._shielded = 0

    def _observe(self, info: dict) -> None:
        h = info.get("h")
        if h is not None and np.size(h):
            self._min_h = min(self._min_h, float(np.min(h)))
        if "penetration" in info:
            self._pen = max(self._pen, float(info["penetration"]))
        self._collision |= bool(info.get("collision", False))
        self._success |= bool(info.get("success", False))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._reset_stats()
        self._observe(info)
        return obs, info

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._ret += float(reward)
        self._len += 1
        cost = float(info.get("cost", 0.0))
        self._cost += cost
        self._viol += int(cost > 0)
        self._observe(info)
        if "shield_status" in info:
            self._shielded += 1
            self._interv += int(info["shield_intervened"])
            self._corr += float(info["shield_intervention"])
            self._relaxed += int(info["shield_status"] == "relaxed")
            self._infeasible += int(info["shield_status"] == "infeasible")
            self._solve += float(info["shield_solve_time_s"])
        if terminated or truncated:
            info = dict(info)
            n = max(self._shielded, 1)
            pen = self._pen if self._pen > 0 or "penetration" in info else max(0.0, -self._min_h)
            info["episode"] = {
                "r": self._ret,
                "l": self._len,
                "t": time.perf_counter() - self._t0,
                "cost": self._cost,
                "violation_steps": self._viol,
                "violated": self._viol > 0,
                "min_h": self._min_h,
                "max_penetration": pen,
                "collision": self._collision,
                "success": self._success,
                "intervention_rate": self._interv / n if self._shielded else 0.0,
                "mean_correction": self._corr / n if self._shielded else 0.0,
                "relaxed_steps": self._relaxed,
                "infeasible_steps": self._infeasible,
                "mean_solve_time_s": self._solve / n if self._shielded else 0.0,
            }
        return obs, reward, terminated, truncated, info


class VectorRecordSafetyStatistics(gym.vector.VectorWrapper):
    """:class:`RecordSafetyStatistics` for a ``gymnasium.vector`` env (``NEXT_STEP`` autoreset).

    Put it outside :class:`VectorCBFShield` to include the shield statistics. When sub-env ``i``
    finishes, ``infos["episode"][key][i]`` holds the same aggregates as the single-env wrapper (arrays
    over the batch, valid where the mask ``infos["_episode"]`` is ``True``). As in Gymnasium's vector
    ``RecordEpisodeStatistics``, the reset step that follows an episode's end starts the next episode's
    statistics (its barrier values count, its zero reward and length do not).
    """

    def __init__(self, env: gym.vector.VectorEnv, **kwargs: Any) -> None:
        _check_kwargs("VectorRecordSafetyStatistics", kwargs)
        super().__init__(env)
        mode = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
        if mode != gym.vector.AutoresetMode.NEXT_STEP:
            raise ValueError(
                f"VectorRecordSafetyStatistics supports autoreset_mode=NEXT_STEP (Gymnasium's default), got {mode}"
            )
        self._zero(np.ones(self.num_envs, dtype=bool))
        self._prev_done = np.zeros(self.num_envs, dtype=bool)

    def _zero(self, mask: np.ndarray) -> None:
        n = self.num_envs
        if not hasattr(self, "_acc"):
            self._acc = {
                "ret": np.zeros(n),
                "len": np.zeros(n, dtype=int),
                "cost": np.zeros(n),
                "viol": np.zeros(n, dtype=int),
                "min_h": np.full(n, np.inf),
                "pen": np.zeros(n),
                "has_pen": np.zeros(n, dtype=bool),
                "collision": np.zeros(n, dtype=bool),
                "success": np.zeros(n, dtype=bool),
                "interv": np.zeros(n),
                "corr": np.zeros(n),
                "relaxed": np.zeros(n, dtype=int),
                "infeasible": np.zeros(n, dtype=int),
                "solve": np.zeros(n),
                "shielded": np.zeros(n, dtype=int),
                "t0": np.zeros(n),
            }
        for key, arr in self._acc.items():
            arr[mask] = np.inf if key == "min_h" else (time.perf_counter() if key == "t0" else 0)

    def _observe_state(self, infos: dict, mask: np.ndarray) -> None:
        a = self._acc
        if "h" in infos:
            h = np.asarray(infos["h"], dtype=float).reshape(self.num_envs, -1)
            a["min_h"] = np.where(mask, np.minimum(a["min_h"], h.min(axis=1, initial=np.inf)), a["min_h"])
        if "penetration" in infos:
            a["pen"] = np.where(mask, np.maximum(a["pen"], np.asarray(infos["penetration"], float)), a["pen"])
            a["has_pen"] |= mask
        for key in ("collision", "success"):
            if key in infos:
                a[key] |= mask & np.asarray(infos[key], dtype=bool)

    def reset(self, *, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self._zero(np.ones(self.num_envs, dtype=bool))
        self._prev_done[:] = False
        self._observe_state(infos, np.ones(self.num_envs, dtype=bool))
        return obs, infos

    def step(self, actions: Any):
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        a = self._acc
        restarted = self._prev_done
        if restarted.any():  # NEXT_STEP: this step was a reset of those sub-envs
            self._zero(restarted)
            self._observe_state(infos, restarted)
        live = ~restarted
        a["ret"][live] += np.asarray(rewards, dtype=float)[live]
        a["len"][live] += 1
        if "cost" in infos:
            cost = np.asarray(infos["cost"], dtype=float)
            a["cost"][live] += cost[live]
            a["viol"][live] += (cost > 0)[live]
        self._observe_state(infos, live)
        if "shield_status" in infos:
            status = np.asarray(infos["shield_status"])
            a["shielded"][live] += 1
            a["interv"][live] += np.asarray(infos["shield_intervened"], dtype=float)[live]
            a["corr"][live] += np.asarray(infos["shield_intervention"], dtype=float)[live]
            a["relaxed"][live] += (status == "relaxed")[live]
            a["infeasible"][live] += (status == "infeasible")[live]
            a["solve"][live] += np.asarray(infos["shield_solve_time_s"], dtype=float)[live]
        done = np.logical_or(terminations, truncations) & live
        self._prev_done = done
        if done.any():
            n = np.maximum(a["shielded"], 1)
            shielded = a["shielded"] > 0
            pen = np.where(a["has_pen"], a["pen"], np.maximum(0.0, -a["min_h"]))
            infos = dict(infos)
            infos["episode"] = {
                "r": a["ret"].copy(),
                "l": a["len"].copy(),
                "t": time.perf_counter() - a["t0"],
                "cost": a["cost"].copy(),
                "violation_steps": a["viol"].copy(),
                "violated": a["viol"] > 0,
                "min_h": a["min_h"].copy(),
                "max_penetration": pen,
                "collision": a["collision"].copy(),
                "success": a["success"].copy(),
                "intervention_rate": np.where(shielded, a["interv"] / n, 0.0),
                "mean_correction": np.where(shielded, a["corr"] / n, 0.0),
                "relaxed_steps": a["relaxed"].copy(),
                "infeasible_steps": a["infeasible"].copy(),
                "mean_solve_time_s": np.where(shielded, a["solve"] / n, 0.0),
            }
            infos["_episode"] = done
        return obs, rewards, terminations, truncations, infos
