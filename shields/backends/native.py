"""``"native"``: our dense dual active-set QP solver in C, for single problems and whole batches.

The solver (``shields/c/se_qp.c``, shipped as package data) is the dual method of Goldfarb & Idnani
(Math. Programming 27, 1983): start from the unconstrained minimiser ``−G⁻¹ q``, add the most violated
constraint, take primal/dual steps and drop constraints whose multiplier would turn negative, until every
constraint holds. It is exact (a finite active-set method: the answer satisfies the KKT conditions to
rounding error) and, for the tiny dense problems of a CBF filter (a handful of inputs, tens of rows),
needs only O(n³) work per iteration, recomputed rather than updated, for robustness. Rows are scaled to
unit norm inside the batch entry point, so its feasibility tolerance (1e-10) is in input units.

Why a solver of our own: calling daqp (or any solver) through Python costs tens of µs per problem (daqp
20–23 µs against this solver's 3.0–3.9 µs in one run of ``safe-envs-bench --sections shield``, README's
solver table); a vector env of N = 1024 copies would pay that N times in a Python loop. Here the loop
over the batch runs in C (:meth:`NativeBackend.solve_batch`), and single problems avoid the wrapper too
(:meth:`NativeBackend.prepare`: one ctypes call on preallocated buffers). The code is compiled once with
the system C compiler through :func:`shields.codegen.load_library`; without a compiler the backend is
unavailable. Answers it cannot certify (iteration limit, singular or inaccurate active set: rare,
ill-conditioned cases) are re-solved by its fallback, daqp.

Requests are saturated to :func:`~shields.backends.base.request_box` inside the C batch entry point (the
prepared path uses it too); a request that is non-finite, or still above 2^26 in magnitude after
saturation (an infinite box), is not solved there: the filter's general path raises or rescales.

Concurrency: the compiled library is shared, but every call (and every prepared solver) has its own work
buffers, so distinct filters may solve in parallel threads (ctypes releases the GIL during the call).

Options: ``max_iter`` (int, default 0 = automatic ``10 (k + 2n) + 50``): the active-set iteration
limit; hitting it returns an uncertified answer (the filter asks daqp, then reports ``solver_error``).
Each iteration costs O(n³ + (k + n) n), so a call is bounded in time. The tolerances are fixed in the C
source.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache

import numpy as np

from shields.backends.base import (
    BatchSolution,
    PreparedSolve,
    QPBackend,
    QPSolution,
    Status,
)
from shields.codegen import load_library, package_source

__all__ = ["SOURCE_FILE", "NativeBackend", "NativeQP", "native_qp"]

SOURCE_FILE = "se_qp.c"

# The C solver's return flags -> (Status code, certified). The only place these flags are read.
# 0 optimal, 1 infeasible (proved), 2 iteration limit, 3 singular G or active set, 4 inaccurate,
# 5 non-finite input, 6 request too large for the unscaled solve (batch entry point only).
_FLAG_STATUS = np.array([Status.OPTIMAL.code] + [Status.INFEASIBLE.code] * 6, dtype=np.int8)
_FLAG_CERTIFIED = np.array([True, True, False, False, False, False, False])


def _work(n: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Fresh C work buffers for ``n`` variables and ``k`` rows (never shared between calls)."""
    m = k + 2 * n
    return np.zeros(5 * n * n + 4 * n + 3 * m + 8), np.zeros(m + 8, dtype=np.int32)


def _solution(z: np.ndarray, flag: int, iterations: int) -> QPSolution:
    status = Status.from_code(int(_FLAG_STATUS[flag]))
    return QPSolution(z, status, iterations, bool(_FLAG_CERTIFIED[flag]))


