"""Batched CBF-QP filter for vector environments: one call filters ``N`` actions with the filter's backend.

:func:`solve_batch` honours the :class:`~shields.qp.QPFilter`'s backend, in this order:

0. **one input** (``m = 1``) with the ``"native"`` backend and numba installed (the ``fast`` extra):
   one compiled call over the batch that repeats the C solver's arithmetic where it ends after at
   most one active constraint (the common case: the same answers bit for bit, the single-env
   filter's included); every other problem (infeasible, degenerate, a vanished row) goes on to the
   paths below;
1. **the backend's batch path**, if it has one (``"native"``: one C loop over the batch);
2. otherwise **two exact closed forms** in numpy, valid whatever the backend:

   * **one input** (``m = 1``): ``A u ≤ b`` and the box intersect to an interval ``[lo, hi]``; the QP
     solution is ``clip(u_req, lo, hi)`` for any weight;
   * **one barrier with a finite box and diagonal W**: the KKT conditions give
     ``u(λ) = clip(u_req − λ W⁻¹ a, u_low, u_high)`` with ``a·u(λ)`` piecewise linear and
     non-increasing in ``λ ≥ 0``; we sort its breakpoints and interpolate the root exactly;

3. everything left (other shapes without a batch path, infeasible problems, answers the batch path
   could not certify, requests too large for an unscaled solve) is solved one by one by
   :meth:`QPFilter.solve_general <shields.qp.QPFilter.solve_general>` — the single-env filter with its
   relaxation (:func:`shields.qp.relaxed_problem`) and rescaling: a Python loop over the affected
   environments, stated, not hidden; its cost per environment is that of a single solve.

Requests are saturated to the filter's request box first (:func:`shields.backends.base.request_box`),
as in the single-env filter; non-finite data raises ``ValueError`` (:func:`solve_batch`). Thread safety:
each call allocates its own buffers; one :class:`~shields.qp.QPFilter` may serve one thread at a time.
"""

from __future__ import annotations

import math

import numpy as np

try:  # the optional compiler (extra "fast"): the scalar-input closed form in one call
    import numba
except ImportError:  # pragma: no cover - exercised only without the extra
    numba = None  # type: ignore[assignment]

from shields.backends import STATUS_NAMES, Status
from shields.backends.base import REQUEST_MARGIN, request_box
from shields.inputs import all_finite
from shields.qp import ZERO_TOL, QPFilter, drop_vanished, real_array
from shields.typing import ArrayLike

__all__ = ["STATUS_NAMES", "BatchResult", "solve_batch", "solve_qp_batch"]

_OPTIMAL = Status.OPTIMAL.code
_STATUS_OBJECTS = STATUS_NAMES.astype(object)  # Python strings: what SyncVectorEnv collects from single envs
_ALL_OPTIMAL = [np.empty(0, dtype=object)]  # the last all-optimal status array built (copied out)


class BatchResult:
    """Filtered actions ``u (N, m)``, ``status`` codes (:attr:`Status.code`), ``slack (N,)``."""

    __slots__ = ("slack", "status", "u")

    def __init__(self, u: np.ndarray, status: np.ndarray, slack: np.ndarray) -> None:
        self.u, self.status, self.slack = u, status, slack

    @property
    def status_names(self) -> np.ndarray:
        """The status strings, an ``(N,)`` object array (``STATUS_NAMES[status]``, as Python strings: the
        dtype a ``SyncVectorEnv`` gives the single shields' ``shield_status``)."""
        if not self.status.any():  # all optimal (code 0): a copy of one cached array, no gather
            n = len(self.status)
            if len(_ALL_OPTIMAL[0]) != n:
                _ALL_OPTIMAL[0] = np.full(n, _STATUS_OBJECTS[_OPTIMAL], dtype=object)
            return _ALL_OPTIMAL[0].copy()
        return _STATUS_OBJECTS[self.status]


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


