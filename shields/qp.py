"""The CBF quadratic program and its solver backends (SPEC §3; T eq. 3.44, 4.38).

    min_u  (u − u_req)ᵀ W (u − u_req)   s.t.   A u ≤ b,   u_low ≤ u ≤ u_high

Backends live behind a small registry (:data:`SOLVERS`, STYLE.md 6); each imports its package lazily and
says how to install it when missing. Their tolerances are set on purpose:

* ``"native"`` (what ``"auto"``, the default, picks when a C compiler exists) — our dense
  Goldfarb–Idnani dual active-set solver in C (:mod:`shields.native_qp`), called through one ctypes
  call on preallocated buffers; exact, and the fastest here because it has no wrapper overhead
  (``scripts/bench.py`` prints the comparison). Rare ill-conditioned cases it cannot certify are
  re-solved with daqp.
* ``"daqp"`` (``"auto"`` without a compiler) — dual active-set, exact to machine precision on these
  tiny dense problems; ≈ 5 µs per solve through its Python API.
* ``"quadprog"`` — Goldfarb–Idnani dual active-set; exact; infinite bounds are dropped before the call.
* ``"proxsuite"`` — ProxQP (dense). With default settings its stopping test ignores the duality gap and
  reports ``SOLVED`` far from the optimum on many CBF problems, so we set ``check_duality_gap=True``,
  ``eps_abs = eps_duality_gap_abs = eps_duality_gap_rel = 1e-9``, ``eps_rel = 0`` and
  ``eps_primal_inf = 1e-14`` (fewer false "infeasible" answers). It is 10–20× slower than daqp here.
* ``"qpsolvers:<name>"`` — any solver through :func:`qpsolvers.solve_qp` (adds its wrapper overhead).

Rows are scaled to unit norm before the solve, so feasibility tolerances are in input units.

Infeasibility (SPEC §3): when ``A u ≤ b`` and the box have no common point, the barrier rows are
relaxed with one slack each, ``A u − s ≤ b, s ≥ 0``, penalised by ``slack_penalty · ‖s‖²`` (status
``"relaxed"``, slack reported). If even that fails (numerical trouble only: the relaxed problem is always
feasible for a non-empty box), the requested action clipped to the box is returned with status
``"infeasible"`` — never silently.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["SOLVERS", "FilterResult", "QPFilter", "available_solvers", "make_solver"]

_INF = 1e30


@dataclass
class FilterResult:
    """Result of one CBF-QP filter call (STYLE.md 7).

    Attributes:
        u: the filtered action, shape ``(m,)``.
        status: ``"optimal"``, ``"relaxed"`` (slack used) or ``"infeasible"`` (fallback used).
        slack: largest slack used on a barrier row (input units after row scaling); 0 if optimal.
        solve_time_s: wall time of the solve(s), seconds.
        iterations: solver iterations (when the backend reports them, else -1).
    """

    u: np.ndarray
    status: str
    slack: float = 0.0
    solve_time_s: float = 0.0
    iterations: int = -1
    slacks: np.ndarray = field(default_factory=lambda: np.zeros(0))


# --------------------------------------------------------------------------- backends
# A backend solves  min ½ zᵀ H z + qᵀ z  s.t.  A z ≤ b,  lb ≤ z ≤ ub  and returns (z, ok, iters),
# ok=False meaning infeasible or failed.
Backend = Callable[..., tuple[np.ndarray, bool, int]]


def _missing(package: str, extra: str) -> ImportError:
    return ImportError(
        f"solver backend needs the '{package}' package: pip install {package} "
        f"(or pip install 'safe-envs[{extra}]')"
    )


def _daqp_backend() -> Backend:
    try:
        import daqp
    except ImportError as exc:  # pragma: no cover - daqp is a core dependency
        raise _missing("daqp", "solvers") from exc

    solve = daqp.solve

    def run(H, q, A, b, lb, ub):
        n = H.shape[0]
        bu = np.concatenate([np.minimum(ub, _INF), b])
        bl = np.concatenate([np.maximum(lb, -_INF), np.full(b.shape[0], -_INF)])
        sense = np.zeros(bu.shape[0], dtype=np.int32)
        z, _, flag, info = solve(H, q, A if A.size else np.zeros((0, n)), bu, bl, sense)
        return np.asarray(z), flag == 1, int(info.get("iterations", -1))

    return run


def _quadprog_backend() -> Backend:
    try:
        import quadprog
    except ImportError as exc:
        raise _missing("quadprog", "solvers") from exc

    def run(H, q, A, b, lb, ub):
        n = H.shape[0]
        eye = np.eye(n)
        rows, rhs = [-A], [-b]  # quadprog: Cᵀ z ≥ c
        fin_u, fin_l = np.isfinite(ub), np.isfinite(lb)
        if fin_u.any():
            rows.append(-eye[fin_u])
            rhs.append(-ub[fin_u])
        if fin_l.any():
            rows.append(eye[fin_l])
            rhs.append(lb[fin_l])
        C = np.vstack(rows)
        try:
            z, _, _, iters, _, _ = quadprog.solve_qp(H, -q, C.T.copy(), np.concatenate(rhs), 0)
        except ValueError:
            return np.zeros(n), False, -1
        return z, True, int(iters[0])

    return run


def _proxsuite_backend() -> Backend:
    try:
        from proxsuite import proxqp
    except ImportError as exc:
        raise _missing("proxsuite", "solvers") from exc

    def run(H, q, A, b, lb, ub):
        n, m = H.shape[0], A.shape[0]
        C = np.vstack([A, np.eye(n)])
        lo = np.concatenate([np.full(m, -_INF), np.maximum(lb, -_INF)])
        hi = np.concatenate([b, np.minimum(ub, _INF)])
        qp = proxqp.dense.QP(n, 0, m + n)
        s = qp.settings
        s.eps_abs = 1e-9
        s.eps_rel = 0.0
        s.check_duality_gap = True
        s.eps_duality_gap_abs = 1e-9
        s.eps_duality_gap_rel = 1e-9
        s.eps_primal_inf = 1e-14
        s.max_iter = 10_000
        s.verbose = False
        qp.init(H, q, None, None, C, lo, hi)
        qp.solve()
        ok = qp.results.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED
        return np.array(qp.results.x), ok, int(qp.results.info.iter)

    return run


def _qpsolvers_backend(name: str) -> Backend:
    try:
        import qpsolvers
    except ImportError as exc:
        raise _missing("qpsolvers", "solvers") from exc
    if name not in qpsolvers.available_solvers:
        raise ValueError(
            f"qpsolvers solver {name!r} is not installed; available: {sorted(qpsolvers.available_solvers)}"
        )

    def run(H, q, A, b, lb, ub):
        z = qpsolvers.solve_qp(H, q, A if A.size else None, b if b.size else None, lb=lb, ub=ub, solver=name)
        if z is None:
            return np.zeros(H.shape[0]), False, -1
        return np.asarray(z), True, -1

    return run


def _native_backend() -> Backend:
    from shields.native_qp import native_qp

    solver = native_qp()
    if solver is None:
        raise ImportError("the 'native' QP backend needs a C compiler (set CC or install gcc/clang)")
    solve = solver.solve

    def run(H, q, A, b, lb, ub):
        z, flag, iters = solve(H, q, A, b, lb, ub)
        return z, flag == 0, iters

    return run


SOLVERS: dict[str, Callable[[], Backend]] = {
    "native": _native_backend,
    "daqp": _daqp_backend,
    "quadprog": _quadprog_backend,
    "proxsuite": _proxsuite_backend,
}


def available_solvers() -> list[str]:
    """Names accepted by :func:`make_solver` whose packages import here."""
    names = []
    for name, factory in SOLVERS.items():
        try:
            factory()
        except ImportError:
            continue
        names.append(name)
    try:
        import qpsolvers

        names += [f"qpsolvers:{s}" for s in sorted(qpsolvers.available_solvers)]
    except ImportError:
        pass
    return names


def resolve_solver(name: str) -> str:
    """``"auto"`` → ``"native"`` where a C compiler is available, else ``"daqp"``; others unchanged."""
    if not isinstance(name, str):
        raise TypeError(f"solver must be a string name, got {type(name).__name__}")
    if name != "auto":
        return name
    from shields.native_qp import native_qp

    return "native" if native_qp() is not None else "daqp"


def make_solver(name: str) -> Backend:
    """Return the backend called ``name`` (``"native"``, ``"daqp"``, ``"quadprog"``, ``"proxsuite"``,
    ``"qpsolvers:…"``, or ``"auto"``)."""
    name = resolve_solver(name)
    if name.startswith("qpsolvers:"):
        return _qpsolvers_backend(name.split(":", 1)[1])
    if name not in SOLVERS:
        raise ValueError(
            f"unknown solver {name!r}; choose 'auto', one of {sorted(SOLVERS)} or 'qpsolvers:<name>'"
        )
    return SOLVERS[name]()


# --------------------------------------------------------------------------- the filter
class QPFilter:
    """Solves the CBF-QP for a fixed input dimension and box (SPEC §3).

    Args:
        u_low, u_high: input bounds, shape ``(m,)``.
        weights: ``W`` as a vector (diagonal) or an ``(m, m)`` SPD matrix; default identity.
        solver: backend name (see module docstring).
        slack_penalty: weight of ``‖s‖²`` in the relaxed problem, relative to ``max(W)``.
    """

    def __init__(
        self,
        u_low,
        u_high,
        weights=None,
        solver: str = "auto",
        slack_penalty: float = 1e6,
    ) -> None:
        self.u_low = np.asarray(u_low, dtype=float).reshape(-1)
        self.u_high = np.asarray(u_high, dtype=float).reshape(-1)
        m = self.u_low.size
        if self.u_high.shape != (m,):
            raise ValueError(f"u_high must have shape ({m},), got {self.u_high.shape}")
        if np.any(self.u_low > self.u_high):
            raise ValueError(f"u_low must be <= u_high, got {self.u_low} and {self.u_high}")
        if weights is None:
            W = np.eye(m)
        else:
            W = np.asarray(weights, dtype=float)
            if W.shape == (m,):
                W = np.diag(W)
            if W.shape != (m, m):
                raise ValueError(f"weights must have shape ({m},) or ({m}, {m}), got {W.shape}")
            if not np.allclose(W, W.T) or np.linalg.eigvalsh(W).min() <= 0:
                raise ValueError("weights must be symmetric positive definite")
        if not (np.isfinite(slack_penalty) and slack_penalty > 0):
            raise ValueError(f"slack_penalty must be a positive number, got {slack_penalty!r}")
        self.m = m
        self.W = W
        self.solver_name = resolve_solver(solver)
        self._solve = make_solver(self.solver_name)
        self._backup = make_solver("daqp") if self.solver_name == "native" else None
        self._prepared: dict[int, object] = {}
        self.slack_penalty = float(slack_penalty)

    def solve(self, u_req: np.ndarray, A: np.ndarray, b: np.ndarray) -> FilterResult:
        """Filter ``u_req`` through ``A u ≤ b`` and the box. ``A`` is ``(k, m)``, ``b`` is ``(k,)``."""
        t0 = time.perf_counter()
        if self.solver_name == "native":
            fast = self._prepared.get(A.shape[0])
            if fast is None:
                from shields.native_qp import native_qp

                fast = self._prepared[A.shape[0]] = native_qp().prepare(
                    self.W, self.u_low, self.u_high, A.shape[0]
                )
            z, flag = fast(u_req, A, b)
            if flag == 0:
                return FilterResult(z.copy(), "optimal", 0.0, time.perf_counter() - t0)
            if flag != 1:  # iteration limit / ill-conditioned active set: ask daqp instead
                return self._solve_with(self._backup, u_req, A, b, t0)
        return self._solve_with(self._solve, u_req, A, b, t0)

    def _solve_with(self, backend: Backend, u_req, A, b, t0: float) -> FilterResult:
        W, m = self.W, self.m
        norms = np.sqrt(np.einsum("ij,ij->i", A, A))
        scale = 1.0 / np.maximum(norms, 1e-12)
        An = A * scale[:, None]
        bn = b * scale
        q = -(W @ u_req)
        z, ok, iters = backend(W, q, An, bn, self.u_low, self.u_high)
        if ok:
            return FilterResult(z, "optimal", 0.0, time.perf_counter() - t0, iters)
        # Relaxed problem, slacks scaled so the Hessian stays well conditioned:
        # ρ‖s‖² with s = c σ, c = sqrt(w̄/ρ), becomes w̄‖σ‖²;  A u − c σ ≤ b,  σ ≥ 0.
        k = An.shape[0]
        wbar = float(np.max(np.abs(W)))
        c = np.sqrt(1.0 / self.slack_penalty)
        H = np.zeros((m + k, m + k))
        H[:m, :m] = W
        H[m:, m:] = wbar * np.eye(k)
        qq = np.concatenate([q, np.zeros(k)])
        AA = np.hstack([An, -c * np.eye(k)])
        lb = np.concatenate([self.u_low, np.zeros(k)])
        ub = np.concatenate([self.u_high, np.full(k, np.inf)])
        z, ok, it2 = backend(H, qq, AA, bn, lb, ub)
        if not ok and self._backup is not None:
            z, ok, it2 = self._backup(H, qq, AA, bn, lb, ub)
        dt = time.perf_counter() - t0
        if ok:
            slacks = np.maximum(c * z[m:], 0.0)
            return FilterResult(z[:m], "relaxed", float(slacks.max()), dt, iters + it2, slacks)
        u = np.clip(u_req, self.u_low, self.u_high)
        viol = np.maximum(An @ u - bn, 0.0)
        return FilterResult(u, "infeasible", float(viol.max(initial=0.0)), dt, -1, viol)
