"""Residual data from logged episodes: a recorder wrapper and the residual targets (T ch. 5).

For barrier ``h`` of relative degree ``r`` with HOCBF coefficients ``c_i`` (``∏ (s + k_j)``, ``c_r = 1``;
T eq. 4.34, 4.40) the shield's nominal condition is ``ψ̂_r(x, u) = b − A u`` (the safety model's row
``A u ≤ b``: Lie derivatives of the nominal model). The residual ``Δ = ψ_r − ψ̂_r`` is learned from
the logged trajectory only — state estimates, applied inputs, safety parameters — never from the
simulator's true model. Two target constructions (:func:`residual_targets`):

* ``"model"`` (default): *model-consistent differencing*. From the logged ``x_j`` the nominal model is
  integrated over the hold period with the held input ``u_j`` (RK4) to ``x̂_{j+1}``; then
  ``z_j = r! (h(x_{j+1}) − h(x̂_{j+1})) / dtʳ``. Both trajectories start at ``x_j`` with the same input,
  so the terms that the nominal model predicts cancel exactly, including the discretisation error of a
  finite difference; what is left is the residual averaged over the hold (weight ``r (dt − s)^{r−1}/dtʳ``),
  which is what the zero-order hold applies. Assumes the lower derivatives ``h⁽ⁱ⁾, i < r`` of the plant
  and the model agree at ``x_j`` (the mismatch enters the ``r``-th derivative only, the usual matched
  case: masses and forces, not kinematics). Needs ``x_{j+1}``: the last step of an episode is invalid.
* ``"fd"``: forward differences of the logged ``h``: ``ĥ⁽ⁱ⁾_j = Δⁱ h_j / dtⁱ`` and
  ``z_j = Σ_i c_i ĥ⁽ⁱ⁾_j − ψ̂_r(x_j, u_j)``. For ``r = 1`` the forward difference over the hold matches
  the zero-order hold (``ĥ'_j`` sees only ``u_j``); its bias is ``dt/2 · ḧ`` (no model needed beyond the
  rows). For ``r ≥ 2`` it spans ``u_j … u_{j+r−1}``: use it where the input varies slowly.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from shields.core import get_safety_model
from shields.integrate import rk4
from shields.learning.dataset import ResidualDataset
from shields.safety_model import SafetyModel
from shields.typing import ArrayLike

__all__ = ["ResidualRecorder", "residual_targets"]

TARGET_METHODS = ("model", "fd")


def _rows(model: SafetyModel, X: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = model.constraints_batch(X, P if model.param_dim else None)
    return c.h, c.A, c.b


def _predict(model: SafetyModel, X: np.ndarray, P: np.ndarray, U: np.ndarray, dt: float, substeps: int):
    """Nominal model from each ``X[j]`` over ``dt`` with ``U[j]`` and ``P[j]`` held (RK4)."""
    out = np.empty_like(X)
    for j in range(X.shape[0]):
        p = P[j] if model.param_dim else None
        u = U[j]

        def rhs(t: float, x: np.ndarray, p: Any = p, u: np.ndarray = u) -> np.ndarray:
            f, g = model.dynamics(x, p)
            return f + g @ u

        out[j] = rk4(rhs, X[j], dt, substeps)
    return out


def residual_targets(
    safety_model: SafetyModel,
    states: np.ndarray,
    params: np.ndarray | None,
    inputs: np.ndarray,
    dt: float,
    *,
    method: str = "model",
    substeps: int = 2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual targets of one episode for every barrier (see the module docstring).

    Args:
        safety_model: the *nominal* model and barriers the shield uses.
        states: logged state estimates ``x_0 … x_T``, shape ``(T + 1, n)``.
        params: safety parameters at those states ``(T + 1, n_p)`` (``None`` if the model has none).
        inputs: applied inputs ``u_0 … u_{T−1}`` (held over each period), ``(T, m)``.
        dt: hold period, s.
        method: ``"model"`` (model-consistent differencing) or ``"fd"`` (forward differences).
        substeps: RK4 sub-steps of the nominal prediction (``"model"`` only).

    Returns:
        ``(targets, valid, h)``, each ``(T, n_barriers)``: ``z_j`` in the units of the
        highest-order condition, which entries are defined, and ``h(x_j)``.
    """
    if method not in TARGET_METHODS:
        raise ValueError(f"method must be one of {TARGET_METHODS}, got {method!r}")
    X = np.asarray(states, dtype=float)
    U = np.asarray(inputs, dtype=float).reshape(-1, safety_model.input_dim)
    T = U.shape[0]
    if X.shape != (T + 1, safety_model.state_dim):
        raise ValueError(f"states must have shape ({T + 1}, {safety_model.state_dim}), got {X.shape}")
    P = np.zeros((T + 1, 0)) if params is None or not safety_model.param_dim else np.asarray(params, float)
    if P.shape[0] != T + 1:
        raise ValueError(f"params must have {T + 1} rows, got shape {P.shape}")
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
    nb = safety_model.n_barriers
    r = np.array(safety_model.relative_degrees)
    h_all, A, b = _rows(safety_model, X, P)
    z = np.zeros((T, nb))
    valid = np.zeros((T, nb), dtype=bool)
    if T == 0:
        return z, valid, h_all[:0]
    if method == "model":
        Xp = _predict(safety_model, X[:-1], P[:-1], U, dt, substeps)
        h_pred = _rows(safety_model, Xp, P[:-1])[0]
        fact = np.array([math.factorial(int(k)) for k in r]) / dt**r
        z = (h_all[1:] - h_pred) * fact
        valid[:] = True
    else:
        psi_hat = b[:-1] - np.einsum("tkm,tm->tk", A[:-1], U)
        for i in range(nb):
            ri = int(r[i])
            coeffs = _coefficients(safety_model, i)
            n_ok = T - ri + 1
            if n_ok <= 0:
                continue
            acc = np.zeros(n_ok)
            for order in range(ri + 1):
                diff = np.diff(h_all[:, i], n=order)[:n_ok] / dt**order
                acc += coeffs[order] * diff
            z[:n_ok, i] = acc - psi_hat[:n_ok, i]
            valid[:n_ok, i] = True
    return z, valid, h_all[:-1]


