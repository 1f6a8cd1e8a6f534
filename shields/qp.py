"""The CBF quadratic program and its filter (T eq. 3.44, 4.38)::

    min_u  (u − u_req)ᵀ W (u − u_req)   s.t.   A u ≤ b,   u_low ≤ u ≤ u_high

:class:`QPFilter` solves it with any backend of :mod:`shields.backends` (one protocol, one registry:
``"native"``, ``"daqp"``, ``"quadprog"``, ``"proxsuite"``, ``"qpsolvers:<name>"``; ``"auto"`` = native
with a C compiler, else daqp). Each backend's module documents its tolerances, options and iteration /
time limits. The filter uses the backend's prepared fast path when it offers one, and asks the backend's
declared fallback (native → daqp) whenever an answer comes back uncertified. Rows are scaled to unit norm
before the solve, so feasibility tolerances are in input units. A *vanished* row (``‖A_i‖ < 1e-12``: the
input does not act on it) is not scaled: with ``b_i ≥ −1e-9`` (an absolute tolerance in the row's own
units) it holds and is dropped, with ``b_i < −1e-9`` it is infeasible (relaxed, :func:`drop_vanished`).

Invalid data: ``u_req``, ``A``, ``b`` must be real (int or float; bool, str, complex, object raise
``TypeError``), of shapes ``(m,)``, ``(k, m)``, ``(k,)`` and finite: a NaN or inf anywhere raises
``ValueError`` naming the array and the entries. Nothing non-finite is ever solved.

Huge requests: the request is first saturated to the *request box* ``[u_low − K s, u_high + K s]``
(:func:`~shields.backends.base.request_box`: ``K = 1024``, ``s = max(1, |bounds|)`` for a finite box;
for an input with an infinite bound ``s = max(1, |finite bound|, max |b_i|)`` over the unit rows, the
infinite bound counting as 0, so a free input saturates at ``±K s``).
Within it the answer is the exact projection above; a request beyond it is treated as the nearest point
of that box, so every backend sees bounded data and gives the same answer. With one input (and for any
request whose projection does not depend on how far out it lies, e.g. a diagonal ``W`` with the answer at
the box) this is the projection of the raw request; with several inputs and a non-diagonal ``W`` (or
rows coupling the inputs) a request far outside can get a different, still feasible and safe, answer
than the projection of the raw request. A saturated request still above 2^26 in magnitude (an infinite
bound) is solved in ``u / σ`` for a power of two ``σ``: exact scaling, no overflow.

Infeasibility (lexicographic, request-independent safety): when ``A u ≤ b`` and the box have no common
point, (1) the least violation inside the box is found, ``s* = argmin ‖s‖²`` over ``A u − s ≤ b,
s ≥ 0``, box (:func:`relaxed_problem`, independent of the request), then (2) the closest action to the
request among those that reach it (the QP with ``b + s*``). With ``priorities`` (tiers, e.g. the
:attr:`~shields.model.Barrier.priority` of each barrier) step (1) is lexicographic over the tiers,
highest first (:mod:`shields.relaxation`): a lower tier never costs a higher one any violation. Status ``"relaxed"``; ``slack`` and
``slacks`` are the row violations of the returned action. A larger request can never buy a larger
violation. If a backend fails or hits its limit (and its fallback too), the status is ``"solver_error"``:
``u`` is then the relaxation's answer when the relaxation succeeded (verified rows: ``slacks``), else the
less violating of the box-clipped request and the solver's last iterate — not certified safe, and the
status says so (``slacks`` reports its violations). ``"optimal"`` is never reported for anything else.

Concurrency and copies: a :class:`QPFilter` holds its own prepared buffers; use one filter per thread
(distinct filters never share a mutable buffer, and the native solver releases the GIL). A filter
pickles, cloudpickles and deep-copies (backends by name and options; prepared paths are rebuilt).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from numbers import Real
from typing import Any

import numpy as np

from shields.backends import (
    BACKENDS,
    STATUS_NAMES,
    PreparedSolve,
    QPBackend,
    Status,
    available_backends,
    get_backend,
    resolve_name,
)
from shields.backends.base import request_box
from shields.relaxation import (
    RETRY_ROOM,
    ROUND_ROOM,
    RelaxedQP,
    relaxed_problem,
    tier_rows,
    tiered_least_violation,
    total_iterations,
)
from shields.typing import ArrayLike, FloatArray

__all__ = [
    "SOLVERS",
    "STATUS_NAMES",
    "FilterResult",
    "QPFilter",
    "RelaxedQP",
    "Status",
    "available_solvers",
    "get_backend",
    "make_solver",
    "relaxed_problem",
]

SOLVERS = BACKENDS
"""The backend registry (name → :class:`~shields.backends.QPBackend` class), read-only."""

available_solvers = available_backends
make_solver = get_backend

_OPTIMAL, _RELAXED, _INFEASIBLE = Status.OPTIMAL, Status.RELAXED, Status.INFEASIBLE


@dataclass
class FilterResult:
    """Result of one CBF-QP filter call.

    Attributes:
        u: the filtered action, shape ``(m,)``.
        status: :class:`Status`: ``"optimal"``, ``"relaxed"`` (least violation, then closest) or
            ``"solver_error"`` (a backend failed; see the module docstring for ``u``).
        slack: largest row violation of ``u`` (input units after row scaling); 0 if optimal.
        solve_time_s: wall time of the solve(s), seconds.
        iterations: solver iterations (when the backend reports them, else -1).
        slacks: per-row violations of ``u`` (relaxed, solver_error); empty if optimal.
    """

    u: np.ndarray
    status: Status
    slack: float = 0.0
    solve_time_s: float = 0.0
    iterations: int = -1
    slacks: np.ndarray = field(default_factory=lambda: np.zeros(0))


def real_array(x: Any, name: str) -> np.ndarray:
    """``x`` as a float array; bool, str, complex, object, datetime data raise ``TypeError`` naming
    ``name`` (the single and the batched filter's input check)."""
    a = np.asarray(x)
    if a.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be real numbers (int or float), got dtype {a.dtype}: {x!r}")
    return a.astype(float, copy=False)


def _scale(r: np.ndarray) -> float:
    """A power of two ``σ ≥ max|r| / 2^26`` (1 for moderate requests): the filter solves in ``u / σ``.

    ``r`` is saturated to the request box, which scales with the bounds and rows, so ``u / σ``, the
    bounds and the rows all shrink together and the solvers' tolerances stay relative.
    """
    big = max(map(abs, r.tolist()), default=0.0)
    return 1.0 if big <= _BIG else float(2.0 ** np.frexp(big)[1])


_ZERO_ROW = 1e-12  # a row of norm below this is a vanished row (the input does not act on it)
ZERO_TOL = 1e-9
"""Absolute tolerance on ``b`` of a vanished row: ``b ≥ −ZERO_TOL`` holds (module docstring)."""
_TOL = 1e-9  # row tolerance (input units, relative to max(1, |b|)) of a certified violation
_BIG = 2.0**26  # the native batch entry point's bound for an unscaled request (shields/c/se_qp.c)
_ERROR = Status.SOLVER_ERROR
_F8 = np.dtype(float)
_SUM = np.add.reduce
_NO_SLACKS = np.zeros(0)  # the (read-only, empty) slacks of every optimal answer of the fast path
_NO_SLACKS.flags.writeable = False


class QPFilter:
    """Solves the CBF-QP for a fixed input dimension and box.

    Args:
        u_low, u_high: input bounds, shape ``(m,)`` (``±inf`` allowed, NaN not).
        weights: ``W`` as a vector (diagonal) or an ``(m, m)`` symmetric positive definite matrix, finite;
            default identity.
        solver: a backend name (see :mod:`shields.backends`; ``"auto"`` by default) or a
            :class:`~shields.backends.QPBackend` instance.
        slack_penalty: ``ρ`` of :func:`relaxed_problem`: the least-violation stage weighs ``‖s‖²``
            ``ρ`` times more than its regularisation; a finite number > 0.
        solver_options: options of the named backend (its module documents them; unknown keys raise
            ``TypeError``). Not allowed together with a backend instance.
        priorities: one int per row, the rows' tiers in the relaxation (higher = kept first;
            :mod:`shields.relaxation`), e.g. :attr:`SafetyModel.priorities
            <shields.safety_model.SafetyModel.priorities>`; then every call must pass that many rows.
            ``None`` or a single tier: one least violation over all rows.

    Attributes:
        backend: the :class:`~shields.backends.QPBackend` used; ``fallback``: its declared fallback
            backend (or ``None``); ``solver_name``: ``backend.name``.

    Raises:
        TypeError: non-numeric bounds or weights, a bad ``solver`` or ``solver_options``.
        ValueError: bounds of the wrong shape, NaN or crossing; weights not finite, not symmetric or not
            positive definite; a bad ``slack_penalty``.
    """

    def __init__(
        self,
        u_low: Any,
        u_high: Any,
        weights: Any = None,
        solver: str | QPBackend = "auto",
        slack_penalty: float = 1e6,
        solver_options: dict[str, Any] | None = None,
        priorities: Sequence[int] | None = None,
    ) -> None:
        self.u_low = real_array(u_low, "u_low").reshape(-1)
        self.u_high = real_array(u_high, "u_high").reshape(-1)
        m = self.u_low.size
        if self.u_high.shape != (m,):
            raise ValueError(f"u_high must have shape ({m},), got {self.u_high.shape}")
        if np.isnan(self.u_low).any() or np.isnan(self.u_high).any():
            raise ValueError(f"u_low and u_high must not be NaN, got {self.u_low} and {self.u_high}")
        if np.any(self.u_low > self.u_high):
            raise ValueError(f"u_low must be <= u_high, got {self.u_low} and {self.u_high}")
        W: np.ndarray
        if weights is None:
            W = np.eye(m)
        else:
            W = real_array(weights, "weights")
            if W.shape == (m,):
                W = np.diag(W)
            if W.shape != (m, m):
                raise ValueError(f"weights must have shape ({m},) or ({m}, {m}), got {W.shape}")
            if not np.isfinite(W).all():
                raise ValueError(f"weights must be finite, got {weights!r}")
            if not np.allclose(W, W.T, rtol=1e-12, atol=0.0):
                raise ValueError(f"weights must be symmetric, got {weights!r}")
            W = 0.5 * (W + W.T)  # exact for a symmetric W
            if np.linalg.eigvalsh(W).min() <= 0:
                raise ValueError(f"weights must be positive definite, got {weights!r}")
        if isinstance(slack_penalty, bool) or not isinstance(slack_penalty, Real):
            raise TypeError(f"slack_penalty must be a number, got {slack_penalty!r}")
        if not (np.isfinite(slack_penalty) and slack_penalty > 0):
            raise ValueError(f"slack_penalty must be a finite number > 0, got {slack_penalty!r}")
        if solver_options is not None and not isinstance(solver_options, dict):
            raise TypeError(f"solver_options must be a dict or None, got {type(solver_options).__name__}")
        if isinstance(solver, QPBackend):
            if solver_options:
                raise TypeError("solver_options cannot be combined with a QPBackend instance: configure it")
            self.backend: QPBackend = solver
        else:
            self.backend = get_backend(resolve_name(solver), **(solver_options or {}))
        self.fallback: QPBackend | None = None
        if self.backend.fallback is not None:
            try:
                self.fallback = get_backend(self.backend.fallback)
            except ImportError:  # pragma: no cover - daqp, native's fallback, is a core dependency
                pass
        self.m: int = m
        self.W: np.ndarray = W
        self.solver_name = self.backend.name
        self.slack_penalty: float = float(slack_penalty)
        self._shape: tuple[int, ...] = (m,)
        finite = bool(np.isfinite(self.u_low).all() and np.isfinite(self.u_high).all())
        # a finite box fixes its request box (request_box: the rows only matter for infinite bounds)
        self._request_box: tuple[np.ndarray, np.ndarray] | None = (
            request_box(self.u_low, self.u_high) if finite else None
        )
        self._prepared: dict[tuple[int, ...], PreparedSolve | None] = {}
        #: the rows of each tier, highest first (``None``: one tier); :func:`shields.relaxation.tier_rows`
        self.tiers: tuple[np.ndarray, ...] | None = tier_rows(priorities)

    def __getstate__(self) -> dict[str, Any]:
        """Pickle / deepcopy without the prepared fast paths (ctypes buffers): rebuilt on first use."""
        state = self.__dict__.copy()
        state["_prepared"] = {}
        return state

    def solve(self, u_req: np.ndarray, A: np.ndarray, b: np.ndarray) -> FilterResult:
        """Filter ``u_req (m,)`` through ``A u ≤ b`` and the box. ``A`` is ``(k, m)``, ``b`` is ``(k,)``.

        Raises:
            TypeError: non-real data. ValueError: wrong shapes, or a NaN / inf in ``u_req``, ``A`` or ``b``
                (the message says which and where).
        """
        t0 = time.perf_counter()
        try:  # the fast path takes float64 arrays of the shapes it was prepared for, nothing else
            fast = self._prepared[A.shape]
            if not (
                u_req.dtype is _F8 is A.dtype is b.dtype
                and u_req.shape == self._shape
                and b.shape == A.shape[:1]
            ):
                fast = None
        except KeyError:
            fast = self._prepare(u_req, A, b)
        except AttributeError:
            fast = None
        if fast is not None:
            z = fast(u_req, A, b)
            if z is not None:
                return FilterResult(z.copy(), _OPTIMAL, 0.0, time.perf_counter() - t0, -1, _NO_SLACKS)
        return self.solve_general(u_req, A, b, t0)

    def _prepare(self, u_req: FloatArray, A: FloatArray, b: FloatArray) -> PreparedSolve | None:
        """The backend's prepared solver for ``A``'s shape (cached), or ``None`` (general path)."""
        shape: tuple[int, ...] = tuple(getattr(A, "shape", ()))
        if len(shape) != 2 or shape[1] != self.m:
            return None
        fast = self._prepared[shape] = self.backend.prepare(self.W, self.u_low, self.u_high, shape[0])
        if not (
            u_req.dtype is _F8 is A.dtype is b.dtype and u_req.shape == self._shape and b.shape == shape[:1]
        ):
            return None
        return fast

    def check(
        self, u_req: ArrayLike, A: ArrayLike, b: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(u_req, A, b)`` as float arrays of shapes ``(m,)``, ``(k, m)``, ``(k,)``, all finite, or raise."""
        if not (type(u_req) is np.ndarray and u_req.dtype is _F8):
            u_req = real_array(u_req, "u_req")
        if not (type(A) is np.ndarray and A.dtype is _F8):
            A = real_array(A, "A")
        if not (type(b) is np.ndarray and b.dtype is _F8):
            b = real_array(b, "b")
        if u_req.shape != self._shape or A.ndim != 2 or A.shape[1] != self.m or b.shape != A.shape[:1]:
            raise ValueError(
                f"expected u_req ({self.m},), A (k, {self.m}), b (k,); got {u_req.shape}, {A.shape}, {b.shape}"
            )
        total = float(_SUM(u_req)) + float(_SUM(A, axis=None)) + float(_SUM(b))
        if math.isfinite(total):
            return u_req, A, b  # every entry finite (a sum beyond 1.8e308 is checked entry by entry below)
        for name, v in (("u_req", u_req), ("A", A), ("b", b)):
            if not np.isfinite(v).all():
                where = np.argwhere(~np.isfinite(v)).tolist()
                raise ValueError(f"{name} must be finite, got non-finite entries at {where}: {v!r}")
        return u_req, A, b

    def solve_general(
        self, u_req: ArrayLike, A: ArrayLike, b: ArrayLike, t0: float | None = None
    ) -> FilterResult:
        """:meth:`solve` without the prepared fast path (rows scaled here, relaxation when infeasible)."""
        if t0 is None:
            t0 = time.perf_counter()
        u_req, A, b = self.check(u_req, A, b)
        norms = np.sqrt(np.einsum("ij,ij->i", A, A))
        scale = 1.0 / np.maximum(norms, _ZERO_ROW)
        An = A * scale[:, None]
        bn = b * scale
        if norms.min(initial=1.0) < _ZERO_ROW:  # vanished rows: 0 ≤ b holds within ZERO_TOL (dropped)
            An, bn = drop_vanished(norms, b, An, bn)
        lo, hi = self.u_low, self.u_high
        rlo, rhi = self._request_box or request_box(lo, hi, bn)
        r = np.minimum(np.maximum(u_req, rlo), rhi)  # np.clip, without its Python overhead
        sigma = _scale(r)
        if sigma != 1.0:  # exact (a power of two): solve for u / σ
            r, bn, lo, hi = r / sigma, bn / sigma, lo / sigma, hi / sigma
        u, status, slacks, its = self._solve_rows(r, An, bn, lo, hi)
        if sigma != 1.0:
            u, slacks = u * sigma, slacks * sigma
        dt = time.perf_counter() - t0
        if status is _OPTIMAL:
            return FilterResult(u, _OPTIMAL, 0.0, dt, its)
        return FilterResult(u, status, float(slacks.max(initial=0.0)), dt, its, slacks)

    def _backend_solve(self, *problem: np.ndarray, feasible: bool = False) -> tuple[Any, int]:
        """One backend problem, asking the fallback when the answer is uncertified (or, for a problem
        ``feasible`` by construction, whenever it is not optimal); ``(solution, its)``."""
        sol = self.backend.solve(*problem)
        its = sol.iterations
        if sol.status is not _OPTIMAL and (feasible or not sol.certified) and self.fallback is not None:
            sol = self.fallback.solve(*problem)
            its = total_iterations(its, sol.iterations)
        return sol, its

    def _solve_rows(self, r, An, bn, lo, hi) -> tuple[np.ndarray, Status, np.ndarray, int]:
        """The filter on unit rows and a saturated request: ``(u, status, row slacks, iterations)``."""
        W = self.W
        sol, its = self._backend_solve(W, -(W @ r), An, bn, lo, hi)
        if sol.status is _OPTIMAL:  # inexact backends apply the box exactly themselves (violation)
            return sol.x, _OPTIMAL, np.zeros(0), its
        x0 = sol.x if sol.x.shape == r.shape else np.clip(r, lo, hi)
        certified = np.array([sol.certified])
        u, codes, slacks, its_r = self.relax(
            r[None], An[None], bn[None], x0[None], certified, lo, hi, self.solve_each
        )
        return u[0], Status.from_code(int(codes[0])), slacks[0], total_iterations(its, its_r)

    def solve_each(self, H, U, A, b, lb, ub) -> tuple[np.ndarray, np.ndarray, int]:
        """``N`` feasible backend problems ``min ½ (z − U_i)ᵀH(z − U_i)`` (the relaxation's), one by one:
        ``(X, optimal, iterations)``; an "infeasible" answer is a solver failure here (fallback asked).
        Public: the batched solve (:func:`shields.batch.solve_batch`) re-solves its uncertified rows with
        it."""
        X, ok, its = np.zeros(U.shape), np.zeros(U.shape[0], dtype=bool), -1
        for i in range(U.shape[0]):
            sol, it = self._backend_solve(H, -(H @ U[i]), A[i], b[i], lb, ub, feasible=True)
            ok[i], its = sol.status is _OPTIMAL, total_iterations(its, it)
            if sol.x.shape == X[i].shape:
                X[i] = sol.x
        return X, ok, its

    def relax(
        self,
        R: np.ndarray,
        An: np.ndarray,
        bn: np.ndarray,
        X0: np.ndarray,
        certified: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        solve: Any,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """The lexicographic relaxation of ``N`` QPs the backend could not solve (single and batch paths).

        (1) the least violation of the unit rows inside the box, whatever the request
        (:func:`relaxed_problem`, then once more regularised towards its own answer; by tiers,
        :func:`~shields.relaxation.tiered_least_violation`, when the filter has :attr:`tiers`); (2) the closest action to the request ``R_i`` among those that reach
        it: the QP again with ``b = bn + s*`` (stage 1's answer satisfies it). A larger request can
        therefore never buy a larger violation. ``X0``: the backends' last iterates, ``certified``: whether
        their failure was a proof of infeasibility; ``solve(H, U, A, b, lb, ub) -> (X, optimal,
        iterations)`` solves ``N`` backend problems. Returns ``(u (N, m), status codes (N,), row
        violations of u (N, k), iterations)``: ``relaxed``, or ``solver_error`` when a backend failed
        (then ``u`` is stage 1's answer, else the less violating of the box-clipped request and iterate).
        """
        W, m = self.W, self.m
        N = R.shape[0]
        if self.tiers is not None:  # by tiers, highest first (shields.relaxation)
            if sum(t.size for t in self.tiers) != An.shape[-2]:
                raise ValueError(
                    f"the filter's priorities cover {sum(t.size for t in self.tiers)} rows, "
                    f"the problem has {An.shape[-2]}"
                )
            u1, s1, ok1, its1 = tiered_least_violation(
                W, An, bn, lo, hi, self.slack_penalty, self.tiers, solve
            )
        else:
            rel = relaxed_problem(W, An, lo, hi, self.slack_penalty)
            center = np.broadcast_to(rel.center, (N, rel.center.size))
            X1, ok1, its1 = solve(rel.H, center, rel.A, bn, rel.lb, rel.ub)
            # one proximal step (regularised towards stage 1's own answer): the O(1/ρ) bias of the least
            # violation becomes O(1/ρ²); still independent of the request
            prox = center.copy()
            prox[:, :m] = np.where(ok1[:, None], X1[:, :m], prox[:, :m])
            X1p, ok1p, its1p = solve(rel.H, prox, rel.A, bn, rel.lb, rel.ub)
            X1 = np.where((ok1 & ok1p)[:, None], X1p, X1)
            its1 = total_iterations(its1, its1p)
            u1 = np.clip(X1[:, :m], lo, hi)
            s1 = np.maximum(np.einsum("nkm,nm->nk", An, u1) - bn, 0.0)
        # infeasible: proved by the backend, or by a certified least violation above the row tolerance
        proved = certified | np.any(s1 > _TOL * np.maximum(1.0, np.abs(bn)), axis=1)
        room = np.maximum(1.0, np.abs(bn) + s1)
        X2, ok2, its2 = solve(W, R, An, bn + s1 + ROUND_ROOM * room, lo, hi)  # u1 satisfies these rows
        redo = np.flatnonzero(ok1 & ~ok2)  # e.g. a degenerate vertex: retry with room for the solver
        if redo.size:
            X2[redo], ok2[redo], _ = solve(W, R[redo], An[redo], (bn + s1 + RETRY_ROOM * room)[redo], lo, hi)
        u = np.where(ok2[:, None], np.clip(X2, lo, hi), u1)  # the box is hard: no solver tolerance on it
        status = np.where(ok1 & ok2 & proved, _RELAXED.code, _ERROR.code).astype(np.int8)
        for i in np.flatnonzero(~ok1):  # numerical failure only: the box always contains a point
            cands = [np.clip(R[i], lo, hi), np.clip(X0[i], lo, hi)]
            worst = [float(np.max(An[i] @ c - bn[i], initial=0.0)) for c in cands]
            u[i] = cands[int(np.argmin(worst))]
        slacks = np.maximum(np.einsum("nkm,nm->nk", An, u) - bn, 0.0)
        return u, status, slacks, total_iterations(its1, its2)


def drop_vanished(
    norms: np.ndarray, b: np.ndarray, An: np.ndarray, bn: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Unit rows ``(An, bn)`` with the vanished rows (``norms < 1e-12``) that hold dropped.

    A vanished row ``a·u ≤ b`` does not see the input; with ``b ≥ −1e-9`` (absolute, the row's own
    units) it holds and becomes ``0 ≤ 1`` (never active, violation 0); with ``b < −1e-9`` it is left
    as scaled before (``1e12 b``: infeasible, relaxed). Works on one ``(k, m)`` or a batch ``(N, k, m)``.
    """
    drop = (norms < _ZERO_ROW) & (b >= -ZERO_TOL)
    return np.where(drop[..., None], 0.0, An), np.where(drop, 1.0, bn)