def _native_scalar_kernel(u_req, A, b, w, lo_box, hi_box, u_out, ok_out):  # pragma: no cover - compiled
    """The native backend's batch solve (``shields/c/se_qp.c``: ``se_qp_batch`` and the dual active-set
    ``se_qp_solve``) for one input, operation for operation, where it ends after at most one active
    constraint: rows scaled to unit norm, the request saturated to the request box, the unconstrained
    minimiser, the most violated constraint (if any) made active by one primal step, every constraint
    verified. ``ok_out`` is ``False`` for every other case (a vanished row with ``b < 0``, a request
    beyond ``2^26``, a second violated constraint, a failed verification): those rows take the
    backend's own call. So each answer is bit for bit the one the C solver gives."""
    big, tol = 1e29, 1e-10
    lo_on, hi_on = lo_box > -big, hi_box < big
    k = A.shape[1]
    cn = np.empty(k)
    dn = np.empty(k)
    if abs(w) < 1e-300:  # a singular G: the C solver's status 3
        for i in range(A.shape[0]):
            ok_out[i] = False
            u_out[i, 0] = 0.0
        return
    ginv = 1.0 / w
    for i in range(A.shape[0]):
        ok_out[i] = False
        u_out[i, 0] = 0.0
        kk, S, bad = 0, 1.0, False
        for j in range(k):
            a = A[i, j, 0]
            nr = math.sqrt(0.0 + a * a)
            if nr < 1e-12:
                if b[i, j] < 0:
                    bad = True
                continue
            cn[kk] = a / nr
            dn[kk] = b[i, j] / nr
            if abs(dn[kk]) > S:
                S = abs(dn[kk])
            kk += 1
        if bad:
            continue
        s = 1.0 if (lo_on and hi_on) else S
        if lo_on and abs(lo_box) > s:
            s = abs(lo_box)
        if hi_on and abs(hi_box) > s:
            s = abs(hi_box)
        rl = (lo_box if lo_on else 0.0) - REQUEST_MARGIN * s
        rh = (hi_box if hi_on else 0.0) + REQUEST_MARGIN * s
        v = u_req[i, 0]
        v = rl if v < rl else (rh if v > rh else v)
        if abs(v) > 67108864.0:
            continue
        qv = 0.0 - w * v
        z = 0.0 - ginv * qv
        act = -1
        for step in range(2):  # the most violated constraint; a second one: not this kernel's case
            p, worst = -1, -tol
            for j in range(kk):
                if step == 1 and j == act:
                    continue
                sl = (0.0 - cn[j] * z) - (-dn[j])
                if sl < worst:
                    worst, p = sl, j
            if lo_on and not (step == 1 and act == kk):
                sl = z - lo_box
                if sl < worst:
                    worst, p = sl, kk
            if hi_on and not (step == 1 and act == kk + 1):
                sl = (-z) - (-hi_box)
                if sl < worst:
                    worst, p = sl, kk + 1
            if p < 0 or step == 1:
                break
            if p < kk:
                cp, npv, cd = -dn[p], -cn[p], 0.0 - cn[p] * z
            elif p == kk:
                cp, npv, cd = lo_box, 1.0, z
            else:
                cp, npv, cd = -hi_box, -1.0, -z
            y = 0.0 + ginv * npv
            zn = 0.0 + y * npv
            yn = 0.0 + y * npv
            if zn <= 1e-12 * yn:
                zn = 0.0
            if not zn > 0.0:
                break
            t2 = -(cd - cp) / zn
            if not math.isfinite(t2):
                break
            z = z + t2 * y
            act = p
        if p >= 0:  # a constraint still violated (or a failed step): the backend's call
            continue
        good = True  # the C solver's final verification, active constraints included
        for j in range(kk):
            if (0.0 - cn[j] * z) - (-dn[j]) < -1e-9:
                good = False
        if lo_on and z - lo_box < -1e-9:
            good = False
        if hi_on and (-z) - (-hi_box) < -1e-9:
            good = False
        if good:
            ok_out[i] = True
            u_out[i, 0] = z


