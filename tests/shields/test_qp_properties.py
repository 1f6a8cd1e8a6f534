"""Property-based tests of the QP filter (hypothesis): random small problems, requests 1e-3 … 1e300.

For every available backend: the action satisfies every row whenever the QP is feasible, agrees with the
other backends and with an exact reference (active-set enumeration in numpy, below) of the documented
semantics (the request saturated to the request box, ``shields.qp``), and is never NaN; when the QP is
infeasible the reported violations are the least achievable ones (an independent bound-constrained
minimisation of ``‖(A u − b)₊‖²`` with scipy).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

from shields import QPFilter, available_solvers
from shields.backends.base import request_box
from shields.batch import solve_batch

hypothesis = pytest.importorskip("hypothesis")
st = hypothesis.strategies

BACKENDS = [s for s in available_solvers() if ":" not in s]
EXACT = {"native", "daqp", "quadprog"}  # active-set solvers: exact to rounding
SETTINGS = hypothesis.settings(max_examples=100, deadline=None, derandomize=True, database=None)


def _constraints(An, bn, lo, hi):
    """All constraints as ``G z ≤ h``: the unit rows, then the finite bounds."""
    m = An.shape[1]
    G, h = [An], [bn]
    for j in range(m):
        e = np.eye(m)[j]
        if np.isfinite(hi[j]):
            G.append(e[None]), h.append([hi[j]])
        if np.isfinite(lo[j]):
            G.append(-e[None]), h.append([-lo[j]])
    return np.vstack(G), np.concatenate(h)


def projection_reference(W, r, An, bn, lo, hi):
    """The exact minimiser of ``(u − r)ᵀW(u − r)`` over ``An u ≤ bn`` and the box, or ``None`` if empty.

    The optimum is the minimiser over the affine hull of the face holding it, which is cut out by at most
    ``m`` independent active constraints: enumerate those sets, keep the feasible candidates, take the best.
    Solved in ``u / σ`` (a power of two) for huge requests, as exact as the arithmetic.
    """
    m = W.shape[0]
    sigma = 2.0 ** np.frexp(max(1.0, float(np.max(np.abs(r)))))[1]
    r, bn, lo, hi = r / sigma, bn / sigma, lo / sigma, hi / sigma
    G, h = _constraints(An, bn, lo, hi)
    best, best_f = None, np.inf
    tol = 1e-10 * max(1.0, float(np.max(np.abs(h), initial=0.0)))
    for size in range(m + 1):
        for S in itertools.combinations(range(G.shape[0]), size):
            GS = G[list(S)]
            if size and np.linalg.matrix_rank(GS, tol=1e-9) < size:
                continue
            K = np.block([[2 * W, GS.T], [GS, np.zeros((size, size))]])
            try:
                z = np.linalg.solve(K, np.concatenate([2 * W @ r, h[list(S)]]))[:m]
            except np.linalg.LinAlgError:
                continue
            if np.all(G @ z <= h + tol):
                f = float((z - r) @ W @ (z - r))
                if f < best_f:
                    best, best_f = z, f
    return None if best is None else best * sigma


def least_violation_reference(An, bn, lo, hi):
    """``min ‖(An u − bn)₊‖²`` over the box, by L-BFGS-B (the objective is convex and C¹)."""
    f = lambda u: float(np.sum(np.maximum(An @ u - bn, 0.0) ** 2))  # noqa: E731
    g = lambda u: 2 * An.T @ np.maximum(An @ u - bn, 0.0)  # noqa: E731
    bounds = [(None if not np.isfinite(a) else a, None if not np.isfinite(c) else c) for a, c in zip(lo, hi)]
    x0 = np.clip(np.zeros(An.shape[1]), lo, hi)
    best = None
    for start in (x0, np.clip(np.linalg.lstsq(An, bn, rcond=None)[0], lo, hi)):
        res = minimize(f, start, jac=g, method="L-BFGS-B", bounds=bounds, options={"ftol": 0, "gtol": 1e-14})
        if best is None or res.fun < best.fun:
            best = res
    return np.maximum(An @ best.x - bn, 0.0)


@st.composite
def problems(draw):
    m = draw(st.integers(1, 4))
    k = draw(st.integers(1, 6))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    L = rng.standard_normal((m, m))
    W = L @ L.T + draw(st.sampled_from([0.1, 1.0])) * np.eye(m)  # SPD, condition ≲ 1e3
    if draw(st.booleans()):
        W = np.diag(np.diag(W))
    half = rng.uniform(0.5, 5.0, m)
    center = rng.uniform(-1.0, 1.0, m)
    lo, hi = center - half, center + half
    if draw(st.integers(0, 4)) == 0:  # now and then an infinite side
        j = draw(st.integers(0, m - 1))
        if draw(st.booleans()):
            lo[j] = -np.inf
        else:
            hi[j] = np.inf
    A = rng.standard_normal((k, m)) * rng.choice([1e-2, 1.0, 1e3], size=(k, 1))
    feasible = draw(st.booleans())
    inside = np.clip(center + rng.uniform(-0.9, 0.9, m) * np.minimum(half, 5.0), lo, hi)
    norms = np.linalg.norm(A, axis=1)
    if feasible:  # a point strictly inside the rows and the box
        b = A @ inside + rng.uniform(0.01, 1.0, k) * norms
    else:  # rows the box cannot satisfy: beyond the box's extreme in the row's direction
        far = np.where(A > 0, np.where(np.isfinite(lo), lo, -1e3), np.where(np.isfinite(hi), hi, 1e3))
        b = np.einsum("ij,ij->i", A, far) - rng.uniform(0.1, 2.0, k) * norms
        b[1:] = np.where(rng.random(k - 1) < 0.5, b[1:], A[1:] @ inside + norms[1:])
    exps = draw(st.lists(st.floats(-3, 300), min_size=m, max_size=m))
    signs = draw(st.lists(st.sampled_from([-1.0, 1.0]), min_size=m, max_size=m))
    u_req = np.array(signs) * 10.0 ** np.array(exps)
    return W, lo, hi, A, b, u_req


def _unit(A, b):
    n = np.linalg.norm(A, axis=1)
    return A / n[:, None], b / n


@SETTINGS
@hypothesis.given(problems())
def test_every_backend_gives_the_reference_answer_safely(problem):
    W, lo, hi, A, b, u_req = problem
    An, bn = _unit(A, b)
    flts = {s: QPFilter(lo, hi, weights=W, solver=s) for s in BACKENDS}
    r = np.clip(u_req, *request_box(lo, hi, bn))
    ref = projection_reference(W, r, An, bn, lo, hi)
    results = {s: f.solve(u_req, A, b) for s, f in flts.items()}
    for s, res in results.items():
        assert np.all(np.isfinite(res.u)), (s, res)
        assert np.all(res.u >= lo - 1e-9 * np.maximum(1, abs(lo))) and np.all(
            res.u <= hi + 1e-9 * np.maximum(1, abs(hi))
        )
        scale = max(1.0, float(np.max(np.abs(res.u))), float(np.max(np.abs(bn))))
        if ref is not None:  # feasible: every row holds, and the answer is the reference's
            assert res.status == "optimal", (s, res)
            assert np.all(An @ res.u - bn <= 1e-7 * scale), (s, res)
            rtol = 1e-9 if s in EXACT else 1e-6
            np.testing.assert_allclose(res.u, ref, rtol=rtol, atol=rtol * scale, err_msg=s)
        else:  # infeasible: labelled, and the least violation
            assert res.status == "relaxed", (s, res)
    if ref is None:
        s_ref = least_violation_reference(An, bn, lo, hi)
        for s, res in results.items():
            np.testing.assert_allclose(
                res.slacks, s_ref, atol=1e-8 * max(1.0, float(np.max(s_ref))), err_msg=s
            )
    exact = [results[s].u for s in BACKENDS if s in EXACT]
    tol = 1e-9 if ref is not None else 1e-7  # relaxed: stage 2's thin set of least violation (shields.qp)
    for u in exact[1:]:
        np.testing.assert_allclose(u, exact[0], rtol=tol, atol=tol * max(1.0, float(np.max(np.abs(u)))))


@SETTINGS
@hypothesis.given(problems(), st.integers(2, 5))
def test_batch_path_gives_the_single_answers(problem, N):
    W, lo, hi, A, b, u_req = problem
    for s in ("native", "daqp"):
        flt = QPFilter(lo, hi, weights=W, solver=s)
        U = np.stack([u_req * 10.0 ** (-i) for i in range(N)])
        res = solve_batch(flt, U, np.stack([A] * N), np.stack([b] * N))
        for i in range(N):
            one = flt.solve(U[i], A, b)
            assert res.status_names[i] == one.status
            scale = max(1.0, float(np.max(np.abs(one.u))))
            tol = 1e-9 if one.status == "optimal" else 1e-7  # relaxed: stage 2's thin set (shields.qp)
            np.testing.assert_allclose(res.u[i], one.u, rtol=tol, atol=tol * scale)
            assert res.slack[i] == pytest.approx(one.slack, rel=1e-9, abs=1e-9)


@st.composite
def tiered_problems(draw):
    """Random (often infeasible) rows on [-1, 1]^m with random tiers; the top tier is tier 1."""
    m = draw(st.integers(1, 3))
    k = draw(st.integers(2, 6))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((k, m))
    b = rng.uniform(-2.0, 1.0, k) * np.linalg.norm(A, axis=1)
    prio = rng.integers(0, 3, k)
    prio[rng.integers(k)] = 2  # the top tier is never empty
    return rng.uniform(-3, 3, m), A, b, [int(v) for v in prio]


@pytest.mark.parametrize("solver", [s for s in BACKENDS if s in EXACT])
def test_top_tier_violation_is_never_larger_than_alone_and_kept_when_feasible(solver):
    @SETTINGS
    @hypothesis.given(tiered_problems())
    def check(problem):
        u_req, A, b, prio = problem
        m = u_req.size
        lo, hi = -np.ones(m), np.ones(m)
        top = np.array(prio) == max(prio)
        res = QPFilter(lo, hi, solver=solver, priorities=prio).solve(u_req, A, b)
        alone = QPFilter(lo, hi, solver=solver).solve(u_req, A[top], b[top])
        An_top = A[top] / np.linalg.norm(A[top], axis=1)[:, None]
        bn_top = b[top] / np.linalg.norm(A[top], axis=1)
        viol = np.maximum(An_top @ res.u - bn_top, 0.0)
        viol_alone = np.maximum(An_top @ alone.u - bn_top, 0.0)
        tol = 1e-8 * max(1.0, float(np.abs(bn_top).max()))  # the solvers' feasibility tolerances
        assert res.status in ("optimal", "relaxed")
        assert np.linalg.norm(viol) <= np.linalg.norm(viol_alone) + tol
        if alone.status == "optimal":  # a jointly feasible top tier: the action satisfies it
            assert viol.max() <= tol
        assert np.all(res.u >= lo - 1e-12) and np.all(res.u <= hi + 1e-12)  # daqp: the box to rounding

    check()
