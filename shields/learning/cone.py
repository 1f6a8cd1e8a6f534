"""The chance-constrained safety filter as a second-order cone program (T ch. 5; Castañeda et al. 2021).

With a Gaussian (or merely mean/variance-known) residual ``Δ = [φ0, φ]·ū`` on a barrier's
highest-order condition, the chance constraint ``P(ψ_r ≥ 0) ≥ 1 − δ`` is enforced as
``ψ̂_r + μ − β σ ≥ 0``; both ``ψ̂_r + μ`` and ``σ`` are functions of ``ū = [1; u]``, so it is the cone::

    aᵀ ū − β ‖Lᵀ ū‖ ≥ 0,      a = [b, −A] + mean (nominal row ``A u ≤ b`` plus posterior mean),
                              L Lᵀ = posterior covariance of [φ0, φ]

The filter is ``min ‖u − u_req‖²_W`` s.t. one cone per barrier and the box ``u_low ≤ u ≤ u_high``
(:func:`solve_cone_filter`). Each constraint function ``g(u) = aᵀū − β‖Lᵀū‖`` is concave, so:

* **one input** (``m = 1``) and only hard rows: the feasible set of each cone is an interval whose ends
  are roots of the quadratic ``(aᵀū)² − β² ūᵀ L Lᵀ ū``; the filter is the projection of the request on
  the intersection of these intervals with the box (closed form, no solver);
* **several inputs**, or soft rows: a Clarabel conic solver, kept between calls (its data is updated in
  place; it is rebuilt only when the problem's shape changes). cvxpy serves only as the tests' oracle.

**Feasibility** (:func:`feasibility`): the *feasibility margin* is ``t* = max_{u ∈ box} min_i g_i(u)``
over the hard rows, in the units of the condition (e.g. m/s): the set is non-empty iff ``t* ≥ 0``, and
``t*`` says by how much (``−t*`` is the least achievable worst-row violation when it is negative).

**Relaxation** (lexicographic, as :mod:`shields.qp`): when the hard cones and the box have no common
point the filter (1) finds ``t* < 0`` and (2) returns the action closest to the request among those
whose every hard row is violated by at most ``−t*``. Status ``relaxed``, ``slack`` the largest hard-row
violation of the returned action. β is never lowered. Soft rows (e.g. a CLF cone, T ch. 6) carry a slack
``s ≥ 0`` penalised by ``soft_penalty · s²`` and never make a problem infeasible.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from shields.backends import Status
from shields.backends.base import request_box
from shields.learning.interval import g1 as _g1
from shields.learning.interval import intersect as _intersect
from shields.learning.interval import margin_1d as _margin_1d
from shields.learning.interval import quad as _quad
from shields.typing import ArrayLike, FloatArray

__all__ = [
    "ConeBatch",
    "ConeConstraint",
    "ConeFilter",
    "ConeSolution",
    "ConeStep",
    "ConicFilter",
    "feasibility",
    "solve_cone_filter",
]


@dataclass(frozen=True)
class ConeConstraint:
    """One chance constraint ``aᵀū − β‖Lᵀū‖ ≥ 0`` over ``ū = [1; u]``.

    Attributes:
        a: ``(m + 1,)``: the nominal condition's row ``[b, −A]`` plus the posterior mean of ``[φ0, φ]``.
        L: ``(m + 1, r)``: factor of the posterior covariance, ``σ(ū) = ‖Lᵀū‖``.
        beta: the multiplier ``β ≥ 0`` (e.g. ``Φ⁻¹(1 − δ)`` or Cantelli's ``√((1 − δ)/δ)``).
        name: label (the barrier's name).
        soft: a soft row gets a slack penalised in the objective (it never blocks).
    """

    a: np.ndarray
    L: np.ndarray
    beta: float
    name: str = ""
    soft: bool = False

    def __post_init__(self) -> None:
        a = np.asarray(self.a, dtype=float).reshape(-1)
        L = np.asarray(self.L, dtype=float)
        if L.ndim == 1:
            L = L.reshape(-1, 1)
        if L.ndim != 2 or L.shape[0] != a.size or a.size < 2:
            raise ValueError(
                f"cone {self.name!r}: a must have m + 1 >= 2 entries and L shape (m + 1, r), "
                f"got a {a.shape} and L {np.shape(self.L)}"
            )
        if not (np.isfinite(a).all() and np.isfinite(L).all()):
            raise ValueError(f"cone {self.name!r}: a and L must be finite, got a={a}, L={L}")
        if not (math.isfinite(self.beta) and self.beta >= 0):
            raise ValueError(f"cone {self.name!r}: beta must be a finite number >= 0, got {self.beta!r}")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "L", L)
        object.__setattr__(self, "beta", float(self.beta))

    @classmethod
    def unchecked(
        cls, a: np.ndarray, L: np.ndarray, beta: float, name: str = "", soft: bool = False
    ) -> ConeConstraint:
        """Build without validation (the shields' per-step path): ``a`` a float ``(m + 1,)`` array, ``L``
        a float ``(m + 1, r)`` array, both finite, ``beta >= 0`` — the caller guarantees it."""
        c = object.__new__(cls)
        for key, val in (("a", a), ("L", L), ("beta", beta), ("name", name), ("soft", soft)):
            object.__setattr__(c, key, val)
        return c

    def value(self, u: np.ndarray) -> float:
        """``g(u) = aᵀū − β‖Lᵀū‖`` (``≥ 0``: satisfied), in the condition's units."""
        ub = np.concatenate([[1.0], np.asarray(u, dtype=float).reshape(-1)])
        return float(self.a @ ub - self.beta * np.linalg.norm(self.L.T @ ub))


@dataclass
class ConeSolution:
    """Result of :func:`solve_cone_filter`.

    Attributes:
        u: the filtered input ``(m,)``.
        status: ``optimal``, ``relaxed`` (hard cones ∩ box empty: least worst-row violation, then the
            closest action) or ``solver_error`` (the conic solver failed, also with the hard rows alone:
            ``u`` is the hard rows' max-min point if that solve succeeded, else the box-clipped
            request; not certified). A failure with soft rows is retried on the hard rows alone.
        slack: largest hard-row violation ``max(0, −g_i(u))`` of ``u``; 0 when optimal.
        margins: ``g_i(u)`` of every constraint, in input order.
        feasibility_margin: ``max_{u∈box} min_hard g_i(u)`` (NaN when not computed; ``inf`` when
            unbounded, e.g. with an infinite box).
        soft_slack: slack of each soft row (0 for hard rows).
        solve_time_s: wall time, s.
    """

    u: np.ndarray
    status: Status
    slack: float
    margins: np.ndarray
    feasibility_margin: float = math.nan
    soft_slack: np.ndarray = field(default_factory=lambda: np.zeros(0))
    solve_time_s: float = 0.0


# ----------------------------------------------------------------------------- one input
def _solve_1d(
    u_req: np.ndarray, cons: list[ConeConstraint], lo: float, hi: float, want_margin: bool
) -> ConeSolution:
    t0 = time.perf_counter()
    r = float(u_req[0])
    qs = [_quad(c) for c in cons]
    iv = _intersect(qs, lo, hi)
    margin = math.nan
    if iv is not None:
        u = min(max(r, iv[0]), iv[1])
        status = Status.OPTIMAL
        if want_margin:
            margin = max(_margin_1d(qs, lo, hi)[0], 0.0)
    else:
        margin, u = _margin_1d(qs, lo, hi)
        margin = min(margin, 0.0)
        iv = _intersect(qs, lo, hi, shift=margin * (1.0 + 1e-9) - 1e-12)
        if iv is not None:
            u = min(max(r, iv[0]), iv[1])
        status = Status.RELAXED
    margins = np.array([_g1(q, u) for q in qs])
    slack = max(0.0, -float(margins.min())) if status is Status.RELAXED else 0.0
    return ConeSolution(
        np.array([u]), status, slack, margins, margin, np.zeros(len(cons)), time.perf_counter() - t0
    )


# ----------------------------------------------------------------------------- several inputs
def _csc_triu(P: np.ndarray) -> sp.csc_matrix:
    """The upper triangle of ``P`` as CSC with every entry stored (Clarabel reads ``P``'s upper part)."""
    n = P.shape[0]
    indices = np.concatenate([np.arange(j + 1) for j in range(n)]) if n else np.zeros(0, int)
    indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
    data = np.concatenate([P[: j + 1, j] for j in range(n)]) if n else np.zeros(0)
    return sp.csc_matrix((data.astype(float), indices, indptr), shape=(n, n))


def _csc_dense(M: np.ndarray) -> sp.csc_matrix:
    """``M`` as CSC with every entry stored (explicit zeros keep the sparsity fixed for updates)."""
    rows, cols = M.shape
    indices = np.tile(np.arange(rows), cols)
    indptr = np.arange(0, rows * cols + 1, rows)
    return sp.csc_matrix((M.ravel(order="F").astype(float), indices, indptr), shape=(rows, cols))


class ConicFilter:
    """A persistent Clarabel solver for the cone filter (several inputs, or soft rows).

    One instance keeps up to two Clarabel problems — the filter (``u`` and the soft slacks) and the
    margin problem (``u`` and ``t``) — and updates their data in place between calls; a problem is
    rebuilt only when its shape (inputs, cone sizes, soft pattern, finite box entries) changes.
    Tolerances: Clarabel's defaults (1e-8 feasibility and gap), no presolve (data updates need it off).
    """

    def __init__(self, soft_penalty: float = 1e4, settings: dict[str, Any] | None = None) -> None:
        import clarabel  # optional at import time of the package; it is a core dependency of learning

        self._cl = clarabel
        self.soft_penalty = float(soft_penalty)
        self._settings = dict(settings or {})
        self._cache: dict[tuple, Any] = {}

    def _new_settings(self) -> Any:
        s = self._cl.DefaultSettings()
        s.verbose = False
        s.presolve_enable = False
        s.max_threads = 1
        for key, val in self._settings.items():
            if not hasattr(s, key):
                raise TypeError(f"unknown Clarabel setting {key!r}")
            setattr(s, key, val)
        return s

    def _build(self, cons, lo, hi, W, u_req, kind: str, shift: float):
        m = lo.size
        soft = [i for i, c in enumerate(cons) if c.soft] if kind == "filter" else []
        use = [c for c in cons if not (kind == "margin" and c.soft)]
        nx = m + (len(soft) if kind == "filter" else 1)
        blocks, b, cones = [], [], []
        for i, c in enumerate(use):
            r = c.L.shape[1]
            blk = np.zeros((1 + r, nx))
            blk[0, :m] = -c.a[1:]
            blk[1:, :m] = -c.beta * c.L[1:].T
            if kind == "filter" and c.soft:
                blk[0, m + soft.index(i)] = -1.0
            if kind == "margin":
                blk[0, m] = 1.0
            blocks.append(blk)
            b += [c.a[0] - (shift if kind == "filter" and not c.soft else 0.0), *(c.beta * c.L[0])]
            cones.append(self._cl.SecondOrderConeT(1 + r))
        fin_hi, fin_lo = np.flatnonzero(np.isfinite(hi)), np.flatnonzero(np.isfinite(lo))
        lin = []
        for j in fin_hi:
            row = np.zeros(nx)
            row[j] = 1.0
            lin.append(row)
            b.append(hi[j])
        for j in fin_lo:
            row = np.zeros(nx)
            row[j] = -1.0
            lin.append(row)
            b.append(-lo[j])
        for k in range(nx - m if kind == "filter" else 0):
            row = np.zeros(nx)
            row[m + k] = -1.0
            lin.append(row)
            b.append(0.0)
        if lin:
            blocks.append(np.array(lin))
            cones.append(self._cl.NonnegativeConeT(len(lin)))
        A = np.vstack(blocks)
        P = np.zeros((nx, nx))
        q = np.zeros(nx)
        if kind == "filter":
            P[:m, :m] = 2.0 * W
            q[:m] = -2.0 * W @ u_req
            for k in range(nx - m):
                P[m + k, m + k] = 2.0 * self.soft_penalty
        else:
            q[m] = -1.0
        key = (kind, m, nx, tuple(c.L.shape[1] for c in use), tuple(fin_hi), tuple(fin_lo), tuple(soft))
        return key, P, q, A, np.array(b, dtype=float), cones

    def _run(self, cons, lo, hi, W, u_req, kind: str, shift: float = 0.0):
        key, P, q, A, b, cones = self._build(cons, lo, hi, W, u_req, kind, shift)
        solver = self._cache.get(key)
        if solver is None:
            solver = self._cl.DefaultSolver(_csc_triu(P), q, _csc_dense(A), b, cones, self._new_settings())
            self._cache[key] = solver
        else:
            solver.update(P=_csc_triu(P).data, q=q, A=A.ravel(order="F"), b=b)
        sol = solver.solve()
        return sol, np.asarray(sol.x, dtype=float), str(sol.status)

    def margin(self, cons, lo, hi) -> tuple[float, np.ndarray | None]:
        """``(t*, u*)`` of the hard rows over the box (``inf`` if unbounded, ``nan`` on failure)."""
        m = lo.size
        if not any(not c.soft for c in cons):
            return math.inf, None
        _, x, status = self._run(cons, lo, hi, np.eye(m), np.zeros(m), "margin")
        if status in ("Solved", "AlmostSolved"):
            return float(x[m]), x[:m]
        if status in ("DualInfeasible", "AlmostDualInfeasible"):
            return math.inf, None
        return math.nan, None

    def solve(self, u_req, cons, lo, hi, W, want_margin: bool) -> ConeSolution:
        """The filter (see :func:`solve_cone_filter`) with this solver's persistent problems."""
        t0 = time.perf_counter()
        m = lo.size
        soft_idx = [i for i, c in enumerate(cons) if c.soft]
        _, x, status = self._run(cons, lo, hi, W, u_req, "filter")
        margin = math.nan
        st = Status.OPTIMAL
        if status not in ("Solved", "AlmostSolved"):
            margin, _ = self.margin(cons, lo, hi)
            if math.isfinite(margin) and margin < 0:
                _, x, status = self._run(cons, lo, hi, W, u_req, "filter", shift=margin * (1 + 1e-7) - 1e-9)
                st = Status.RELAXED if status in ("Solved", "AlmostSolved") else Status.SOLVER_ERROR
            else:
                st = Status.SOLVER_ERROR
        elif want_margin:
            margin = self.margin(cons, lo, hi)[0]
        if st is Status.SOLVER_ERROR and soft_idx and len(soft_idx) < len(cons):
            # the solver failed with the soft rows (e.g. Clarabel's false "PrimalInfeasible" on badly
            # scaled soft cones): the hard rows alone decide; soft rows then report their violation
            hard_cons = [c for c in cons if not c.soft]
            sub = (
                _solve_1d(u_req, hard_cons, float(lo[0]), float(hi[0]), want_margin)
                if m == 1
                else self.solve(u_req, hard_cons, lo, hi, W, want_margin)
            )
            if sub.status is not Status.SOLVER_ERROR:
                margins = np.array([c.value(sub.u) for c in cons])
                soft_slack = np.zeros(len(cons))
                soft_slack[soft_idx] = np.maximum(-margins[soft_idx], 0.0)
                return ConeSolution(
                    sub.u,
                    sub.status,
                    sub.slack,
                    margins,
                    sub.feasibility_margin,
                    soft_slack,
                    time.perf_counter() - t0,
                )
        if st is Status.SOLVER_ERROR:
            # not certified: the max-min point of the hard rows where the solver found it, never the
            # raw request if anything better is known
            ustar = self.margin(cons, lo, hi)[1]
            x = np.clip(u_req, lo, hi) if ustar is None else ustar
        u = np.clip(x[:m], lo, hi)
        margins = np.array([c.value(u) for c in cons])
        soft_slack = np.zeros(len(cons))
        if st is not Status.SOLVER_ERROR and soft_idx:
            soft_slack[soft_idx] = np.maximum(x[m : m + len(soft_idx)], 0.0)
        hard = [g for g, c in zip(margins, cons, strict=True) if not c.soft]
        slack = max(0.0, -min(hard)) if hard and st is not Status.OPTIMAL else 0.0
        return ConeSolution(u, st, slack, margins, margin, soft_slack, time.perf_counter() - t0)


# ----------------------------------------------------------------------------- public entry points
def _check_box(u_low: Any, u_high: Any) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(u_low, dtype=float).reshape(-1)
    hi = np.asarray(u_high, dtype=float).reshape(-1)
    if lo.shape != hi.shape or np.any(lo > hi) or np.isnan(lo).any() or np.isnan(hi).any():
        raise ValueError(f"u_low, u_high must be equal-length bounds with u_low <= u_high, got {lo}, {hi}")
    return lo, hi


def _weights(W: Any, m: int) -> np.ndarray:
    if W is None:
        return np.eye(m)
    Wa = np.asarray(W, dtype=float)
    Wa = np.diag(Wa.reshape(-1)) if Wa.ndim <= 1 else Wa
    if (
        Wa.shape != (m, m)
        or not np.all(np.isfinite(Wa))
        or np.any(np.linalg.eigvalsh(0.5 * (Wa + Wa.T)) <= 0)
    ):
        raise ValueError(
            f"W must be a positive vector of length {m} or a positive definite ({m}, {m}) matrix, got {W!r}"
        )
    return 0.5 * (Wa + Wa.T)


def feasibility(constraints: list[ConeConstraint], u_low: Any, u_high: Any) -> tuple[bool, float]:
    """Whether the hard cones intersect the box, and the feasibility margin ``t*``.

    ``t* = max_{u ∈ box} min_i g_i(u)`` over the hard rows (condition units); feasible iff ``t* ≥ 0``.
    One input: the exact interval test (the margin by grid refinement, ``u*`` to ``box/4096``);
    several inputs: one Clarabel SOCP (``max t`` s.t. ``g_i(u) ≥ t``, box). Soft rows are ignored.
    """
    lo, hi = _check_box(u_low, u_high)
    hard = [c for c in constraints if not c.soft]
    for c in hard:
        if c.a.size != lo.size + 1:
            raise ValueError(f"cone {c.name!r} has {c.a.size - 1} inputs, the box {lo.size}")
    if not hard:
        return True, math.inf
    if lo.size == 1:
        qs = [_quad(c) for c in hard]
        ok = _intersect(qs, float(lo[0]), float(hi[0])) is not None
        t = _margin_1d(qs, float(lo[0]), float(hi[0]))[0]
        return ok, (max(t, 0.0) if ok else min(t, 0.0))
    t, _ = ConicFilter().margin(hard, lo, hi)
    return bool(t >= 0), t


def solve_cone_filter(
    u_req: ArrayLike,
    W: Any,
    constraints: list[ConeConstraint],
    u_low: Any,
    u_high: Any,
    *,
    solver: ConicFilter | None = None,
    margin: bool = True,
) -> ConeSolution:
    """``min ‖u − u_req‖²_W`` s.t. ``g_i(u) ≥ 0`` for every cone and ``u_low ≤ u ≤ u_high``.

    Args:
        u_req: requested input ``(m,)``.
        W: weight: ``None`` (identity), a positive vector (diagonal) or a positive definite matrix.
            Irrelevant for one input (the answer is the projection on an interval).
        constraints: the cones (:class:`ConeConstraint`, all with ``m + 1`` entries).
        u_low, u_high: box (entries may be infinite).
        solver: a :class:`ConicFilter` to reuse between calls (several inputs or soft rows); a new
            one is made if ``None`` (slower: the solver is then built every call).
        margin: also compute the feasibility margin when the problem is feasible (it is always
            computed when it is not). For several inputs this is a second SOCP.

    Returns:
        a :class:`ConeSolution`. One input with hard rows only: closed form (no solver).
    """
    lo, hi = _check_box(u_low, u_high)
    m = lo.size
    u = np.asarray(u_req, dtype=float).reshape(-1)
    if u.size != m or not np.all(np.isfinite(u)):
        raise ValueError(f"u_req must be {m} finite numbers, got {u_req!r}")
    for c in constraints:
        if c.a.size != m + 1:
            raise ValueError(f"cone {c.name!r} has {c.a.size - 1} inputs, the box {m}")
    if m == 1 and not any(c.soft for c in constraints):
        return _solve_1d(u, list(constraints), float(lo[0]), float(hi[0]), margin)
    return (solver or ConicFilter()).solve(u, list(constraints), lo, hi, _weights(W, m), margin)


# ----------------------------------------------------------------------------- the filter strategy
@dataclass
class ConeStep:
    """One state's answer of a cone filter (:class:`shields.filters.FilterStep`): ``u (m,)``, ``status``,
    ``slack`` and ``info``, the values of the filter's own info keys."""

    u: np.ndarray
    status: Status
    slack: float
    info: dict[str, Any]


@dataclass
class ConeBatch:
    """``N`` states' answers (:class:`shields.filters.BatchStep`): ``u (N, m)``, ``status (N,)``
    (:class:`Status`), ``slack (N,)`` and ``info`` (``(N, ...)`` arrays per key)."""

    u: np.ndarray
    status: list[Status]
    slack: np.ndarray
    info: dict[str, Any]

    @property
    def status_names(self) -> np.ndarray:
        """The status strings, an ``(N,)`` object array of Python strings (as the QP's batch)."""
        return np.array([s.value for s in self.status], dtype=object)


def saturated(u_req: np.ndarray, lo: np.ndarray, hi: np.ndarray, box: Any, A: Any, b: Any) -> np.ndarray:
    """The request saturated to the request box of :func:`shields.backends.base.request_box`
    (``box``: that of a finite box, computed once; ``None``: from the unit rows ``A``, ``b``), so a
    request of any magnitude (1e16, 1e300) reaches the cone solver at the problem's own scale; inside
    that box the filter is exact, beyond it the request is projected as if it lay on the box's face, as
    the QP does (``docs/shields.md``)."""
    if box is None:
        norms = np.sqrt(np.einsum("ij,ij->i", A, A))
        box = request_box(lo, hi, b / np.maximum(norms, 1e-12))
    return np.minimum(np.maximum(u_req, box[0]), box[1])


def stack_steps(steps: list[ConeStep], m: int) -> ConeBatch:
    """The answers of ``N`` single solves as one :class:`ConeBatch` (info keys stacked)."""
    n = len(steps)
    u = np.empty((n, m))
    slack = np.empty(n)
    for i, st in enumerate(steps):
        u[i], slack[i] = st.u, st.slack
    keys = steps[0].info.keys() if steps else ()
    info = {key: np.array([st.info[key] for st in steps]) for key in keys}
    return ConeBatch(u, [st.status for st in steps], slack, info)


class ConeFilter:
    """The chance-constrained cone filter of a learned residual as a :class:`shields.filters.Filter`.

    At the nominal rows ``A u ≤ b`` the core built (with its margin), each barrier's condition plus the
    predictor's residual ``Δ = [φ0, φ]·ū`` becomes the cone ``aᵀū − β‖Lᵀū‖ ≥ 0`` with
    ``a = [b, −A] + mean`` (T ch. 5; Castañeda et al. 2021), solved by :func:`solve_cone_filter` (closed
    form for one input, a persistent Clarabel problem otherwise).

    Args:
        u_low, u_high: the input box (the core's: action space ∩ model bounds).
        W: weight of ``‖u − u_req‖²_W`` (``None``: identity).
        predictor: ``predict(x, p) -> (mean (rows, m+1), L (rows, m+1, r))``; ``None``: the nominal rows
            alone (the filter is then the CBF-QP).
        beta: the multiplier ``β ≥ 0``.
        names: the barrier names (one per row).
        soft_penalty: weight of soft rows' slack (several inputs; :class:`ConicFilter`).
        feasibility_margin: compute the margin ``t*`` also for feasible steps (a second SOCP for
            several inputs).

    Info keys (:attr:`info_keys`): ``shield_feasibility_margin`` (``max_{u∈box} min_i g_i(u)``,
    condition units; NaN when not computed or on the invalid-data path), ``shield_residual_mean`` and
    ``shield_residual_std`` (per barrier, at the applied input). :attr:`timings` keeps the last solve's
    breakdown (``predict``, ``cones``, ``solve``; seconds).

    A residual predictor that returns NaN or inf raises ``ValueError`` naming it: that is a fault of
    the model, not of the data the shield read.
    """

    info_keys: tuple[str, ...] = ("shield_feasibility_margin", "shield_residual_mean", "shield_residual_std")

    def __init__(
        self,
        u_low: Any,
        u_high: Any,
        W: Any,
        predictor: Any,
        beta: float,
        names: tuple[str, ...],
        *,
        soft_penalty: float = 1e4,
        feasibility_margin: bool = True,
    ) -> None:
        self.u_low, self.u_high = _check_box(u_low, u_high)
        m = self.u_low.size
        self.W = _weights(W, m)
        if not (math.isfinite(float(beta)) and float(beta) >= 0):
            raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
        self.predictor, self.beta, self.names = predictor, float(beta), tuple(names)
        self.conic = ConicFilter(soft_penalty=soft_penalty)
        self.want_margin = bool(feasibility_margin)
        self.timings: dict[str, float] = {}
        finite = bool(np.isfinite(self.u_low).all() and np.isfinite(self.u_high).all())
        self._box = request_box(self.u_low, self.u_high) if finite else None

    def residual(self, x: np.ndarray, p: FloatArray | None, nb: int) -> tuple[np.ndarray, np.ndarray]:
        """The predictor's ``(mean (nb, m+1), L (nb, m+1, r))`` at ``(x, p)`` (zeros without one)."""
        c = self.u_low.size + 1
        if self.predictor is None:
            return np.zeros((nb, c)), np.zeros((nb, c, 1))
        mean, L = self.predictor.predict(x, p)
        return np.asarray(mean, dtype=float), np.asarray(L, dtype=float)

    def cones(
        self, A: np.ndarray, b: np.ndarray, x: np.ndarray, p: FloatArray | None
    ) -> list[ConeConstraint]:
        """The chance constraints at ``(x, p)`` from the rows ``A u ≤ b`` (validated)."""
        mean, L = self.residual(x, p, len(b))
        a = np.hstack([b[:, None], -A]) + mean
        return [ConeConstraint(a[i], L[i], self.beta, self.names[i]) for i in range(len(b))]

    def filter(
        self, u_req: np.ndarray, A: np.ndarray, b: np.ndarray, x: np.ndarray, p: FloatArray | None
    ) -> ConeStep:
        """The cone filter at the rows ``A``, ``b`` built at ``(x, p)``."""
        t1 = time.perf_counter()
        nb = len(b)
        mean, L = self.residual(x, p, nb)
        t2 = time.perf_counter()
        a = np.hstack([b[:, None], -A]) + mean
        if not (np.isfinite(a).all() and np.isfinite(L).all()):
            raise ValueError(
                f"the residual predictor {type(self.predictor).__name__} returned non-finite values at "
                f"x={x!r}: mean={mean!r}, L={L!r}"
            )
        cones = [ConeConstraint.unchecked(a[i], L[i], self.beta, self.names[i]) for i in range(nb)]
        t3 = time.perf_counter()
        r = saturated(u_req, self.u_low, self.u_high, self._box, A, b)
        res = solve_cone_filter(
            r, self.W, cones, self.u_low, self.u_high, solver=self.conic, margin=self.want_margin
        )
        t4 = time.perf_counter()
        self.timings = {"predict": t2 - t1, "cones": t3 - t2, "solve": t4 - t3}
        ub = np.concatenate([[1.0], res.u])
        info = {
            "shield_feasibility_margin": res.feasibility_margin,
            "shield_residual_mean": mean @ ub,
            "shield_residual_std": np.linalg.norm(np.einsum("bcr,c->br", L, ub), axis=1),
        }
        return ConeStep(res.u, res.status, res.slack, info)

    def filter_batch(
        self, u_req: np.ndarray, A: np.ndarray, b: np.ndarray, X: np.ndarray, P: FloatArray | None
    ) -> ConeBatch:
        """:meth:`filter` for each of ``N`` states, one after another (the one-input closed form costs
        tens of microseconds; a vectorised interval computation over the batch is not implemented)."""
        steps = [self.filter(u_req[i], A[i], b[i], X[i], None if P is None else P[i]) for i in range(len(X))]
        return stack_steps(steps, self.u_low.size)

    def step_info(self, result: Any, n: int | None) -> dict[str, Any]:
        """The residual keys of ``result`` (a :class:`ConeStep` or :class:`ConeBatch`)."""
        return dict(result.info)

    def invalid_info(self, n: int | None) -> dict[str, Any]:
        """NaN for every key (nothing was predicted or solved)."""
        nb = len(self.names)
        shape: tuple[int, ...] = () if n is None else (n,)
        return {
            "shield_feasibility_margin": math.nan if n is None else np.full(n, np.nan),
            "shield_residual_mean": np.full((*shape, nb), np.nan),
            "shield_residual_std": np.full((*shape, nb), np.nan),
        }
