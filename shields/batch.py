"""Batched CBF-QP filter for vector environments: one call filters ``N`` actions.

With a C compiler, the whole batch goes to the dual active-set solver of :mod:`shields.native_qp` in one
call (a C loop). Without one, two exact closed forms cover the common cases in numpy:

* **one input** (``m = 1``): ``A u ≤ b`` and the box intersect to an interval ``[lo, hi]``; the QP
  solution is ``clip(u_req, lo, hi)`` for any weight;
* **one barrier with a finite box and diagonal W**: the KKT conditions give
  ``u(λ) = clip(u_req − λ W⁻¹ a, u_low, u_high)`` with ``a·u(λ)`` piecewise linear and non-increasing
  in ``λ ≥ 0``; we sort its breakpoints and interpolate the root exactly.

Other shapes (several barriers and several inputs), and any problem the closed forms find infeasible,
are solved one by one with :class:`~shields.qp.QPFilter` (the same solver and relaxation as the
single-env shield). That path is a Python loop over the affected environments — stated, not hidden; its
cost per environment is that of a single QP solve.
"""

from __future__ import annotations

import numpy as np

from shields.native_qp import native_qp
from shields.qp import QPFilter

__all__ = ["BatchResult", "solve_batch"]

STATUS_NAMES = np.array(["optimal", "relaxed", "infeasible"])


class BatchResult:
    """Filtered actions ``u (N, m)``, ``status`` codes (index into ``STATUS_NAMES``), ``slack (N,)``."""

    __slots__ = ("slack", "status", "u")

    def __init__(self, u: np.ndarray, status: np.ndarray, slack: np.ndarray) -> None:
        self.u, self.status, self.slack = u, status, slack

    @property
    def status_names(self) -> np.ndarray:
        return STATUS_NAMES[self.status]


def _one_input(u_req, A, b, lo_box, hi_box, tol):
    a = A[:, :, 0]
    pos, neg = a > 0, a < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = b / np.where(a == 0, 1.0, a)
    hi = np.minimum(np.min(np.where(pos, ratio, np.inf), axis=1), hi_box[0])
    lo = np.maximum(np.max(np.where(neg, ratio, -np.inf), axis=1), lo_box[0])
    ok = (lo <= hi + tol) & np.all((a != 0) | (b >= 0), axis=1)
    u = np.clip(u_req[:, 0], lo, np.maximum(hi, lo))[:, None]
    return u, ok


def _one_barrier(u_req, a, b, lo_box, hi_box, w, tol):
    """min Σ w_j (u_j − r_j)² s.t. a·u ≤ b, lo ≤ u ≤ hi, batched over rows; finite box."""
    N = u_req.shape[0]
    u0 = np.clip(u_req, lo_box, hi_box)
    phi0 = np.einsum("ij,ij->i", a, u0)
    done = phi0 <= b
    d = a / w  # direction of u(λ) = r − λ d
    phi_inf = np.einsum("ij,ij->i", a, np.where(a > 0, lo_box, hi_box))
    ok = done | (phi_inf <= b + tol)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (u_req - lo_box) / d
        t2 = (u_req - hi_box) / d
    bps = np.concatenate([t1, t2], axis=1)
    bps = np.where(np.isfinite(bps) & (bps > 0), bps, np.inf)
    bps = np.sort(np.concatenate([np.zeros((N, 1)), bps], axis=1), axis=1)  # (N, 2m+1)
    lam_f = np.where(np.isfinite(bps), bps, 0.0)
    U = np.clip(u_req[:, None, :] - lam_f[:, :, None] * d[:, None, :], lo_box, hi_box)
    phi = np.einsum("ikj,ij->ik", U, a)
    phi = np.where(np.isfinite(bps), phi, phi_inf[:, None])
    below = phi <= b[:, None]
    idx = np.argmax(below, axis=1)  # first breakpoint where φ ≤ b (idx ≥ 1 when not done)
    idx = np.maximum(idx, 1)
    rows = np.arange(N)
    l0, l1 = lam_f[rows, idx - 1], lam_f[rows, idx]
    p0, p1 = phi[rows, idx - 1], phi[rows, idx]
    inf_next = ~np.isfinite(bps[rows, idx])
    with np.errstate(divide="ignore", invalid="ignore"):
        # between breakpoints φ is linear with slope −Σ_{free j} a_j d_j
        free = (U[rows, idx - 1] > lo_box) & (U[rows, idx - 1] < hi_box)
        slope = -np.sum(np.where(free, a * d, 0.0), axis=1)
        lam_lin = l0 + (b - p0) / slope
        lam = np.where(inf_next, lam_lin, l0 + (l1 - l0) * (b - p0) / np.where(p1 == p0, 1.0, p1 - p0))
    lam = np.where(done, 0.0, np.where(np.isfinite(lam), lam, 0.0))
    u = np.clip(u_req - lam[:, None] * d, lo_box, hi_box)
    return u, ok