class NativeQP:
    """ctypes front-end of the compiled solver: ``solve`` (one problem), ``batch`` and :meth:`prepare`.

    Stateless apart from the library handle: every call allocates its own work buffers.
    """

    #: The C entry points it binds: a cached library without them is marked bad and recompiled.
    SYMBOLS = ("se_qp_solve", "se_qp_batch")

    def __init__(self, lib: ctypes.CDLL) -> None:
        self._solve = lib.se_qp_solve
        self._solve.restype = ctypes.c_int
        self._solve.argtypes = [ctypes.c_int, ctypes.c_int] + [ctypes.c_void_p] * 10 + [ctypes.c_int]
        self._batch = lib.se_qp_batch
        self._batch.restype = None
        self._batch.argtypes = (
            [ctypes.c_longlong, ctypes.c_int, ctypes.c_int] + [ctypes.c_void_p] * 11 + [ctypes.c_int]
        )

    def solve(self, G, q, C, d, lo, hi, max_iter: int = 0) -> tuple[np.ndarray, int, int]:
        """Solve one problem (rows of ``C`` already scaled); returns ``(z, flag, iterations)``."""
        n, k = G.shape[0], C.shape[0]
        work, iwork = _work(n, k)
        it = np.zeros(1, dtype=np.int32)
        arrs = [np.ascontiguousarray(a, dtype=float) for a in (G, q, C, d, lo, hi)]
        z = np.empty(n)
        ptrs = [a.ctypes.data for a in arrs]
        flag = self._solve(
            n, k, *ptrs, z.ctypes.data, work.ctypes.data, iwork.ctypes.data, it.ctypes.data, max_iter
        )
        return z, int(flag), int(it[0])

    def batch(self, G, U, C, D, lo, hi, max_iter: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Solve ``N`` problems ``min ½ (z−u)ᵀG(z−u)``: ``U (N, n)``, ``C (N, k, n)``, ``D (N, k)``.

        Rows are normalised and requests saturated inside; returns ``(Z, flags)``.
        """
        N, k, n = C.shape
        work, iwork = _work(n, k)
        G, U, C, D = (np.ascontiguousarray(a, dtype=float) for a in (G, U, C, D))
        lo, hi = (np.ascontiguousarray(a, dtype=float) for a in (lo, hi))
        Z = np.empty((N, n))
        flags = np.empty(N, dtype=np.int32)
        cn = np.empty((k + 1) * (n + 1) + 2 * n)
        arrs = (G, U, C, D, lo, hi, Z, flags, cn, work, iwork)
        self._batch(N, n, k, *[a.ctypes.data for a in arrs], max_iter)
        return Z, flags

    def prepare(self, G, lo, hi, k: int, max_iter: int = 0) -> PreparedSolve:
        """A fast single-problem solver with ``G``, the box and the row count ``k`` fixed.

        The returned ``solve(u_req, A, b)`` copies its inputs into its own preallocated buffers and
        makes one C call (the batch entry point with ``N = 1``: rows normalised, request saturated
        there); it returns the reused ``z`` buffer when the answer is optimal, else ``None``. One
        prepared solver must not be called from two threads at once (its buffers are its own).
        """
        n = G.shape[0]
        G = np.ascontiguousarray(G, dtype=float)
        lo = np.ascontiguousarray(lo, dtype=float)
        hi = np.ascontiguousarray(hi, dtype=float)
        ubuf, abuf, bbuf = np.zeros(n), np.zeros((k, n)), np.zeros(k)
        z = np.zeros(n)
        flag = np.zeros(1, dtype=np.int32)
        cn = np.zeros((k + 1) * (n + 1) + 2 * n)
        work, iwork = _work(n, k)
        keep = (G, ubuf, abuf, bbuf, lo, hi, z, flag, cn, work, iwork)
        # the same C function without argtypes, called with ready ctypes values: ≈ 1 µs less per call
        address = ctypes.cast(self._batch, ctypes.c_void_p).value
        assert address is not None
        fn = type(self._batch)(address)
        fn.restype = None
        ptrs = [ctypes.c_void_p(a.ctypes.data) for a in keep]
        args = (ctypes.c_longlong(1), ctypes.c_int(n), ctypes.c_int(k), *ptrs, ctypes.c_int(max_iter))

        def solve(u_req, A, b, _keep=(keep, self)):
            ubuf[:] = u_req
            abuf[:] = A
            bbuf[:] = b
            fn(*args)
            return z if flag[0] == 0 else None

        return solve


@lru_cache(maxsize=1)
def native_qp() -> NativeQP | None:
    """The compiled solver, or ``None`` when no C compiler is available."""
    lib = load_library(package_source(SOURCE_FILE), "se_qp", symbols=NativeQP.SYMBOLS)
    return None if lib is None else NativeQP(lib)


class NativeBackend(QPBackend):
    """The C dual active-set solver (module docstring); batch and prepared paths; fallback daqp."""

    name = "native"
    fallback = "daqp"
    supports_batch = True
    default_options = {"max_iter": 0}

    def __init__(self, **options) -> None:
        super().__init__(**options)
        qp = native_qp()
        assert qp is not None  # check_available passed
        self._qp = qp
        self._max_iter = int(self.options["max_iter"])

    @classmethod
    def check_available(cls) -> None:
        if native_qp() is None:
            raise ImportError(
                "the 'native' QP backend needs a C compiler: set CC or install gcc/clang "
                "(and leave SAFE_ENVS_CODEGEN unset)"
            )

    def solve(self, H, q, A, b, lb, ub) -> QPSolution:
        z, flag, iterations = self._qp.solve(H, q, A, b, lb, ub, self._max_iter)
        return _solution(z, flag, iterations)

    def prepare(self, W, lb, ub, k: int) -> PreparedSolve:
        return self._qp.prepare(W, lb, ub, k, self._max_iter)

    def solve_batch(self, H, U, A, b, lb, ub) -> BatchSolution:
        Z, flags = self._qp.batch(H, U, A, b, lb, ub, self._max_iter)
        return BatchSolution(Z, _FLAG_STATUS[flags], _FLAG_CERTIFIED[flags])
