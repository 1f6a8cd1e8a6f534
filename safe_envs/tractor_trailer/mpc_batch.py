"""The LTV-MPC of :class:`~safe_envs.tractor_trailer.mpc.LTVMPC` at ``B`` states at once (the batched env's
nominal controller).

:func:`solve_batch` builds the condensed QPs of :meth:`LTVMPC.solve` (T eq. 4.47–4.50) for the whole
batch with numpy — the same linearisation (the CasADi Jacobian of
:func:`~safe_envs.tractor_trailer.kinematics.ttr_rhs`, compiled by :class:`shields.codegen.NativeFunction`),
the same forward-Euler discretisation, condensing and weights — and solves them as ``solve`` does:

1. the QP with the state bounds; where it is infeasible, 2. the QP with the input bounds (and the
``"single"`` steering-rate rows) only (status ``"relaxed"``); where that fails too, the clipped
reference input (``"failed"``).

Where no steering-rate rows enter (``"multi"``, ``"single_rate"``), step 2 is a bound-constrained
strictly convex QP, solved for all rows at once by block principal pivoting (Júdice & Pires 1994: fix
the variables outside their box at the bound, release the bound ones whose multiplier has the wrong
sign, solve the reduced KKT system, repeat; warm-started from the last period's binding bounds), with
the KKT conditions checked at the end; rows that do not settle within ``PIVOT_ITERATIONS`` sweeps go to
DAQP. Its minimiser is also step 1's wherever it meets the state bounds (a feasible minimiser of a
relaxation is the minimiser). Step 1 runs DAQP row by row (:func:`~safe_envs.tractor_trailer.mpc.daqp_qp`, the same call) on the
other rows, except where one state row alone cannot meet its bounds inside the input box —
``max_{|z| ≤ u_max} |g·z|`` short of the bound by more than ten times DAQP's primal tolerance scaled
by ``‖g‖₁`` (a Farkas certificate, so DAQP reports that QP infeasible too): those are ``"relaxed"``
at once. The minimiser of a strictly convex QP is unique, so each row equals ``solve``'s up to
rounding (about 1e-13 in the inputs; ``tests/safe_envs/test_vector_tractor.py``).
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from safe_envs.tractor_trailer.kinematics import ttr_spec
from safe_envs.tractor_trailer.mpc import (
    LTVMPC,
    angle_input,
    daqp_qp,
    linearisation_point,
    to_model_input,
    to_mpc_input,
)
from shields.codegen import NativeFunction

__all__ = ["PIVOT_ITERATIONS", "box_qp_batch", "solve_batch", "solve_mpc_batch"]

PIVOT_ITERATIONS = 30  # block principal pivoting sweeps before a row is handed to DAQP
_KKT_TOL = 1e-10  # bound and multiplier-sign tolerance of the pivoting's KKT check
_PRIMAL_TOL = 1e-6  # DAQP's primal feasibility tolerance (daqp.solve's default), in the certificate


@lru_cache(maxsize=8)
def _native_linearisation(steering: str) -> tuple[NativeFunction, tuple[np.ndarray, ...]]:
    """``(x, u) -> [F; nz(F_x); nz(F_u)]`` of :func:`~safe_envs.tractor_trailer.mpc.linearisation_point`,
    compiled, and the (row, column) indices of the Jacobians' structural non-zeros."""
    spec = ttr_spec(steering)
    x, u = ca.SX.sym("x", spec.n), ca.SX.sym("u", spec.m)
    F, Fx, Fu = linearisation_point(steering)(x, u)
    nzx = [Fx.nz[k] for k in range(Fx.nnz())]
    nzu = [Fu.nz[k] for k in range(Fu.nnz())]
    fn = ca.Function(f"ttr_lin_{steering}", [x, u], [ca.vertcat(F, *nzx, *nzu)])
    rx, cx = Fx.sparsity().get_triplet()
    ru, cu = Fu.sparsity().get_triplet()
    return NativeFunction(fn, f"ttr_lin_{steering}"), tuple(np.asarray(a) for a in (rx, cx, ru, cu))


