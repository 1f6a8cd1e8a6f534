"""The cone filter: one-input closed form and the Clarabel path against cvxpy; the feasibility test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shields.backends import Status
from shields.learning import ConeConstraint, ConicFilter, feasibility, solve_cone_filter

pytest.importorskip("clarabel")
cp = pytest.importorskip("cvxpy")


def random_cones(rng: np.random.Generator, m: int, k: int, beta: float = 2.326) -> list[ConeConstraint]:
    cones = []
    for i in range(k):
        a = rng.normal(size=m + 1)
        a[0] = rng.uniform(-0.5, 2.0)
        cones.append(ConeConstraint(a, 0.3 * rng.normal(size=(m + 1, m + 1)), beta, f"c{i}"))
    return cones


def cvxpy_filter(u_req, W, cones, lo, hi):
    m = len(lo)
    u = cp.Variable(m)
    ub = cp.hstack([np.ones(1), u])
    cons = [c.a @ ub >= c.beta * cp.norm(c.L.T @ ub) for c in cones] + [u >= lo, u <= hi]
    prob = cp.Problem(cp.Minimize(cp.quad_form(u - u_req, W)), cons)
    prob.solve(solver=cp.CLARABEL if "CLARABEL" in cp.installed_solvers() else None)
    return prob.status, (None if u.value is None else np.asarray(u.value))


def cvxpy_margin(cones, lo, hi):
    m = len(lo)
    u, t = cp.Variable(m), cp.Variable()
    ub = cp.hstack([np.ones(1), u])
    cons = [c.a @ ub - c.beta * cp.norm(c.L.T @ ub) >= t for c in cones] + [u >= lo, u <= hi]
    prob = cp.Problem(cp.Maximize(t), cons)
    prob.solve(solver=cp.SCS if "SCS" in cp.installed_solvers() else None)
    return float(t.value)


@pytest.mark.parametrize("m", [1, 2, 3])
def test_filter_matches_cvxpy_on_random_cones(m):
    rng = np.random.default_rng(m)
    solver = ConicFilter()
    n_feasible = 0
    for _ in range(40):
        cones = random_cones(rng, m, int(rng.integers(1, 4)))
        lo, hi = -rng.uniform(0.2, 2.0, m), rng.uniform(0.2, 2.0, m)
        u_req = rng.normal(scale=2.0, size=m)
        W = np.diag(rng.uniform(0.5, 2.0, m))
        sol = solve_cone_filter(u_req, W, cones, lo, hi, solver=solver)
        status, u_ref = cvxpy_filter(u_req, W, cones, lo, hi)
        if status == "optimal":
            n_feasible += 1
            assert sol.status == "optimal"
            obj = float((sol.u - u_req) @ W @ (sol.u - u_req))
            ref = float((u_ref - u_req) @ W @ (u_ref - u_req))
            assert obj == pytest.approx(ref, rel=1e-5, abs=1e-7)
            np.testing.assert_allclose(sol.u, u_ref, atol=1e-4)
            assert sol.feasibility_margin >= 0
            assert np.all(sol.margins >= -1e-6)
        elif status == "infeasible":
            assert sol.status == "relaxed"
            assert sol.feasibility_margin < 0
            # the relaxation reaches the least worst-row violation; beta is never lowered
            assert sol.slack == pytest.approx(-sol.feasibility_margin, abs=1e-3)
        assert np.all(sol.u >= lo - 1e-9) and np.all(sol.u <= hi + 1e-9)
    assert n_feasible >= 5


def test_one_input_closed_form_is_the_projection_on_an_interval():
    c = ConeConstraint(np.array([1.0, -1.0]), np.zeros((2, 1)), 2.0)  # 1 - u >= 0
    sol = solve_cone_filter([3.0], None, [c], [-2.0], [2.0])
    assert sol.status == "optimal" and sol.u[0] == pytest.approx(1.0)
    sol = solve_cone_filter([0.5], None, [c], [-2.0], [2.0])
    assert sol.u[0] == 0.5 and sol.feasibility_margin == pytest.approx(3.0, abs=1e-3)
    # sigma(u) = 0.5 |u|: 1 - u >= 2 * 0.5 |u|  <=>  u <= 0.5
    c = ConeConstraint(np.array([1.0, -1.0]), np.array([[0.0], [0.5]]), 2.0)
    assert solve_cone_filter([3.0], None, [c], [-2.0], [2.0]).u[0] == pytest.approx(0.5)


def test_feasibility_classifier_agrees_with_the_conic_solver():
    """The one-input interval test against Clarabel's margin SOCP on 2000 random instances."""
    rng = np.random.default_rng(7)
    conic = ConicFilter()
    agree = decided = 0
    for _ in range(2000):
        cones = random_cones(rng, 1, int(rng.integers(1, 4)), beta=float(rng.uniform(0, 4)))
        lo, hi = -rng.uniform(0.1, 2.0, 1), rng.uniform(0.1, 2.0, 1)
        ok, margin = feasibility(cones, lo, hi)
        t, _ = conic.margin(cones, lo, hi)
        if abs(t) < 1e-6:
            continue  # on the boundary the two may round differently
        decided += 1
        agree += ok == (t >= 0)
        assert margin == pytest.approx(t, abs=2e-3 * (1 + abs(t)))
    assert decided >= 1900 and agree == decided