def _coefficients(model: SafetyModel, i: int) -> np.ndarray:
    """``[c_0, …, c_{r−1}, 1]`` of barrier ``i``: its ECBF gain vector and ``c_r = 1`` (T eq. 4.40)."""
    if model.barriers is None:
        raise ValueError("the 'fd' targets need the safety model's barriers (an unpickled model has none)")
    return np.array([*model.barriers[i].ecbf_gains, 1.0])


class ResidualRecorder(gym.Wrapper):
    """Log what a residual model may learn from: state estimates, applied inputs, safety parameters.

    Wrap it *outside* a shield (``ResidualRecorder(CBFShield(env))``) or around a bare env: the applied
    input is ``info["shield_applied"]`` when a shield reports it, else the action clipped to the
    action space. It reads ``info["state_estimate"]`` (and ``info["safety_params"]``) after every reset
    and step (the info contract of docs/design.md); the barrier values are those of the nominal
    ``safety_model`` on the estimate. :meth:`dataset` turns the logged episodes into a
    :class:`~shields.learning.ResidualDataset`. The targets difference over the control period, so the
    unwrapped env must have ``dt``, the time (s) each action is held (``TypeError`` otherwise).

    Args:
        env: the environment (shielded or not).
        safety_model: the nominal model whose rows the residual corrects (default: the env's).
        method, substeps: the target construction of :func:`residual_targets`.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        safety_model: SafetyModel | None = None,
        method: str = "model",
        substeps: int = 2,
        **kwargs: Any,
    ) -> None:
        if kwargs:
            raise TypeError(f"ResidualRecorder got unknown keyword arguments: {sorted(kwargs)}")
        super().__init__(env)
        self.safety_model = safety_model if safety_model is not None else get_safety_model(env)
        if method not in TARGET_METHODS:
            raise ValueError(f"method must be one of {TARGET_METHODS}, got {method!r}")
        self.method, self.substeps = method, int(substeps)
        dt = getattr(env.unwrapped, "dt", None)
        if dt is None:
            raise TypeError(
                f"ResidualRecorder needs the env's control period: {type(env.unwrapped).__name__} has no "
                "attribute dt; set env.unwrapped.dt to the time in s that each action is held "
                "(docs/howto/own_env.md)"
            )
        if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating, np.integer)) or not dt > 0:
            raise ValueError(f"env.unwrapped.dt must be a positive number of seconds, got {dt!r}")
        self.dt = float(dt)
        self.episodes: list[dict[str, list[np.ndarray]]] = []

    def _log_state(self, info: dict[str, Any]) -> None:
        ep = self.episodes[-1]
        ep["x"].append(np.array(info["state_estimate"], dtype=float))
        p = info.get("safety_params")
        ep["p"].append(np.zeros(0) if p is None else np.array(p, dtype=float).reshape(-1))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.episodes.append({"x": [], "p": [], "u": []})
        self._log_state(info)
        return obs, info

    def step(self, action: ArrayLike):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "shield_applied" in info:
            u = np.array(info["shield_applied"], dtype=float).reshape(-1)
        else:
            space = self.env.action_space
            assert isinstance(space, gym.spaces.Box), "ResidualRecorder needs a Box action space"
            u = np.clip(np.asarray(action, dtype=float).reshape(-1), space.low, space.high)
        self.episodes[-1]["u"].append(u)
        self._log_state(info)
        return obs, reward, terminated, truncated, info

    def dataset(self) -> ResidualDataset:
        """All logged episodes as one :class:`~shields.learning.ResidualDataset` (episode ids 0, 1, …)."""
        sm = self.safety_model
        parts: list[tuple[np.ndarray, ...]] = []
        for k, ep in enumerate(self.episodes):
            if not ep["u"]:
                continue
            X = np.array(ep["x"])
            P = np.array(ep["p"]) if sm.param_dim else None
            U = np.array(ep["u"])
            z, valid, h = residual_targets(sm, X, P, U, self.dt, method=self.method, substeps=self.substeps)
            Pp = np.zeros((len(U), 0)) if P is None else P[:-1]
            parts.append((X[:-1], Pp, U, z, valid, h, np.full(len(U), k)))
        if not parts:
            raise ValueError("no complete step has been logged yet: run at least one step")
        c = [np.concatenate(col) for col in zip(*parts, strict=True)]
        return ResidualDataset(c[0], c[1], c[2], c[3], c[4], c[5], c[6], sm.barrier_names, self.dt)

    def clear(self) -> None:
        """Forget the logged episodes."""
        self.episodes.clear()