def _linearise(steering: str, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``F (P, n)``, ``F_x (P, n, n)``, ``F_u (P, n, m)`` at ``P`` points ``X (P, n)``, ``U (P, m)``."""
    fn, (rx, cx, ru, cu) = _native_linearisation(steering)
    n, m = X.shape[1], U.shape[1]
    out = fn.batch(X, U)
    Fx = np.zeros((len(X), n, n))
    Fu = np.zeros((len(X), n, m))
    Fx[:, rx, cx] = out[:, n : n + len(rx)]
    Fu[:, ru, cu] = out[:, n + len(rx) :]
    return out[:, :n], Fx, Fu


def box_qp_batch(
    H: np.ndarray, f: np.ndarray, ub: np.ndarray, active: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``min ½ zᵀHz + fᵀz`` s.t. ``−ub ≤ z ≤ ub`` for ``B`` strictly convex QPs at once.

    Args:
        H: ``(B, k, k)`` symmetric positive definite.
        f: ``(B, k)``.
        ub: ``(k,)`` positive bounds.
        active: ``(B, k)`` first guess of the bounds that bind (−1 lower, +1 upper, 0 free), e.g. the
            last control period's; ``None``: those the unconstrained minimiser violates. The minimiser
            is unique, so the guess changes only the number of sweeps.

    Returns:
        ``(z (B, k), ok (B,), active (B, k) int8)``; ``ok`` where the KKT conditions hold (within 1e-10)
        after at most :data:`PIVOT_ITERATIONS` block principal pivoting sweeps (module docstring).
    """
    nb, k = f.shape
    if active is None:
        z0 = np.linalg.solve(H, -f[..., None])[..., 0]
        lower, upper = z0 < -ub, z0 > ub
    else:
        lower, upper = active < 0, active > 0
    z = np.zeros((nb, k))
    ok = np.zeros(nb, dtype=bool)
    todo = np.arange(nb)
    eye = np.eye(k, dtype=bool)
    for _ in range(PIVOT_ITERATIONS):
        lo, hi = lower[todo], upper[todo]
        free = ~(lo | hi)
        Hs, fs = H[todo], f[todo]
        bound = np.where(lo, -ub, np.where(hi, ub, 0.0))
        M = np.where(free[:, :, None], Hs, eye)
        r = np.where(free, -fs, bound)
        zs = np.linalg.solve(M, r[..., None])[..., 0]
        g = (Hs @ zs[..., None])[..., 0] + fs
        to_lo = free & (zs < -ub - _KKT_TOL)
        to_hi = free & (zs > ub + _KKT_TOL)
        release = (lo & (g < -_KKT_TOL)) | (hi & (g > _KKT_TOL))
        done = ~np.any(to_lo | to_hi | release, axis=1)
        z[todo] = zs
        ok[todo[done]] = True
        lower[todo] = (lo & ~release) | to_lo
        upper[todo] = (hi & ~release) | to_hi
        todo = todo[~done]
        if not len(todo):
            break
    return z, ok, upper.astype(np.int8) - lower.astype(np.int8)


def solve_batch(
    mpc: LTVMPC,
    x0: np.ndarray,
    x_ref: np.ndarray,
    u_ref: np.ndarray,
    steering_prev: np.ndarray | None = None,
    active: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """:meth:`LTVMPC.solve` at ``B`` states: first inputs ``(B, m)`` (model coordinates) and statuses.

    Args:
        mpc: the controller (its steering mode, horizon ``N``, weights and bounds).
        x0: ``(B, n)`` states.
        x_ref: ``(B, N+1, n)`` reference states.
        u_ref: ``(B, N, m)`` reference inputs, model coordinates.
        steering_prev: ``(B,)`` steering angles applied over the last period (rad; ``"single"``), or
            ``None`` (no bound on the first change).
        active: ``(B, N·m)`` int8, the box QP's binding bounds of the last call (a warm start for
            :func:`box_qp_batch`; it changes no result), or ``None``.

    Returns:
        ``(u, status, active)``: row ``b`` is ``solve(x0[b], x_ref[b], u_ref[b], steering_prev[b])``'s
        ``u`` (up to rounding) and ``status`` (an object array of ``"optimal"``, ``"relaxed"``,
        ``"failed"``); ``active`` the box QP's binding bounds to pass to the next call (``None`` when
        there is no box QP: ``"single"`` with its steering-rate rows).
    """
    n, m, N, dt = mpc.spec.n, mpc.spec.m, mpc.N, mpc.dt
    x0 = np.asarray(x0, dtype=float)
    x_ref = np.asarray(x_ref, dtype=float)
    u_ref = np.asarray(u_ref, dtype=float)
    nb = x0.shape[0] if x0.ndim == 2 else -1
    if x0.shape != (nb, n) or x_ref.shape != (nb, N + 1, n) or u_ref.shape != (nb, N, m):
        raise ValueError(
            f"expected x0 (B, {n}), x_ref (B, {N + 1}, {n}), u_ref (B, {N}, {m}); got "
            f"{x0.shape}, {x_ref.shape}, {u_ref.shape}"
        )
    angle = angle_input(mpc.steering)
    if angle:
        u_ref = to_mpc_input(u_ref, mpc.steering)
    F, Fx, Fu = _linearise(mpc.steering, x_ref[:, :N].reshape(nb * N, n), u_ref.reshape(nb * N, m))
    F, Fx, Fu = F.reshape(nb, N, n), Fx.reshape(nb, N, n, n), Fu.reshape(nb, N, n, m)
    # T eq. 4.49 (forward Euler), horizon-major so that each stage's matrices are contiguous
    Fx, Fu = Fx.transpose(1, 0, 2, 3), Fu.transpose(1, 0, 2, 3)  # (N, B, n, n), (N, B, n, m)
    A = np.eye(n) + dt * Fx
    Bk = dt * Fu
    Xr = x_ref[:, :N, :, None].transpose(1, 0, 2, 3)
    Ur = u_ref[..., None].transpose(1, 0, 2, 3)
    C = dt * (F.transpose(1, 0, 2) - (Fx @ Xr)[..., 0] - (Fu @ Ur)[..., 0])
    # condensing: x_{k+1} = Sx[k] x0 + Su[k] U + Sc[k]; Su[k] is zero right of its block k, so only
    # its first (k+1)·m columns are kept (contiguous, for numpy's fast batched products)
    Sx = np.empty((N, nb, n, n))
    Sc = np.empty((N, nb, n))
    Su: list[np.ndarray] = []
    for k in range(N):
        if k:
            Sx[k] = A[k] @ Sx[k - 1]
            Su.append(np.concatenate([A[k] @ Su[k - 1], Bk[k]], axis=2))
            Sc[k] = (A[k] @ Sc[k - 1][..., None])[..., 0] + C[k]
        else:
            Sx[k], Sc[k] = A[k], C[k]
            Su.append(Bk[k].copy())
    free_k = (Sx @ x0[:, :, None])[..., 0] + Sc  # (N, B, n)
    err0 = free_k - x_ref[:, 1:].transpose(1, 0, 2)
    q = [mpc.Q] * (N - 1) + [mpc.P]  # weights of x_1 … x_N
    H = np.zeros((nb, N * m, N * m))
    f = -mpc.R_bar * u_ref.reshape(nb, N * m)
    for k in range(N):  # H = Σ_k Su_kᵀ Q_k Su_k + R, f = Σ_k Su_kᵀ Q_k e_k − R u_ref (weighted rows)
        w, c = np.flatnonzero(q[k]), (k + 1) * m
        S = Su[k][:, w]
        WSt = np.ascontiguousarray(np.swapaxes(S * q[k][w][:, None], 1, 2))
        H[:, :c, :c] += WSt @ S
        f[:, :c] += (WSt @ err0[k][:, w, None])[..., 0]
    H += np.diag(mpc.R_bar)
    H = 0.5 * (H + np.swapaxes(H, 1, 2))
    ub_u = np.tile(mpc.u_max, N)
    # the steering-rate rows (LTVMPC.rate_rows): one matrix, bounds per row of the batch
    Gr, hi0, lo0 = mpc.rate_rows(None if steering_prev is None else 0.0)
    gr_hi, gr_lo = np.tile(hi0, (nb, 1)), np.tile(lo0, (nb, 1))
    if steering_prev is not None and Gr.shape[0]:
        prev = np.asarray(steering_prev, dtype=float)
        gr_hi[:, 0] += prev
        gr_lo[:, 0] += prev
    U = np.empty((nb, N * m))
    status = np.full(nb, "optimal", dtype=object)
    relaxed = np.ones(nb, dtype=bool)
    act = None
    box = not Gr.shape[0]  # the QP with input bounds only is a box QP
    if box:  # its minimiser: the relaxed solution, and the full one where it meets the state bounds
        zb, okb, act = box_qp_batch(H, f, ub_u, active)
    if mpc.state_bounds and mpc.bounded_states.size:
        nbd = len(mpc.bounded_states)
        G = np.zeros((nb, N * nbd, N * m))
        for k in range(N):
            G[:, k * nbd : (k + 1) * nbd, : (k + 1) * m] = Su[k][:, mpc.bounded_states]
        g0 = free_k[:, :, mpc.bounded_states].transpose(1, 0, 2).reshape(nb, N * nbd)
        xm = np.tile(mpc.state_bound, N)
        absG = np.abs(G)
        reach = absG @ ub_u  # max |g·z| over the input box, per state row
        margin = _PRIMAL_TOL * (absG.sum(axis=2) + 1.0) * 10.0
        hopeless = np.any((-xm - g0 > reach + margin) | (xm - g0 < -reach - margin), axis=1)
        relaxed = hopeless.copy()
        todo = ~hopeless
        if box:  # the box minimiser inside the state bounds (exactly) is the full QP's minimiser
            Gz = (G @ zb[..., None])[..., 0]
            inside = todo & okb & np.all((Gz <= xm - g0) & (Gz >= -xm - g0), axis=1)
            U[inside] = zb[inside]
            todo &= ~inside
        BU = np.concatenate([np.broadcast_to(ub_u, (nb, N * m)), xm - g0, gr_hi], axis=1)
        BL = np.concatenate([np.broadcast_to(-ub_u, (nb, N * m)), -xm - g0, gr_lo], axis=1)
        if Gr.shape[0]:
            G = np.concatenate([G, np.broadcast_to(Gr, (nb, *Gr.shape))], axis=1)
        for b in np.flatnonzero(todo).tolist():  # DAQP with the state bounds, as solve
            z, ok = daqp_qp(H[b], f[b], G[b], BU[b], BL[b])
            if ok:
                U[b] = z
            relaxed[b] = not ok
    status[relaxed] = "relaxed"
    rest = np.flatnonzero(relaxed)
    if len(rest) and box:
        good = rest[okb[rest]]
        U[good] = zb[good]
        rest = rest[~okb[rest]]
    for b in rest.tolist():  # DAQP with the input bounds (and rate rows), as solve
        z, ok = daqp_qp(H[b], f[b], Gr, np.concatenate([ub_u, gr_hi[b]]), np.concatenate([-ub_u, gr_lo[b]]))
        if ok:
            U[b] = z
        else:
            U[b], status[b] = np.clip(u_ref[b].reshape(-1), -ub_u, ub_u), "failed"
    U = np.clip(U, -ub_u, ub_u)
    u0 = U[:, :m]
    if angle:
        u0 = to_model_input(u0, mpc.steering)
    return u0.copy(), status, act


#: The batched nominal MPC (:func:`solve_batch`) under a name of its own, distinct from the shield's
#: batched CBF-QP (:func:`shields.batch.solve_qp_batch`).
solve_mpc_batch = solve_batch