def test_feasibility_several_inputs_matches_cvxpy():
    rng = np.random.default_rng(3)
    for _ in range(15):
        cones = random_cones(rng, 2, 2)
        lo, hi = -np.ones(2), np.ones(2)
        ok, t = feasibility(cones, lo, hi)
        ref = cvxpy_margin(cones, lo, hi)
        assert t == pytest.approx(ref, abs=1e-3)
        assert ok == (t >= 0)


def test_soft_rows_never_block():
    hard = ConeConstraint(np.array([1.0, -1.0, 0.0]), np.zeros((3, 1)), 1.0, "cbf")  # u1 <= 1
    soft = ConeConstraint(np.array([-5.0, 1.0, 0.0]), np.zeros((3, 1)), 1.0, "clf", soft=True)  # u1 >= 5
    sol = solve_cone_filter([0.0, 0.0], None, [hard, soft], [-2, -2], [2, 2])
    assert sol.status == "optimal"
    assert sol.u[0] == pytest.approx(1.0, abs=1e-5) and sol.soft_slack[1] > 3.9


def test_cone_constraint_validates_its_data():
    with pytest.raises(ValueError, match="beta"):
        ConeConstraint(np.ones(2), np.zeros((2, 1)), -1.0)
    with pytest.raises(ValueError, match="shape"):
        ConeConstraint(np.ones(2), np.zeros((3, 1)), 1.0)
    with pytest.raises(ValueError, match="finite"):
        ConeConstraint(np.array([math.nan, 1.0]), np.zeros((2, 1)), 1.0)
    with pytest.raises(ValueError, match="u_req"):
        solve_cone_filter([math.inf], None, [], [-1], [1])


def test_a_solver_failure_with_soft_rows_falls_back_to_the_hard_rows():
    """Clarabel calls this soft-CLF + three-hard-cone problem "PrimalInfeasible" at small soft
    penalties although the hard cones are feasible (margin +20.8); the filter must then solve the hard
    rows alone, never pass the clipped request (u = 1 accelerates into the ice braking barrier)."""
    A = np.array
    cons = [
        ConeConstraint(
            A([-34.99, 15.19]), A([[-2.87e-3, -7.92e-4], [-1.28e-4, 1.77e-2]]), 2.326, "clf", soft=True
        ),
        ConeConstraint(A([131.0, -5.325]), A([[-2.65e-6, -1.04e-6], [-4.30e-7, 6.42e-6]]), 2.326, "headway"),
        ConeConstraint(A([85.10, -12.74]), A([[-2.71e-4, -9.77e-5], [-5.16e-6, 5.14e-3]]), 2.326, "dry"),
        ConeConstraint(A([-6.727, -27.57]), A([[-1.46e-3, -4.01e-4], [-5.51e-5, 1.06e-2]]), 2.326, "ice"),
    ]
    hard_only = solve_cone_filter([1.0], None, cons[1:], [-1.0], [1.0])
    for penalty in (1e-6, 1.0, 1e4):
        sol = solve_cone_filter([1.0], None, cons, [-1.0], [1.0], solver=ConicFilter(soft_penalty=penalty))
        assert sol.status is Status.OPTIMAL, (penalty, sol.status)
        assert np.all(sol.margins[1:] >= -1e-9), (penalty, sol.margins)
        assert sol.u[0] == pytest.approx(hard_only.u[0], abs=1e-6)
        assert sol.soft_slack[0] == pytest.approx(max(0.0, -sol.margins[0]))