def _relaxed_batch(solver, flt: QPFilter, u_req, An, bn):
    """``min (u−u_req)ᵀW(u−u_req) + ρ‖s‖²  s.t.  A u − s ≤ b, s ≥ 0`` for a batch, via σ = s/c."""
    N, k, m = An.shape
    W = flt.W
    wbar = float(np.max(np.abs(W)))
    c = np.sqrt(1.0 / flt.slack_penalty)
    H = np.zeros((m + k, m + k))
    H[:m, :m] = W
    H[m:, m:] = wbar * np.eye(k)
    AA = np.concatenate([An, np.broadcast_to(-c * np.eye(k), (N, k, k))], axis=2)
    lo = np.concatenate([flt.u_low, np.zeros(k)])
    hi = np.concatenate([flt.u_high, np.full(k, np.inf)])
    U = np.concatenate([u_req, np.zeros((N, k))], axis=1)
    Z, flags = solver.batch(H, U, AA, bn, lo, hi)
    slack = np.max(np.maximum(c * Z[:, m:], 0.0), axis=1) if k else np.zeros(N)
    return Z[:, :m], flags == 0, slack


def solve_batch(
    flt: QPFilter,
    u_req: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    tol: float = 1e-9,
    use_native: bool = True,
) -> BatchResult:
    """Filter ``u_req (N, m)`` through ``A (N, k, m) u ≤ b (N, k)`` and ``flt``'s box and weights.

    With ``use_native`` (and a C compiler) every problem is solved by the C dual active-set solver of
    :mod:`shields.native_qp` in one call; otherwise the numpy closed forms below are used where they
    apply. Problems found infeasible are relaxed one by one by ``flt`` (as in the single-env shield).
    """
    N, k, m = A.shape
    norms = np.sqrt(np.einsum("ijk,ijk->ij", A, A))
    vanished = norms < 1e-12
    scale = np.where(vanished, 1.0, 1.0 / np.where(vanished, 1.0, norms))
    An = np.where(vanished[:, :, None], 0.0, A * scale[:, :, None])
    bn = b * scale
    lo, hi = flt.u_low, flt.u_high
    status = np.zeros(N, dtype=np.int8)
    slack = np.zeros(N)
    W = flt.W
    diag = np.allclose(W, np.diag(np.diag(W)))
    solver = native_qp() if use_native else None
    if solver is not None:
        # one C loop over the whole batch (rows are normalised there)
        u, flags = solver.batch(W, u_req, A, b, lo, hi)
        ok = flags == 0
    elif m == 1:
        u, ok = _one_input(u_req, An, bn, lo, hi, tol)
    elif k == 1 and diag and np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
        u, ok = _one_barrier(u_req, An[:, 0, :], bn[:, 0], lo, hi, np.diag(W), tol)
    else:
        u, ok = np.empty((N, m)), np.zeros(N, dtype=bool)
    bad = np.flatnonzero(~ok)
    if solver is not None and bad.size:
        # relax all infeasible problems in one more C call (slacks scaled as in QPFilter)
        ur, rel_ok, sl = _relaxed_batch(solver, flt, u_req[bad], An[bad], bn[bad])
        u[bad[rel_ok]] = ur[rel_ok]
        status[bad[rel_ok]] = 1
        slack[bad[rel_ok]] = sl[rel_ok]
        bad = bad[~rel_ok]
    for i in bad:  # what is left (no compiler, or uncertified): one by one
        res = flt.solve(u_req[i], A[i], b[i])
        u[i] = res.u
        status[i] = 0 if res.status == "optimal" else (1 if res.status == "relaxed" else 2)
        slack[i] = res.slack
    return BatchResult(u, status, slack)
