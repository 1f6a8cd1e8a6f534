"""Tractor-trailer kinematics (one definition) and the LTV-MPC core (SPEC §4.1; T eq. 4.41–4.50).

Why this lives in ``safe_envs`` and not in ``agents``: the environment's ``info["nominal_action"]``
(SPEC §2) *is* the LTV-MPC's action, and the import direction of the package is
``safe_envs → shields`` with ``agents`` on top. The numerics therefore sit here, import only numpy,
casadi and daqp, and :mod:`agents.mpc` is the public policy class that re-uses :class:`LTVMPC`.

One definition of the vector field :func:`ttr_rhs` serves three users, with a different math library:

* the plant (numpy, RK4 with sub-steps, :mod:`safe_envs.tractor_trailer`);
* the shield's control-affine model (CasADi ``SX``, differentiated by :mod:`shields`);
* the MPC's linearisation (CasADi Jacobians, compiled once per steering mode).

Models (T eq. 4.41–4.42, Table 4.1):

* ``"multi"`` (MSTTR): ``x = [x1, y1, v, a, θ, ψ, δ1, δ2]``, ``u = [J, ω1, ω2]``;
* ``"single"`` (SSTTR, ``δ2 ≡ 0``, SPEC §4.1): ``x = [x1, y1, v, θ, ψ, δ1]``, ``u = [a, ω1]``;
* ``"single_tan"`` (SSTTR, the five-state reading of T §4.6.1, see :func:`mpc_weights`):
  ``x = [x1, y1, v, θ, ψ]``, ``u = [a, tan δ1]`` (``|tan δ1| ≤ tan 0.784``). The steering angle is an
  input, entered through ``tan δ1`` so the model stays control-affine. Here the tractor's position
  barrier has relative degree 2 in *both* inputs, which is what T's "relative degree two with respect
  to SSTTR" and its five weights ``Q'`` imply; with the SPEC model the ECBF row sees ``a`` only.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import lru_cache
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "L1",
    "L2",
    "LTVMPC",
    "STEERING_MODES",
    "MPCResult",
    "TTRSpec",
    "mpc_weights",
    "ttr_rhs",
    "ttr_spec",
]

L1 = 2.5  # tractor wheelbase, m (T §4.6)
L2 = 5.5  # trailer wheelbase (hitch to trailer axle), m (T §4.6)
STEERING_MODES = ("multi", "single", "single_tan")

_NP = SimpleNamespace(cos=np.cos, sin=np.sin, tan=np.tan)
_CA = SimpleNamespace(cos=ca.cos, sin=ca.sin, tan=ca.tan)


@dataclass(frozen=True)
class TTRSpec:
    """Dimensions, names and Table 4.1 bounds of one steering mode (SI units, rad).

    Attributes:
        steering: ``"multi"`` or ``"single"``.
        state_names, input_names: component labels.
        idx: index of each named state component.
        x_max: state bounds ``|x_i| ≤ x_max[i]`` (``inf`` = unbounded), Table 4.1.
        u_max: input bounds ``|u_i| ≤ u_max[i]``, Table 4.1.
    """

    steering: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    x_max: tuple[float, ...]
    u_max: tuple[float, ...]

    @property
    def n(self) -> int:
        return len(self.state_names)

    @property
    def m(self) -> int:
        return len(self.input_names)

    @property
    def idx(self) -> dict[str, int]:
        return {name: i for i, name in enumerate(self.state_names)}


_INF = math.inf
_SPECS = {
    "multi": TTRSpec(
        "multi",
        ("x1", "y1", "v", "a", "theta", "psi", "delta1", "delta2"),
        ("J", "omega1", "omega2"),
        (_INF, _INF, 20.0, 1.0, _INF, 0.784, 0.784, 0.784),
        (2.5, 1.5, 0.5),
    ),
    "single": TTRSpec(
        "single",
        ("x1", "y1", "v", "theta", "psi", "delta1"),
        ("a", "omega1"),
        (_INF, _INF, 20.0, _INF, 0.784, 0.784),
        (1.0, 1.5),
    ),
    "single_tan": TTRSpec(
        "single_tan",
        ("x1", "y1", "v", "theta", "psi"),
        ("a", "tan_delta1"),
        (_INF, _INF, 20.0, _INF, 0.784),
        (1.0, math.tan(0.784)),
    ),
}


def ttr_spec(steering: str) -> TTRSpec:
    """The :class:`TTRSpec` of ``steering`` (``"multi"`` or ``"single"``)."""
    if steering not in _SPECS:
        raise ValueError(f"steering must be one of {STEERING_MODES}, got {steering!r}")
    return _SPECS[steering]


def ttr_rhs(x: Any, u: Any, steering: str, lib: Any = _NP) -> list:
    """``ẋ = F(x, u)`` of T eq. 4.41 (multi) or its ``δ2 ≡ 0`` reduction (single), as a list.

    ``lib`` supplies ``cos, sin, tan`` (numpy by default; pass :data:`_CA` or :mod:`shields.symbolic`
    for symbolic use). The model is control-affine: ``u`` enters only ``ȧ = J, δ̇1 = ω1, δ̇2 = ω2``
    (multi) or ``v̇ = a, δ̇1 = ω1`` (single).
    """
    cos, sin, tan = lib.cos, lib.sin, lib.tan
    if steering == "multi":
        _, _, v, a, th, psi, d1, d2 = (x[i] for i in range(8))
        w_tr = v * tan(d1) / L1
        return [
            v * cos(th),
            v * sin(th),
            a,
            u[0],
            w_tr,
            w_tr - v * (tan(d2) * cos(psi) + sin(psi)) / L2,
            u[1],
            u[2],
        ]
    if steering == "single":
        _, _, v, th, psi, d1 = (x[i] for i in range(6))
        w_tr = v * tan(d1) / L1
        return [v * cos(th), v * sin(th), u[0], w_tr, w_tr - v * sin(psi) / L2, u[1]]
    if steering == "single_tan":
        _, _, v, th, psi = (x[i] for i in range(5))
        w_tr = v * u[1] / L1
        return [v * cos(th), v * sin(th), u[0], w_tr, w_tr - v * sin(psi) / L2]
    raise ValueError(f"steering must be one of {STEERING_MODES}, got {steering!r}")


def trailer_point(x: Any, steering: str, lib: Any = _NP) -> tuple[Any, Any]:
    """Trailer reference point ``p2 = p1 − l2 [cos(θ−ψ), sin(θ−ψ)]`` (T eq. 4.42)."""
    i = ttr_spec(steering).idx
    phi = x[i["theta"]] - x[i["psi"]]
    return x[0] - L2 * lib.cos(phi), x[1] - L2 * lib.sin(phi)


def mpc_weights(steering: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Q, P, R`` of SPEC §4.1 / T §4.6 (diagonals).

    MSTTR: ``Q = P = diag(1, 1, 0.5, 0, 0.05, 0.1, 0, 0)``, ``R = diag(0.01, 0.05, 0.05)``.
    SSTTR: T lists five weights ``Q' = P' = diag(1, 1, 0.5, 0.5, 0.5)`` for a six-state model; we map
    them to ``[x1, y1, v, θ, ψ]`` and give ``δ1`` weight 0 (``"single_tan"`` has exactly these five
    states) — the same states MSTTR weights (it gives
    ``a``, ``δ1``, ``δ2`` weight 0 too). ``R' = diag(0.01, 0.05)``.
    """
    if steering == "multi":
        q = np.array([1.0, 1.0, 0.5, 0.0, 0.05, 0.1, 0.0, 0.0])
        r = np.array([0.01, 0.05, 0.05])
    elif steering == "single":
        q = np.array([1.0, 1.0, 0.5, 0.5, 0.5, 0.0])
        r = np.array([0.01, 0.05])
    elif steering == "single_tan":
        q = np.array([1.0, 1.0, 0.5, 0.5, 0.5])
        r = np.array([0.01, 0.05])
    else:
        raise ValueError(f"steering must be one of {STEERING_MODES}, got {steering!r}")
    return q, q.copy(), r


