"""The LTV-MPC nominal tracker of T §4.5.3 (T eq. 4.47–4.50), solved with DAQP.

Why this lives in ``safe_envs`` and not in ``agents``: the environment's ``info["nominal_action"]`` *is*
the LTV-MPC's action, and imports run ``safe_envs → shields`` with ``agents`` on top. The numerics
therefore sit here and :class:`agents.mpc.TractorTrailerMPC` is the public policy class that re-uses
:class:`LTVMPC` with its own horizon and weights.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import casadi as ca
import daqp
import numpy as np

from safe_envs.core import check_bool, check_positive
from safe_envs.tractor_trailer.kinematics import (
    CASADI_MATH,
    STEERING_MODES,
    STEERING_RATE_MAX,
    STEERING_STOP,
    TS,
    ttr_rhs,
    ttr_spec,
)

__all__ = [
    "LTVMPC",
    "MPCResult",
    "angle_input",
    "daqp_qp",
    "linearisation_point",
    "mpc_weights",
    "to_model_input",
    "to_mpc_input",
]


def mpc_weights(steering: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Diagonals of ``Q, P, R`` (T §4.6 for MSTTR, T §4.6.1 for SSTTR).

    MSTTR: ``Q = P = diag(1, 1, 0.5, 0, 0.05, 0.1, 0, 0)``, ``R = diag(0.01, 0.05, 0.05)``.
    SSTTR (``"single"``): T's five weights ``Q' = P' = diag(1, 1, 0.5, 0.5, 0.5)`` on
    ``[x1, y1, v, θ, ψ]`` and ``R' = diag(0.01, 0.05)`` on the inputs T plots (T Fig. 4.3), the
    acceleration and the steering angle ``δ1`` in radians (the MPC's decision variables, see
    :class:`LTVMPC`). ``"single_rate"``: the same five weights, ``δ1`` (a state there) weight 0 — as
    MSTTR gives ``a``, ``δ1``, ``δ2`` weight 0 — and ``R' = diag(0.01, 0.05)`` on ``[a, ω1]``.
    """
    if steering == "multi":
        q = np.array([1.0, 1.0, 0.5, 0.0, 0.05, 0.1, 0.0, 0.0])
        r = np.array([0.01, 0.05, 0.05])
    elif steering == "single":
        q = np.array([1.0, 1.0, 0.5, 0.5, 0.5])
        r = np.array([0.01, 0.05])
    elif steering == "single_rate":
        q = np.array([1.0, 1.0, 0.5, 0.5, 0.5, 0.0])
        r = np.array([0.01, 0.05])
    else:
        raise ValueError(f"steering must be one of {STEERING_MODES}, got {steering!r}")
    return q, q.copy(), r


def angle_input(steering: str) -> bool:
    """Whether the MPC decides the steering *angle* ``δ1`` where the model takes ``tan δ1`` (single)."""
    return steering == "single"


def to_mpc_input(u: np.ndarray, steering: str) -> np.ndarray:
    """Model inputs ``(…, m)`` to the MPC's decision variables: ``tan δ1 → δ1`` for ``"single"``."""
    out = np.array(u, dtype=float)
    if angle_input(steering):
        out[..., 1] = np.arctan(out[..., 1])
    return out


def to_model_input(u: np.ndarray, steering: str) -> np.ndarray:
    """The MPC's decision variables ``(…, m)`` to model inputs: ``δ1 → tan δ1`` for ``"single"``."""
    out = np.array(u, dtype=float)
    if angle_input(steering):
        out[..., 1] = np.tan(out[..., 1])
    return out


@lru_cache(maxsize=8)
def linearisation_point(steering: str) -> ca.Function:
    """CasADi function ``(x, u) -> (F, F_x, F_u)`` at one point.

    ``u`` are the MPC's decision variables (:func:`to_mpc_input`): for ``"single"`` the Jacobian is
    taken with respect to ``δ1`` through the model's ``tan δ1`` (exact chain rule, CasADi).
    """
    spec = ttr_spec(steering)
    x = ca.SX.sym("x", spec.n)
    u = ca.SX.sym("u", spec.m)
    u_model = ca.vertcat(u[0], ca.tan(u[1])) if angle_input(steering) else u
    F = ca.vertcat(*ttr_rhs(x, u_model, steering, CASADI_MATH))
    return ca.Function("ttr_lin", [x, u], [F, ca.jacobian(F, x), ca.jacobian(F, u)])