_native_scalar = None if numba is None else numba.njit(cache=True, nogil=True)(_native_scalar_kernel)


def _scalar_input(flt, u_req, A, b):
    """``(u (N, 1), ok (N,))``: the native backend's answers for one input where
    :func:`_native_scalar_kernel` reproduces them, ``ok`` ``False`` elsewhere (and everywhere for another
    backend or without numba: those rows take the paths below)."""
    n = u_req.shape[0]
    if _native_scalar is None or flt.backend.name != "native":
        return np.empty((n, 1)), np.zeros(n, dtype=bool)
    u = np.empty((n, 1))
    ok = np.empty(n, dtype=np.bool_)
    W = np.asarray(flt.W, dtype=float).reshape(-1)
    _native_scalar(u_req, A, b, float(W[0]), float(flt.u_low[0]), float(flt.u_high[0]), u, ok)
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


def _normalise(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows scaled to unit norm; a vanished row (norm < 1e-12) becomes ``0 ≤ b``, dropped (``0 ≤ 1``)
    when ``b ≥ −1e-9`` (:func:`shields.qp.drop_vanished`)."""
    norms = np.sqrt(np.einsum("ijk,ijk->ij", A, A))
    vanished = norms < 1e-12
    scale = np.where(vanished, 1.0, 1.0 / np.where(vanished, 1.0, norms))
    An = np.where(vanished[:, :, None], 0.0, A * scale[:, :, None])
    bn = b * scale
    return drop_vanished(norms, b, An, bn) if vanished.any() else (An, bn)


def _check(
    flt: QPFilter, u_req: ArrayLike, A: ArrayLike, b: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Real float arrays of shapes ``(N, m)``, ``(N, k, m)``, ``(N, k)``, all finite, or raise."""
    u_req, A, b = real_array(u_req, "u_req"), real_array(A, "A"), real_array(b, "b")
    if A.ndim != 3 or A.shape[2] != flt.m or u_req.shape != (A.shape[0], flt.m) or b.shape != A.shape[:2]:
        raise ValueError(
            f"expected u_req (N, {flt.m}), A (N, k, {flt.m}), b (N, k); got {u_req.shape}, {A.shape}, {b.shape}"
        )
    if all_finite(u_req) and all_finite(A) and all_finite(b):  # one sum each: the common case
        return u_req, A, b
    bad = ~(np.isfinite(u_req).all(axis=1) & np.isfinite(A).all(axis=(1, 2)) & np.isfinite(b).all(axis=1))
    if bad.any():
        raise ValueError(
            f"u_req, A and b must be finite; environments {np.flatnonzero(bad).tolist()} have NaN or inf "
            f"(u_req {u_req[bad].tolist()}, b {b[bad].tolist()})"
        )
    return u_req, A, b


def _batched(flt: QPFilter):
    """The batch solver for :meth:`QPFilter.relax`: the backend's batch path, the fallback where uncertified."""

    def solve(H, U, A, b, lb, ub):
        sol = flt.backend.solve_batch(H, U, A, b, lb, ub)
        X, ok = sol.x, sol.status == _OPTIMAL
        redo = np.flatnonzero(~ok)  # these problems are feasible by construction: any failure is numerical
        if redo.size:
            X[redo], ok[redo], _ = flt.solve_each(H, U[redo], A[redo], b[redo], lb, ub)
        return X, ok, -1

    return solve


def solve_batch(
    flt: QPFilter,
    u_req: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    tol: float = 1e-9,
) -> BatchResult:
    """Filter ``u_req (N, m)`` through ``A (N, k, m) u ≤ b (N, k)`` and ``flt``'s box and weights.

    Uses ``flt``'s backend (its batch path if it has one), the closed forms or per-env solves, as the
    module docstring says; ``tol`` is the feasibility tolerance of the closed forms (input units).
    Every environment gets the answer :meth:`QPFilter.solve <shields.qp.QPFilter.solve>` would give it
    (requests saturated to the same request box, the same relaxation).

    Raises:
        TypeError: non-real data. ValueError: wrong shapes, or NaN / inf anywhere in ``u_req``, ``A`` or
            ``b`` (the message lists the environments): nothing is filtered then, so the caller (the
            shield core, which validates its own inputs first) decides per environment.
    """
    u_req, A, b = _check(flt, u_req, A, b)
    N = A.shape[0]
    if A.shape[2] != 1 or not N:
        return _solve_rows(flt, u_req, A, b, tol)
    u, ok = _scalar_input(flt, u_req, A, b)  # step 0 of the module docstring
    status = np.zeros(N, dtype=np.int8)
    slack = np.zeros(N)
    if not ok.all():
        rest = np.flatnonzero(~ok)
        sub = _solve_rows(flt, u_req[rest], A[rest], b[rest], tol)
        u[rest], status[rest], slack[rest] = sub.u, sub.status, sub.slack
    return BatchResult(u, status, slack)


def _solve_rows(flt: QPFilter, u_req: np.ndarray, A: np.ndarray, b: np.ndarray, tol: float) -> BatchResult:
    """Steps 1–3 of the module docstring on checked data."""
    N, k, m = A.shape
    lo, hi = flt.u_low, flt.u_high
    status = np.zeros(N, dtype=np.int8)
    slack = np.zeros(N)
    W = flt.W
    backend = flt.backend
    if backend.supports_batch:
        sol = backend.solve_batch(W, u_req, A, b, lo, hi)  # rows normalised, requests saturated there
        u, ok = sol.x, sol.status == _OPTIMAL
        proved = np.flatnonzero(~ok & sol.certified)
        if proved.size:  # a vanished row with -1e-9 <= b < 0 holds (the C path says no): one by one
            tiny = np.sqrt(np.einsum("ijk,ijk->ij", A[proved], A[proved])) < 1e-12
            proved = proved[~np.any(tiny & (b[proved] < 0) & (b[proved] >= -ZERO_TOL), axis=1)]
        if proved.size:  # the relaxation of the single-env filter, batched
            An, bn = _normalise(A[proved], b[proved])
            R = np.clip(u_req[proved], *request_box(lo, hi, bn))
            ones = np.ones(proved.size, dtype=bool)
            u[proved], status[proved], viol, _ = flt.relax(R, An, bn, u[proved], ones, lo, hi, _batched(flt))
            slack[proved] = np.max(viol, axis=1, initial=0.0)
            ok[proved] = True
    else:
        An, bn = _normalise(A, b)
        r = np.clip(u_req, *request_box(lo, hi, bn))
        if m == 1:
            u, ok = _one_input(r, An, bn, lo, hi, tol)
        elif (
            k == 1
            and np.allclose(W, np.diag(np.diag(W)))
            and np.all(np.isfinite(lo))
            and np.all(np.isfinite(hi))
        ):
            u, ok = _one_barrier(r, An[:, 0, :], bn[:, 0], lo, hi, np.diag(W), tol)
        else:
            u, ok = np.empty((N, m)), np.zeros(N, dtype=bool)
    for i in np.flatnonzero(~ok):  # what is left (infeasible, uncertified): one by one, as a single env
        res = flt.solve_general(u_req[i], A[i], b[i])
        u[i] = res.u
        status[i] = res.status.code
        slack[i] = res.slack
    return BatchResult(u, status, slack)


#: The batched CBF-QP (:func:`solve_batch`) under a name of its own, distinct from the tractor-trailer's
#: batched MPC (:func:`safe_envs.tractor_trailer.mpc_batch.solve_mpc_batch`).
solve_qp_batch = solve_batch