@lru_cache(maxsize=8)
def _linearisation(steering: str, horizon: int) -> ca.Function:
    """CasADi function ``(Xr (n×N), Ur (m×N)) -> (F (n×N), Fx (n×nN), Fu (n×mN))`` (one call per solve)."""
    spec = ttr_spec(steering)
    x = ca.SX.sym("x", spec.n)
    u = ca.SX.sym("u", spec.m)
    F = ca.vertcat(*ttr_rhs(x, u, steering, _CA))
    fn = ca.Function("ttr_lin", [x, u], [F, ca.jacobian(F, x), ca.jacobian(F, u)])
    return fn.map(horizon)


@dataclass
class MPCResult:
    """One LTV-MPC solve.

    Attributes:
        u: first optimal input ``u_{t|t}``, shape ``(m,)``, inside the input bounds.
        status: ``"optimal"``; ``"relaxed"`` when the state bounds made the QP infeasible and it was
            re-solved with input bounds only; ``"failed"`` when that failed too (``u`` = reference
            input clipped to the bounds).
        solve_time_s: wall time of linearisation + condensing + QP, seconds.
        predicted_states: ``(N+1, n)`` predicted states of the linear model.
        inputs: ``(N, m)`` optimal input sequence.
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

    Args:
        steering: ``"multi"`` or ``"single"``.
        horizon: ``N`` (T: 5).
        dt: ``Ts`` in seconds (T: 0.2).
        Q, P, R: diagonal weights (default :func:`mpc_weights`).
        state_bounds: enforce the Table 4.1 state bounds (else inputs only).
    """

    def __init__(
        self,
        steering: str = "multi",
        horizon: int = 5,
        dt: float = 0.2,
        Q: Any = None,
        P: Any = None,
        R: Any = None,
        state_bounds: bool = True,
    ) -> None:
        self.spec = ttr_spec(steering)
        if not isinstance(horizon, int | np.integer) or isinstance(horizon, bool) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        import daqp  # core dependency of shields

        self._daqp = daqp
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
        self.state_bounds = bool(state_bounds)
        self._lin = _linearisation(steering, self.N)
        self.u_max = np.array(self.spec.u_max)
        xm = np.array(self.spec.x_max)
        self._bounded = np.flatnonzero(np.isfinite(xm))
        self._x_max = xm[self._bounded]
        N = self.N
        self._Qbar = np.concatenate([np.tile(self.Q, N - 1), self.P])  # weights of x_1..x_N
        self._Rbar = np.tile(self.R, N)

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

    def solve(self, x0: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray) -> MPCResult:
        """Solve at state ``x0`` with ``x_ref`` of shape ``(N+1, n)`` and ``u_ref`` of shape ``(N, m)``."""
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
        WSu = Su2 * self._Qbar[:, None]
        H = Su2.T @ WSu + np.diag(self._Rbar)
        H = 0.5 * (H + H.T)
        f = WSu.T @ err0 - self._Rbar * u_ref.reshape(N * m)
        ub_u = np.tile(self.u_max, N)
        status = "optimal"
        U = None
        if self.state_bounds and self._bounded.size:
            rows = (np.arange(N)[:, None] * n + self._bounded[None, :]).reshape(-1)
            G = Su2[rows]
            g0 = free[rows]
            xm = np.tile(self._x_max, N)
            bu = np.concatenate([ub_u, xm - g0])
            bl = np.concatenate([-ub_u, -xm - g0])
            U, ok = self._qp(H, f, G, bu, bl)
            if not ok:
                U, status = None, "relaxed"
        if U is None:
            U, ok = self._qp(H, f, np.zeros((0, N * m)), ub_u, -ub_u)
            if not ok:
                U, status = np.clip(u_ref.reshape(-1), -ub_u, ub_u), "failed"
        U = np.clip(U, -ub_u, ub_u)
        X = np.vstack([x0, (Sx @ x0 + Sc + Su @ U)])
        Um = U.reshape(N, m)
        return MPCResult(Um[0].copy(), status, time.perf_counter() - t0, X, Um)

    def _qp(self, H, f, G, bu, bl) -> tuple[np.ndarray, bool]:
        sense = np.zeros(bu.shape[0], dtype=np.int32)
        z, _, flag, _ = self._daqp.solve(H, f, G, bu, bl, sense)
        return np.asarray(z, dtype=float), flag == 1