@lru_cache(maxsize=8)
def _linearisation(steering: str, horizon: int) -> ca.Function:
    """:func:`linearisation_point` mapped over ``horizon`` columns: ``(Xr (n×N), Ur (m×N)) -> (F (n×N),
    Fx (n×nN), Fu (n×mN))`` (one call per solve; :mod:`~safe_envs.tractor_trailer.mpc_batch` compiles
    the point function for the batch)."""
    return linearisation_point(steering).map(horizon)


@dataclass
class MPCResult:
    """One LTV-MPC solve.

    Attributes:
        u: first optimal input ``u_{t|t}``, shape ``(m,)``, inside the input bounds, in the model's input
            coordinates (``"single"``: ``[a, tan δ1]``; the angle is ``atan u[1]``).
        status: ``"optimal"``; ``"relaxed"`` when the state bounds made the QP infeasible and it was
            re-solved with input bounds only; ``"failed"`` when that failed too (``u`` = reference
            input clipped to the bounds).
        solve_time_s: wall time of linearisation + condensing + QP, seconds.
        predicted_states: ``(N+1, n)`` predicted states of the linear model.
        inputs: ``(N, m)`` optimal input sequence (model coordinates, as ``u``).
    """

    u: np.ndarray
    status: str
    solve_time_s: float
    predicted_states: np.ndarray
    inputs: np.ndarray


class LTVMPC:
    """Condensed LTV-MPC of T eq. 4.47–4.50, solved with DAQP (dual active set, exact on small QPs).

    At time ``t`` the model ``F`` is linearised about the reference ``(x^r_k, u^r_k)``,
    ``k = t … t+N−1``, and discretised by forward Euler (T eq. 4.49):
    ``x_{k+1} = A_k x_k + B_k u_k + C_k`` with ``A_k = I + F_x Ts``, ``B_k = F_u Ts``,
    ``C_k = (F − F_x x^r − F_u u^r) Ts``. The states are eliminated (condensed QP in the ``N·m`` inputs):

        min_U  Σ_{k=1}^{N-1} ‖x^r_k − x_k‖²_Q + ‖x^r_N − x_N‖²_P + Σ_{k=0}^{N-1} ‖u^r_k − u_k‖²_R
        s.t.   |u_k| ≤ u_max,  |x_{k,i}| ≤ x_max,i  for the bounded states (v, a, ψ, δ1, δ2), k = 1…N

    (the ``k = 0`` state term of T eq. 4.50 is a constant and dropped).

    SSTTR (``"single"``): the decision variables are ``[a, δ1]`` with ``δ1`` the steering angle in
    radians (T Fig. 4.3), so that ``R'`` weighs the angle, ``|δ1| ≤ 0.784`` and the steering-rate limit
    of T Table 4.1, ``|δ1,k − δ1,k−1| ≤ 1.5 Ts`` (``k = 0`` against ``steering_prev``, the angle
    applied over the last period), are linear constraints; the model's ``tan δ1`` is linearised with
    the rest of ``F`` (exact Jacobian), and the solution is returned as ``tan δ1``.

    Args:
        steering: one of :data:`~safe_envs.tractor_trailer.kinematics.STEERING_MODES`.
        horizon: ``N`` (T: 5).
        dt: ``Ts`` in seconds (T: 0.2).
        Q, P, R: diagonal weights, vectors or diagonal matrices (default :func:`mpc_weights`).
        state_bounds: enforce the T Table 4.1 state bounds (T eq. 4.51; else inputs only).
        steering_rate: the ``"single"`` steering-rate bound, rad/s (T Table 4.1: 1.5); ``None``: none.
    """

    def __init__(
        self,
        steering: str = "multi",
        horizon: int = 5,
        dt: float = TS,
        Q: Any = None,
        P: Any = None,
        R: Any = None,
        state_bounds: bool = True,
        steering_rate: float | None = STEERING_RATE_MAX,
    ) -> None:
        self.spec = ttr_spec(steering)
        if not isinstance(horizon, int | np.integer) or isinstance(horizon, bool) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        dt = check_positive("dt", dt)
        n, m = self.spec.n, self.spec.m
        q0, p0, r0 = mpc_weights(steering)
        self.Q = self._diag("Q", q0 if Q is None else Q, n)
        self.P = self._diag("P", p0 if P is None else P, n)
        self.R = self._diag("R", r0 if R is None else R, m)
        if np.any(self.R <= 0) or np.any(self.Q < 0) or np.any(self.P < 0):
            raise ValueError("Q and P must be >= 0 and R > 0 (T eq. 4.50)")
        self.steering = steering
        self.N = int(horizon)
        self.dt = float(dt)
        self.state_bounds = check_bool("state_bounds", state_bounds)
        self._lin = _linearisation(steering, self.N)
        self.u_max = np.array(self.spec.u_max)  # bounds of the decision variables
        self._rate_step: float | None = None  # |Δδ1| per period (single)
        if angle_input(steering):
            self.u_max[1] = STEERING_STOP
            if steering_rate is not None:
                self._rate_step = check_positive("steering_rate", steering_rate) * self.dt
        xm = np.array(self.spec.x_max)
        #: indices of the state entries with a finite bound (T eq. 4.51) and those bounds ``|x_i| ≤ b_i``
        self.bounded_states = np.flatnonzero(np.isfinite(xm))
        self.state_bound = xm[self.bounded_states]
        N = self.N
        #: the condensed QP's diagonal weights stacked over the horizon (T eq. 4.50): ``Q, …, Q, P`` on
        #: ``x_1 … x_N`` and ``R`` on ``u_0 … u_{N−1}`` (public: the batched MPC builds the same QP)
        self.Q_bar = np.concatenate([np.tile(self.Q, N - 1), self.P])
        self.R_bar = np.tile(self.R, N)

    @staticmethod
    def _diag(name: str, w: Any, size: int) -> np.ndarray:
        arr = np.asarray(w, dtype=float)
        if arr.ndim == 2:
            if arr.shape != (size, size) or np.count_nonzero(arr - np.diag(np.diag(arr))):
                raise ValueError(f"{name} must be diagonal {size}×{size} or a vector of {size}")
            arr = np.diag(arr)
        if arr.shape != (size,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must have {size} finite diagonal entries, got {w!r}")
        return arr.copy()

    def solve(
        self, x0: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray, steering_prev: float | None = None
    ) -> MPCResult:
        """Solve at state ``x0`` with ``x_ref`` of shape ``(N+1, n)`` and ``u_ref`` of shape ``(N, m)``.

        ``u_ref`` is in model coordinates; ``steering_prev`` (rad, ``"single"`` only) is the steering
        angle applied over the last period, from which the first planned angle may differ by at most
        the rate bound (``None``: no bound on the first change).
        """
        t0 = time.perf_counter()
        n, m, N, dt = self.spec.n, self.spec.m, self.N, self.dt
        x0 = np.asarray(x0, dtype=float)
        x_ref = np.asarray(x_ref, dtype=float)
        u_ref = np.asarray(u_ref, dtype=float)
        if x0.shape != (n,) or x_ref.shape != (N + 1, n) or u_ref.shape != (N, m):
            raise ValueError(
                f"expected x0 ({n},), x_ref ({N + 1}, {n}), u_ref ({N}, {m}); got "
                f"{x0.shape}, {x_ref.shape}, {u_ref.shape}"
            )
        angle = angle_input(self.steering)
        if angle:
            u_ref = to_mpc_input(u_ref, self.steering)
        F, Fx, Fu = self._lin(x_ref[:N].T, u_ref.T)
        F = np.asarray(F)
        Fx = np.asarray(Fx).reshape(n, N, n).transpose(1, 0, 2)
        Fu = np.asarray(Fu).reshape(n, N, m).transpose(1, 0, 2)
        A = np.eye(n)[None] + dt * Fx  # (N, n, n)
        B = dt * Fu  # (N, n, m)
        C = dt * (F.T - np.einsum("kij,kj->ki", Fx, x_ref[:N]) - np.einsum("kij,kj->ki", Fu, u_ref))  # (N, n)
        # condensing: x_{k+1} = Sx[k] x0 + Su[k] U + Sc[k]
        Su = np.zeros((N, n, N * m))
        Sx = np.zeros((N, n, n))
        Sc = np.zeros((N, n))
        Sx_prev, Su_prev, Sc_prev = np.eye(n), np.zeros((n, N * m)), np.zeros(n)
        for k in range(N):
            Sx[k] = A[k] @ Sx_prev
            Su[k] = A[k] @ Su_prev
            Su[k][:, k * m : (k + 1) * m] += B[k]
            Sc[k] = A[k] @ Sc_prev + C[k]
            Sx_prev, Su_prev, Sc_prev = Sx[k], Su[k], Sc[k]
        Su2 = Su.reshape(N * n, N * m)
        free = (Sx @ x0 + Sc).reshape(N * n)
        err0 = free - x_ref[1:].reshape(N * n)
        WSu = Su2 * self.Q_bar[:, None]
        H = Su2.T @ WSu + np.diag(self.R_bar)
        H = 0.5 * (H + H.T)
        f = WSu.T @ err0 - self.R_bar * u_ref.reshape(N * m)
        ub_u = np.tile(self.u_max, N)
        Gr, gr_hi, gr_lo = self.rate_rows(steering_prev)
        status = "optimal"
        U = None
        if self.state_bounds and self.bounded_states.size:
            rows = (np.arange(N)[:, None] * n + self.bounded_states[None, :]).reshape(-1)
            G = Su2[rows]
            g0 = free[rows]
            xm = np.tile(self.state_bound, N)
            bu = np.concatenate([ub_u, xm - g0])
            bl = np.concatenate([-ub_u, -xm - g0])
            if Gr.shape[0]:
                G, bu, bl = np.vstack([G, Gr]), np.concatenate([bu, gr_hi]), np.concatenate([bl, gr_lo])
            U, ok = daqp_qp(H, f, G, bu, bl)
            if not ok:
                U, status = None, "relaxed"
        if U is None:
            U, ok = daqp_qp(H, f, Gr, np.concatenate([ub_u, gr_hi]), np.concatenate([-ub_u, gr_lo]))
            if not ok:
                U, status = np.clip(u_ref.reshape(-1), -ub_u, ub_u), "failed"
        U = np.clip(U, -ub_u, ub_u)
        X = np.vstack([x0, (Sx @ x0 + Sc + Su @ U)])
        Um = U.reshape(N, m)
        if angle:
            Um = to_model_input(Um, self.steering)
        return MPCResult(Um[0].copy(), status, time.perf_counter() - t0, X, Um)

    def rate_rows(self, steering_prev: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows ``G`` and bounds ``(G, hi, lo)`` of ``|δ1,k − δ1,k−1| ≤ rate·Ts`` in the stacked ``U``
        (``"single"`` with a rate bound; empty otherwise); without ``steering_prev`` the first row is
        dropped."""
        N, m = self.N, self.spec.m
        if self._rate_step is None:
            return np.zeros((0, N * m)), np.zeros(0), np.zeros(0)
        step = self._rate_step
        G = np.zeros((N, N * m))
        lo = np.full(N, -step)
        hi = np.full(N, step)
        for k in range(N):
            G[k, k * m + 1] = 1.0
            if k:
                G[k, (k - 1) * m + 1] = -1.0
        if steering_prev is None:
            return G[1:], hi[1:], lo[1:]
        lo[0] += float(steering_prev)
        hi[0] += float(steering_prev)
        return G, hi, lo


def daqp_qp(
    H: np.ndarray, f: np.ndarray, G: np.ndarray, bu: np.ndarray, bl: np.ndarray
) -> tuple[np.ndarray, bool]:
    """DAQP on ``min ½ zᵀHz + fᵀz`` s.t. ``bl ≤ z ≤ bu`` (first ``N·m`` rows) and ``bl ≤ Gz ≤ bu``;
    ``(z, solved)``. The one QP call of :meth:`LTVMPC.solve` and of the batched MPC's per-row rest
    (:func:`~safe_envs.tractor_trailer.mpc_batch.solve_batch`)."""
    sense = np.zeros(bu.shape[0], dtype=np.int32)
    z, _, flag, _ = daqp.solve(H, f, G, bu, bl, sense)
    return np.asarray(z, dtype=float), flag == 1
