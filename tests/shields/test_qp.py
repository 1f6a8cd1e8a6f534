"""The CBF-QP filter: constraint satisfaction, agreement across solvers, relaxation, bad input;
the backend protocol and registry; the batch path."""

from __future__ import annotations

import numpy as np
import pytest

from shields import QPFilter, available_solvers
from shields import backends as bk
from shields.backends import BACKENDS, QPSolution, Status, available_backends, get_backend
from shields.backends.daqp import DaqpBackend
from shields.batch import solve_batch

# every registered backend available here, except the qpsolvers family (tested separately below)
SOLVERS = [s for s in available_solvers() if ":" not in s]


def random_feasible_qp(rng, n, m):
    """Random rows A u ≤ b with a known interior point inside the box [-1, 1]^n."""
    u_feas = rng.uniform(-0.8, 0.8, n)
    A = rng.standard_normal((m, n)) * rng.choice([1e-2, 1.0, 1e3], size=(m, 1))
    b = A @ u_feas + rng.uniform(0.0, 1.0, m) * np.linalg.norm(A, axis=1)
    u_req = rng.standard_normal(n) * 3
    return u_req, A, b


def reference_solution(u_req, A, b, lo, hi, W):
    cvxpy = pytest.importorskip("cvxpy")
    u = cvxpy.Variable(u_req.size)
    prob = cvxpy.Problem(cvxpy.Minimize(cvxpy.quad_form(u - u_req, W)), [A @ u <= b, u >= lo, u <= hi])
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return np.asarray(u.value)


@pytest.mark.parametrize("solver", SOLVERS)
def test_random_feasible_qps_satisfy_constraints_and_match_reference(solver):
    rng = np.random.default_rng(0)
    for trial in range(40):
        n, m = int(rng.integers(1, 4)), int(rng.integers(1, 17))
        u_req, A, b = random_feasible_qp(rng, n, m)
        W = np.diag(rng.uniform(0.5, 2.0, n))
        lo, hi = -np.ones(n), np.ones(n)
        res = QPFilter(lo, hi, weights=W, solver=solver).solve(u_req, A, b)
        assert res.status == "optimal", (trial, res)
        scale = np.linalg.norm(A, axis=1)
        assert np.all((A @ res.u - b) / scale <= 1e-7)
        assert np.all(res.u >= lo - 1e-9) and np.all(res.u <= hi + 1e-9)
        ref = reference_solution(u_req, A, b, lo, hi, W)
        np.testing.assert_allclose(res.u, ref, atol=1e-6, err_msg=f"trial {trial}")


def test_solvers_agree_with_each_other():
    rng = np.random.default_rng(1)
    for _ in range(30):
        u_req, A, b = random_feasible_qp(rng, 3, 16)
        sols = [QPFilter(-np.ones(3), np.ones(3), solver=s).solve(u_req, A, b).u for s in SOLVERS]
        for s in sols[1:]:
            np.testing.assert_allclose(s, sols[0], atol=1e-6)


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_qp_is_relaxed_not_passed_through(solver):
    flt = QPFilter([-1.0, -1.0], [1.0, 1.0], solver=solver)
    # u0 <= -2 contradicts the box; u1 <= 0.5 is fine
    A = np.array([[1.0, 0.0], [0.0, 1.0]])
    b = np.array([-2.0, 0.5])
    res = flt.solve(np.array([0.7, 0.9]), A, b)
    assert res.status == "relaxed"
    assert res.slack == pytest.approx(1.0, abs=1e-4)  # u0 = -1 is the closest: violation 1
    assert res.u[0] == pytest.approx(-1.0, abs=1e-4)
    assert res.u[1] <= 0.5 + 1e-6
    # two contradictory barrier rows
    A = np.array([[1.0, 0.0], [-1.0, 0.0]])
    b = np.array([-0.5, -0.5])
    res = flt.solve(np.zeros(2), A, b)
    assert res.status == "relaxed" and res.slack > 0.4


def test_bad_solver_and_weights():
    with pytest.raises(ValueError, match="unknown solver"):
        QPFilter([-1], [1], solver="gurobi-ish")
    with pytest.raises(TypeError):
        QPFilter([-1], [1], solver=3)
    with pytest.raises(ValueError, match="positive definite"):
        QPFilter([-1, -1], [1, 1], weights=[1.0, -1.0])
    with pytest.raises(ValueError, match="u_low"):
        QPFilter([1], [-1])


_BATCH_IDS = {"native": "native-batch", "daqp": "closed-forms"}


@pytest.mark.parametrize("solver", [s for s in _BATCH_IDS if s in SOLVERS], ids=_BATCH_IDS.get)
def test_batch_matches_single_qp(solver):
    rng = np.random.default_rng(2)
    # one input, many rows (ACC-like), including infeasible ones
    flt = QPFilter([-1.0], [1.0], solver=solver)
    N = 300
    A = rng.standard_normal((N, 3, 1))
    b = rng.standard_normal((N, 3))
    U = rng.standard_normal((N, 1)) * 2
    res = solve_batch(flt, U, A, b)
    for i in range(N):
        ref = flt.solve(U[i], A[i], b[i])
        assert res.status_names[i] == ref.status
        np.testing.assert_allclose(res.u[i], ref.u, atol=1e-7)
    # one barrier, three inputs, diagonal weights and a finite box
    flt = QPFilter(-np.ones(3), np.ones(3) * 2, weights=[1.0, 3.0, 0.5], solver=solver)
    A = rng.standard_normal((N, 1, 3))
    b = rng.standard_normal((N, 1))
    U = rng.standard_normal((N, 3)) * 2
    res = solve_batch(flt, U, A, b)
    n_closed = 0
    for i in range(N):
        ref = flt.solve(U[i], A[i], b[i])
        assert res.status_names[i] == ref.status, i
        np.testing.assert_allclose(res.u[i], ref.u, atol=1e-7, err_msg=str(i))
        n_closed += ref.status == "optimal"
    assert n_closed > N // 2
    # general shape goes through the per-env solver and still matches
    flt = QPFilter(-np.ones(3), np.ones(3), solver=solver)
    A = rng.standard_normal((20, 5, 3))
    b = rng.uniform(0.1, 1.0, (20, 5))
    U = rng.standard_normal((20, 3))
    res = solve_batch(flt, U, A, b)
    for i in range(20):
        np.testing.assert_allclose(res.u[i], flt.solve(U[i], A[i], b[i]).u, atol=1e-9)


def test_native_solver_matches_daqp_on_many_random_problems():
    """Feasible and infeasible problems, non-diagonal weights, up to 5 inputs: same status, same u."""
    if "native" not in available_solvers():
        pytest.skip("no C compiler")
    rng = np.random.default_rng(5)
    for _ in range(400):
        n, k = int(rng.integers(1, 6)), int(rng.integers(1, 20))
        L = rng.standard_normal((n, n))
        W = L @ L.T + 0.5 * np.eye(n)
        A = rng.standard_normal((k, n))
        b = rng.standard_normal(k) * rng.choice([0.1, 1.0, 3.0])
        u_req = rng.standard_normal(n) * 2
        lo = np.where(rng.random(n) < 0.2, -np.inf, -1.0)
        a = QPFilter(lo, np.ones(n), weights=W, solver="native").solve(u_req, A, b)
        d = QPFilter(lo, np.ones(n), weights=W, solver="daqp").solve(u_req, A, b)
        assert a.status == d.status
        np.testing.assert_allclose(a.u, d.u, atol=1e-6)


# --------------------------------------------------------------------------- the backend protocol


def _protocol_names():
    names = [s for s in available_backends() if ":" not in s]
    names += [s for s in ("qpsolvers:daqp", "qpsolvers:quadprog") if s in available_backends()]
    return names


def _filter_qp(rng, n, k):
    u_req, A, b = random_feasible_qp(rng, n, k)
    An = A / np.linalg.norm(A, axis=1, keepdims=True)
    bn = b / np.linalg.norm(A, axis=1)
    return np.eye(n), -u_req, An, bn, -np.ones(n), np.ones(n)


def test_every_backend_returns_one_type_and_they_agree():
    rng = np.random.default_rng(7)
    names = _protocol_names()
    assert {"daqp"} <= set(names)
    backends = [get_backend(name) for name in names]
    for _ in range(10):
        problem = _filter_qp(rng, 3, 8)
        sols = [be.solve(*problem) for be in backends]
        for name, sol in zip(names, sols):
            assert type(sol) is QPSolution, name
            assert sol.status is Status.OPTIMAL and sol.found and sol.certified, name
            assert sol.x.shape == (3,)
            np.testing.assert_allclose(sol.x, sols[0].x, atol=1e-6, err_msg=name)
    # a proved-infeasible problem: every backend says INFEASIBLE (certified or not), none OPTIMAL
    H, q, A, b, lb, ub = (
        np.eye(2),
        np.zeros(2),
        np.array([[1.0, 0.0]]),
        np.array([-2.0]),
        -np.ones(2),
        np.ones(2),
    )
    for name, be in zip(names, backends):
        if name.startswith("qpsolvers:"):
            continue  # qpsolvers' wrappers may warn or raise on infeasible problems, depending on the solver
        sol = be.solve(H, q, A, b, lb, ub)
        assert type(sol) is QPSolution and sol.status is Status.INFEASIBLE, name


def test_unknown_and_bad_options_raise():
    with pytest.raises(TypeError, match=r"unknown option.*\['tolerance'\].*allowed: \[.*'iter_limit'"):
        get_backend("daqp", tolerance=1e-3)
    with pytest.raises(TypeError, match="allowed: none"):
        get_backend("quadprog", max_iter=5)
    with pytest.raises(TypeError, match="must be an int"):
        get_backend("daqp", iter_limit=2.5)
    with pytest.raises(ValueError, match="finite and >= 0"):
        get_backend("daqp", primal_tol=-1.0)
    with pytest.raises(TypeError, match="unknown option"):
        QPFilter([-1.0], [1.0], solver="daqp", solver_options={"bogus": 1})
    with pytest.raises(TypeError, match="solver_options"):
        QPFilter([-1.0], [1.0], solver=get_backend("daqp"), solver_options={"iter_limit": 3})
    with pytest.raises(ValueError, match="qpsolvers:<name>"):
        get_backend("qpsolvers")
    with pytest.raises(ValueError, match="no ':<variant>'"):
        get_backend("daqp:fast")


def _hard_problem(n=4, k=12, seed=3):
    """A QP whose solution has several active rows (needs several active-set iterations)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((k, n))
    b = np.full(k, 0.05)
    return (
        np.eye(n),
        -3.0 * np.ones(n),
        A / np.linalg.norm(A, axis=1, keepdims=True),
        b,
        -np.ones(n),
        np.ones(n),
    )


def test_options_reach_the_backend():
    problem = _hard_problem()
    full = get_backend("daqp").solve(*problem)
    assert full.found and full.iterations > 1
    capped = get_backend("daqp", iter_limit=1).solve(*problem)
    assert not capped.found and not capped.certified  # the limit, not infeasibility
    flt = QPFilter(-np.ones(4), np.ones(4), solver="daqp", solver_options={"iter_limit": 1})
    assert flt.backend.options["iter_limit"] == 1 and flt.backend.given_options == {"iter_limit": 1}
    if "proxsuite" in available_backends():
        be = get_backend("proxsuite")
        assert be.options["eps_abs"] == 1e-9 and be.options["check_duality_gap"] is True  # our defaults
        assert be.solve(*problem).found
        capped = get_backend("proxsuite", max_iter=1).solve(*problem)
        assert not capped.found and not capped.certified and capped.iterations <= 1


def test_solver_lists_derive_from_the_registry(monkeypatch):
    from shields import SOLVERS
    from shields.qp import available_solvers as qp_available

    calls = []

    class Probe(DaqpBackend):
        name = "probe"

        def solve(self, H, q, A, b, lb, ub):
            calls.append(H.shape)
            return super().solve(H, q, A, b, lb, ub)

    monkeypatch.setitem(bk._REGISTRY, "probe", Probe)
    assert SOLVERS["probe"] is Probe and BACKENDS["probe"] is Probe
    assert "probe" in available_backends() and "probe" in qp_available()
    with pytest.raises(ValueError, match="'probe'"):  # the error message lists it too
        get_backend("no-such-solver")
    flt = QPFilter([-1.0, -1.0], [1.0, 1.0], solver="probe")
    assert flt.solver_name == "probe" and isinstance(flt.backend, Probe)
    res = flt.solve(np.array([2.0, 0.0]), np.array([[1.0, 0.0]]), np.array([0.5]))
    assert calls and res.status == "optimal"
    np.testing.assert_allclose(res.u, [0.5, 0.0], atol=1e-9)
    with pytest.raises(ValueError, match="already registered"):
        bk.register_backend("daqp", Probe)
    with pytest.raises(TypeError, match="QPBackend subclass"):
        bk.register_backend("thing", object)


class _Flaky(DaqpBackend):
    """A backend that never certifies anything and declares daqp as its fallback."""

    name = "flaky"
    fallback = "daqp"

    def solve(self, H, q, A, b, lb, ub):
        return QPSolution(np.full(H.shape[0], 123.0), Status.INFEASIBLE, 0, certified=False)


def test_uncertified_answers_go_to_the_declared_fallback():
    flt = QPFilter(-np.ones(2), np.ones(2), solver=_Flaky())
    ref = QPFilter(-np.ones(2), np.ones(2), solver="daqp")
    assert isinstance(flt.fallback, DaqpBackend)
    A, b = np.array([[1.0, 1.0]]), np.array([0.5])
    got, want = flt.solve(np.ones(2), A, b), ref.solve(np.ones(2), A, b)
    assert got.status == want.status == "optimal"
    np.testing.assert_array_equal(got.u, want.u)
    A, b = np.array([[1.0, 0.0]]), np.array([-2.0])  # infeasible: the relaxed problem goes there too
    got, want = flt.solve(np.ones(2), A, b), ref.solve(np.ones(2), A, b)
    assert got.status == want.status == "relaxed"
    np.testing.assert_array_equal(got.u, want.u)


def test_status_enum_is_shared_and_string_compatible():
    from shields.batch import STATUS_NAMES
    from shields.qp import Status as QPStatus

    assert QPStatus is Status
    assert [s.value for s in Status][:3] == ["optimal", "relaxed", "infeasible"]
    for s in Status:
        assert s == s.value and hash(s) == hash(s.value) and str(s) == f"{s}" == s.value
        assert repr(s) == repr(s.value) and Status.from_code(s.code) is s and STATUS_NAMES[s.code] == s.value
    assert {"relaxed": 1}[Status.RELAXED] == 1
    assert np.array([Status.OPTIMAL])[0] == "optimal"
    res = QPFilter([-1.0], [1.0]).solve(np.array([2.0]), np.array([[1.0]]), np.array([-3.0]))
    assert isinstance(res.status, Status) and res.status == "relaxed"
    batch = solve_batch(
        QPFilter([-1.0], [1.0]), np.array([[2.0], [0.0]]), np.ones((2, 1, 1)), np.array([[-3.0], [1.0]])
    )
    assert batch.status.dtype.kind == "i"
    assert batch.status.tolist() == [Status.RELAXED.code, Status.OPTIMAL.code]
    assert batch.status_names.tolist() == ["relaxed", "optimal"]


@pytest.fixture
def native_forbidden(monkeypatch):
    """Make every entry point of the C solver raise."""
    from shields.backends import native

    def boom(*args, **kwargs):
        raise AssertionError("the native solver was called")

    for attr in ("solve", "batch", "prepare"):
        monkeypatch.setattr(native.NativeQP, attr, boom)
    monkeypatch.setattr(native.NativeBackend, "solve_batch", boom)


def test_batch_with_daqp_filter_never_calls_native_and_equals_per_env(native_forbidden):
    rng = np.random.default_rng(11)
    N = 60
    cases = [
        (QPFilter([-1.0], [1.0], solver="daqp"), 3, 1),  # one input: closed form
        (QPFilter(-np.ones(3), 2 * np.ones(3), weights=[1.0, 3.0, 0.5], solver="daqp"), 1, 3),  # one barrier
        (QPFilter(-np.ones(3), np.ones(3), weights=np.diag([1.0, 2.0, 3.0]) + 0.1, solver="daqp"), 5, 3),
    ]
    for flt, k, m in cases:
        A = rng.standard_normal((N, k, m))
        b = rng.standard_normal((N, k))
        U = rng.standard_normal((N, m)) * 2
        res = solve_batch(flt, U, A, b)
        for i in range(N):
            ref = flt.solve(U[i], A[i], b[i])
            assert res.status_names[i] == ref.status, (k, m, i)
            np.testing.assert_allclose(res.u[i], ref.u, atol=1e-7, err_msg=f"{k} {m} {i}")
            assert res.slack[i] == pytest.approx(ref.slack, abs=1e-6)


def test_batch_uses_the_backends_batch_path():
    calls = []

    class Batched(DaqpBackend):
        name = "batched"
        supports_batch = True

        def solve_batch(self, H, U, A, b, lb, ub):
            calls.append(A.shape)
            sols = [self.solve(H, -(H @ U[i]), A[i], b[i], lb, ub) for i in range(U.shape[0])]
            return bk.BatchSolution(
                np.array([s.x for s in sols]),
                np.array([s.status.code for s in sols]),
                np.array([s.certified for s in sols]),
            )

    rng = np.random.default_rng(4)
    flt = QPFilter(-np.ones(2), np.ones(2), solver=Batched())
    A = rng.standard_normal((30, 4, 2))
    A /= np.linalg.norm(A, axis=2, keepdims=True)
    b = rng.standard_normal((30, 4))
    U = rng.standard_normal((30, 2)) * 2
    res = solve_batch(flt, U, A, b)
    assert calls[0] == (30, 4, 2)
    ref = [flt.solve(U[i], A[i], b[i]) for i in range(30)]
    assert any(r.status == "relaxed" for r in ref)  # the relaxation was batched too: both stages
    n_relaxed = sum(r.status == "relaxed" for r in ref)
    assert calls[1:] == [(n_relaxed, 4, 2 + 4)] * 2 + [
        (n_relaxed, 4, 2)
    ]  # stage 1, its proximal step, stage 2
    for i, r in enumerate(ref):
        assert res.status_names[i] == r.status
        np.testing.assert_allclose(res.u[i], r.u, atol=1e-7)


def test_c_source_is_the_package_file(monkeypatch):
    """The QP solver's C code is read from shields/c/se_qp.c and compiled through codegen's one path."""
    from pathlib import Path

    import shields
    from shields import codegen
    from shields.backends import native

    on_disk = (Path(shields.__file__).parent / "c" / native.SOURCE_FILE).read_text()
    assert codegen.package_source(native.SOURCE_FILE) == on_disk
    assert "se_qp_solve" in on_disk and "se_qp_batch" in on_disk
    assert not hasattr(native, "_SOURCE")  # no C in a Python string
    seen = []
    real = codegen.compile_library

    def spy(source, name):
        seen.append((source, name))
        return real(source, name)

    monkeypatch.setattr(codegen, "compile_library", spy)
    native.native_qp.cache_clear()
    try:
        native.native_qp()
    finally:
        native.native_qp.cache_clear()
    assert seen == [(on_disk, "se_qp")]


def test_vector_shield_honours_its_solver(native_forbidden):
    """VectorCBFShield(solver="daqp") filters every batch without the native solver."""
    import gymnasium as gym

    import safe_envs  # noqa: F401
    from shields import VectorCBFShield

    venv = VectorCBFShield(
        gym.vector.SyncVectorEnv([lambda: gym.make("safe_envs/ACC-v2")] * 3), solver="daqp"
    )
    assert venv.filter.solver_name == "daqp"
    venv.reset(seed=0)
    for _ in range(5):
        _, _, _, _, infos = venv.step(np.ones((3, 1), dtype=np.float32))
        assert set(infos["shield_status"]) <= {"optimal", "relaxed"}
    venv.close()


# ----------------------------------------------------------------- integrity: bad data, huge requests,
# limits, threads, copies (docs/shields.md §4)
def _acc_like(solver, **kw):
    """One input in [-1, 1] (-1: full brake); the rows are those of a state that needs braking."""
    return QPFilter([-1.0], [1.0], solver=solver, **kw)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("where", ["A", "b", "u_req"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_rows_or_request_are_refused_not_optimal(solver, where, bad):
    flt = QPFilter(-np.ones(2), np.ones(2), solver=solver)
    data = {"u_req": np.array([0.9, 0.2]), "A": np.array([[1.0, 0.0], [0.0, 1.0]]), "b": np.array([0.5, 0.5])}
    data[where] = data[where].copy()
    data[where].flat[0] = bad
    for call in (flt.solve, flt.solve_general):
        with pytest.raises(ValueError, match=f"{where} must be finite"):
            call(data["u_req"], data["A"], data["b"])
    U, A, b = (np.stack([data[k]] * 3) for k in ("u_req", "A", "b"))
    U[0], A[0], b[0] = 0.0, np.eye(2), 1.0  # environment 0 is fine, 1 and 2 are not
    with pytest.raises(ValueError, match=r"environments \[1, 2\]"):
        solve_batch(flt, U, A, b)


def test_native_batch_entry_point_flags_non_finite_and_huge_requests():
    qp = bk.native.native_qp()
    G, lo, hi = np.eye(1), np.full(1, -np.inf), np.full(1, np.inf)
    U = np.array([[0.1], [np.nan], [1e12], [0.1], [1e12]])  # a free input: saturated at ±1024 max(1, |d|)
    C = np.ones((5, 1, 1))
    D = np.array([[0.5], [0.5], [1e8], [np.nan], [0.5]])
    Z, flags = qp.batch(G, U, C, D, lo, hi)
    assert flags.tolist() == [0, 5, 6, 5, 0]
    assert Z[4, 0] == 0.5


def test_bad_weights_penalty_and_request_types_raise():
    for w in ([np.inf], [np.nan], [-1.0], [[1.0, 0.5], [0.0, 1.0]]):
        m = len(w)
        with pytest.raises(ValueError, match="weights"):
            QPFilter(-np.ones(m), np.ones(m), weights=w)
    with pytest.raises(TypeError, match="weights"):
        QPFilter([-1], [1], weights=["a"])
    for rho in (0.0, -1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="slack_penalty"):
            QPFilter([-1], [1], slack_penalty=rho)
    with pytest.raises(TypeError, match="slack_penalty"):
        QPFilter([-1], [1], slack_penalty=True)
    with pytest.raises(ValueError, match="NaN"):
        QPFilter([np.nan], [1])
    flt = QPFilter([-1.0], [1.0])
    A, b = np.array([[1.0]]), np.array([0.5])
    for u in (np.array([True]), np.array(["0.5"]), np.array([0.5 + 0j]), np.array([0.5], dtype=object)):
        with pytest.raises(TypeError, match="u_req"):
            flt.solve(u, A, b)
    with pytest.raises(ValueError, match="expected u_req"):
        flt.solve(np.array([0.1, 0.2]), A, b)
    with pytest.raises(ValueError, match="expected u_req"):
        QPFilter(-np.ones(2), np.ones(2)).solve(np.array([0.1]), np.ones((1, 2)), b)
    # ints and lists are real numbers: accepted, same answer as floats
    assert flt.solve([2], [[1]], [0]).u[0] == flt.solve(np.array([2.0]), A, np.zeros(1)).u[0] == 0.0


@pytest.mark.parametrize("solver", SOLVERS)
def test_huge_requests_feasible_state_that_needs_braking(solver):
    flt = _acc_like(solver)
    A, b = np.array([[1.0], [-1.0]]), np.array([-0.5, 1.0])  # -1 <= u <= -0.5
    for mag in 10.0 ** np.arange(-3, 301, 3):
        for sign in (1.0, -1.0):
            res = flt.solve(np.array([sign * mag]), A, b)
            want = min(max(sign * mag, -1.0), -0.5)
            assert res.status == "optimal", (mag, sign, res)
            assert res.u[0] == pytest.approx(want, rel=1e-9, abs=1e-9), (mag, sign, res)


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_larger_request_never_buys_a_less_safe_action(solver):
    flt = _acc_like(solver)
    A, b = np.array([[1.0]]), np.array([-2.0])  # needs u <= -2: infeasible, least violation at -1
    for mag in 10.0 ** np.arange(-3, 301, 3):
        for sign in (1.0, -1.0):
            res = flt.solve(np.array([sign * mag]), A, b)
            assert res.status == "relaxed", (mag, res)
            assert res.u[0] == pytest.approx(-1.0, abs=1e-9) and res.slack == pytest.approx(1.0, abs=1e-9)
    # batch path: the same, for a whole vector of huge requests
    U = np.array([[1e3], [1e7], [1e16], [-1e20], [1e300]])
    res = solve_batch(flt, U, np.ones((5, 1, 1)), np.full((5, 1), -2.0))
    assert res.status_names.tolist() == ["relaxed"] * 5
    np.testing.assert_allclose(res.u[:, 0], -1.0, atol=1e-9)
    np.testing.assert_allclose(res.slack, 1.0, atol=1e-9)


def test_requests_beyond_the_request_box_are_saturated_exactly_as_documented():
    from shields.backends.base import REQUEST_MARGIN, request_box

    lo, hi = request_box(np.array([-2.0, 0.0, -np.inf]), np.array([3.0, 0.5, np.inf]))
    np.testing.assert_array_equal(lo, [-2.0 - 3 * REQUEST_MARGIN, -REQUEST_MARGIN, -REQUEST_MARGIN])
    np.testing.assert_array_equal(hi, [3.0 + 3 * REQUEST_MARGIN, 0.5 + REQUEST_MARGIN, REQUEST_MARGIN])
    lo, hi = request_box(np.array([-2.0, -np.inf]), np.array([3.0, np.inf]), np.array([[0.5, -7.0]]))
    np.testing.assert_array_equal(lo, [[-2.0 - 3 * REQUEST_MARGIN, -7 * REQUEST_MARGIN]])  # rows: free only
    np.testing.assert_array_equal(hi, [[3.0 + 3 * REQUEST_MARGIN, 7 * REQUEST_MARGIN]])
    W = np.array([[2.0, 0.9], [0.9, 1.0]])
    A, b = np.array([[1.0, 1.0]]), np.array([0.0])
    for solver in SOLVERS:
        flt = QPFilter(-np.ones(2), np.ones(2), weights=W, solver=solver)
        edge = flt.solve(np.array([request_box(flt.u_low, flt.u_high, b)[1][0], 0.3]), A, b)
        for far in (1e4, 1e12, 1e300):
            res = flt.solve(np.array([far, 0.3]), A, b)
            np.testing.assert_allclose(res.u, edge.u, rtol=1e-9, atol=1e-9, err_msg=f"{solver} {far}")
    # free inputs saturate at ±K max(1, |b|): here 1024, so u = (512, -512) whatever the excess
    for solver in SOLVERS:
        flt = QPFilter(np.full(2, -np.inf), np.full(2, np.inf), solver=solver)
        for far in (2e3, 1e300):
            res = flt.solve(np.array([far, 0.0]), A, b)
            assert res.status == "optimal"
            np.testing.assert_allclose(res.u, [512.0, -512.0], rtol=1e-9, err_msg=solver)
    # a problem whose own scale is huge is solved in u / σ (a power of two): exact, no overflow
    flt = QPFilter(np.full(2, -np.inf), np.full(2, np.inf), solver="native")
    for c in (1e290, -1e290):  # the row u0 + u1 <= c; the request saturates at R = K |c| / sqrt(2)
        R = request_box(flt.u_low, flt.u_high, np.array([c / np.sqrt(2)]))[1][0]
        res = flt.solve(np.array([1e300, 0.0]), A, np.array([c]))
        assert res.status == "optimal"
        np.testing.assert_allclose(res.u, [(R + c) / 2, (c - R) / 2], rtol=1e-12)


@pytest.mark.parametrize(
    ("solver", "options"),
    [("native", {"max_iter": 1}), ("daqp", {"iter_limit": 1}), ("proxsuite", {"max_iter": 1})],
)
def test_every_backend_limit_gives_solver_error_never_optimal(solver, options):
    if solver not in SOLVERS:
        pytest.skip(f"{solver} not installed")
    flt = QPFilter(-np.ones(3), np.ones(3), solver=solver, solver_options=options)
    flt.fallback = None  # the limit of this backend alone
    rng = np.random.default_rng(7)
    statuses = set()
    for _ in range(20):
        u_req, A, b = random_feasible_qp(rng, 3, 6)
        res = flt.solve(u_req * 10, A, b)
        statuses.add(str(res.status))
        if res.status != "optimal":
            assert res.status == "solver_error", res
            viol = np.maximum((A @ res.u - b) / np.linalg.norm(A, axis=1), 0)
            np.testing.assert_allclose(res.slacks, viol, rtol=1e-7, atol=1e-12)
    assert "solver_error" in statuses
    # with native's declared fallback (daqp) the same problems are solved: certified optimal
    if solver == "native":
        flt = QPFilter(-np.ones(3), np.ones(3), solver=solver, solver_options=options)
        u_req, A, b = random_feasible_qp(np.random.default_rng(7), 3, 6)
        assert flt.solve(u_req * 10, A, b).status == "optimal"


def _problems(seed, count, m=3, k=8):
    rng = np.random.default_rng(seed)
    return [
        (rng.standard_normal(m) * 2, rng.standard_normal((k, m)), rng.standard_normal(k))
        for _ in range(count)
    ]


@pytest.mark.parametrize("solver", ["native", "daqp"])
def test_four_threads_give_exactly_the_single_threaded_answers(solver):
    import threading

    problems = [_problems(seed, 2000) for seed in range(4)]

    def run(probs):
        flt = QPFilter(-np.ones(3), np.ones(3), weights=[1.0, 2.0, 0.5], solver=solver)
        out = [flt.solve(*p) for p in probs]
        U = np.array([p[0] for p in probs])
        A = np.array([p[1] for p in probs])
        b = np.array([p[2] for p in probs])
        res = solve_batch(flt, U, A, b)
        return np.array([r.u for r in out]), [str(r.status) for r in out], res.u, res.status

    want = [run(p) for p in problems]
    got: list = [None] * 4

    def worker(i):
        got[i] = run(problems[i])

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for w, g in zip(want, got):
        np.testing.assert_array_equal(g[0], w[0])
        assert g[1] == w[1]
        np.testing.assert_array_equal(g[2], w[2])
        np.testing.assert_array_equal(g[3], w[3])
    assert "relaxed" in want[0][1] and "optimal" in want[0][1]


@pytest.mark.parametrize("solver", [*SOLVERS, "qpsolvers:daqp"])
def test_filter_pickles_cloudpickles_and_deepcopies_with_identical_answers(solver):
    import copy
    import pickle

    if solver not in available_solvers():
        pytest.skip(f"{solver} not installed")
    cloudpickle = pytest.importorskip("cloudpickle")
    opts = {"max_iter": 500} if solver == "native" else None
    flt = QPFilter(-np.ones(3), np.ones(3), weights=[1.0, 2.0, 0.5], solver=solver, solver_options=opts)
    probs = _problems(3, 30)
    want = [flt.solve(*p) for p in probs]  # the prepared path exists now: it must not block copying
    for clone in (
        pickle.loads(pickle.dumps(flt)),
        cloudpickle.loads(cloudpickle.dumps(flt)),
        copy.deepcopy(flt),
    ):
        assert (
            clone.backend.given_options == flt.backend.given_options and clone.solver_name == flt.solver_name
        )
        for p, w in zip(probs, want):
            g = clone.solve(*p)
            assert g.status == w.status
            if solver == "proxsuite":  # ProxQP differs in the last bits between repeated identical calls
                np.testing.assert_allclose(g.u, w.u, rtol=1e-9, atol=1e-12)
            else:
                np.testing.assert_array_equal(g.u, w.u)


@pytest.mark.parametrize("solver", SOLVERS)
def test_least_violation_is_exact_when_it_lies_inside_the_box(solver):
    """Two contradictory rows u >= 2.5, u <= 0.5 in [-1, 2.4]: least squares at u = 1.5, slacks (1, 1)."""
    flt = QPFilter([-1.0], [2.4], weights=[[0.13]], solver=solver)
    A, b = np.array([[-3.0], [2.0]]), np.array([-7.5, 1.0])
    for u_req in (-1.0, 0.0, 1e3, -1e300):
        res = flt.solve(np.array([u_req]), A, b)
        assert res.status == "relaxed"
        np.testing.assert_allclose(res.slacks, [1.0, 1.0], atol=1e-9)
        assert res.u[0] == pytest.approx(1.5, abs=1e-9)


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_far_vacuous_row_changes_nothing_and_inexact_answers_are_verified(solver):
    """An ACC state (shield env step 187, request -1e20): a row with a tiny coefficient and a huge
    normalised bound once widened the request box, and proxsuite's "solved" was 5e-5 outside the box."""
    flt = QPFilter([-1.0], [1.0], solver=solver)
    A, b = (
        np.array([[5.2974000000000006], [0.005614696088477161]]),
        np.array([420.84959853658654, 396.9935862304743]),
    )
    for u_req in (-1e20, -1e300, -2.0):
        res = flt.solve(np.array([u_req]), A, b)
        assert res.status == "optimal" and -1.0 <= res.u[0] <= -1.0 + 1e-9, res


# ----------------------------------------------------------------- priority tiers, vanished rows
def _spill_problem():
    """Two inputs in [-1, 1]²: rows u0 ≤ 0.5, u0 ≥ -0.5 and u0 ≥ 2 (no box point meets the last).
    One tier shares the violation between the first and the last; with tiers the lower takes it."""
    A = np.array([[1.0, 0.0], [-1.0, 0.0], [-1.0, 0.0]])
    b = np.array([0.5, 0.5, -2.0])
    return np.array([0.3, 0.9]), A, b


@pytest.mark.parametrize("solver", SOLVERS)
def test_tiers_keep_the_top_tier_and_spill_nothing_into_it(solver):
    u_req, A, b = _spill_problem()
    flat = QPFilter([-1, -1], [1, 1], solver=solver).solve(u_req, A, b)
    assert flat.status == "relaxed"
    assert flat.slacks[0] > 0.1  # one tier: the hard row gives up some of its bound
    tiered = QPFilter([-1, -1], [1, 1], solver=solver, priorities=[1, 0, 0]).solve(u_req, A, b)
    assert tiered.status == "relaxed"
    assert tiered.slacks[0] <= 1e-9 and tiered.slacks[1] <= 1e-9
    np.testing.assert_allclose(tiered.u, [0.5, 0.9], atol=1e-6)  # then the closest to the request
    np.testing.assert_allclose(tiered.slacks[2], 1.5, atol=1e-6)
    # three tiers, the conflicting pair split: the higher of the pair wins
    three = QPFilter([-1, -1], [1, 1], solver=solver, priorities=[0, 2, 1]).solve(u_req, A, b)
    # u0 ≥ -0.5 kept, u0 ≥ 2 next (the box edge u0 = 1), u0 ≤ 0.5 last: it takes what is left
    np.testing.assert_allclose(three.u[0], 1.0, atol=1e-6)
    assert three.slacks[1] <= 1e-9
    np.testing.assert_allclose(three.slacks[[0, 2]], [0.5, 1.0], atol=1e-6)


def test_one_tier_is_the_flat_relaxation_bit_for_bit():
    u_req, A, b = _spill_problem()
    flat = QPFilter([-1, -1], [1, 1]).solve(u_req, A, b)
    same = QPFilter([-1, -1], [1, 1], priorities=[3, 3, 3]).solve(u_req, A, b)
    assert same.u.tobytes() == flat.u.tobytes() and same.slacks.tobytes() == flat.slacks.tobytes()


def test_tiers_in_the_batch_path_match_the_single_filter():
    u_req, A, b = _spill_problem()
    U = np.stack([u_req, [0.0, 0.0], [-0.2, 0.4]])
    AA = np.stack([A, A, A])
    bb = np.stack([b, b, np.array([0.5, 0.5, 0.0])])  # the last one is feasible
    for solver in [s for s in ("native", "daqp") if s in SOLVERS]:
        flt = QPFilter([-1, -1], [1, 1], solver=solver, priorities=[1, 1, 0])
        res = solve_batch(flt, U, AA, bb)
        for i in range(3):
            one = flt.solve(U[i], AA[i], bb[i])
            np.testing.assert_allclose(res.u[i], one.u, atol=1e-9)
            assert res.status_names[i] == one.status
        assert list(res.status_names) == ["relaxed", "relaxed", "optimal"]


def test_priorities_are_checked():
    with pytest.raises(TypeError, match="priorities"):
        QPFilter([-1], [1], priorities=[0, 1.5])
    flt = QPFilter([-1, -1], [1, 1], priorities=[1, 0])
    u_req, A, b = _spill_problem()  # three rows, the filter knows two: an infeasible call says so
    with pytest.raises(ValueError, match="priorities cover 2 rows"):
        flt.solve(u_req, A, b)


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_vanished_row_within_tolerance_is_dropped_beyond_it_is_infeasible(solver):
    flt = QPFilter([-1, -1], [1, 1], solver=solver)
    A = np.array([[1.0, 0.0], [3e-13, 0.0]])
    for b_zero in (-1e-13, 0.0, 1e-13, 5.0):  # holds (0·u ≤ b within 1e-9): dropped, whatever its scale
        res = flt.solve(np.array([0.8, 0.1]), A, np.array([0.5, b_zero]))
        assert res.status == "optimal", b_zero
        np.testing.assert_allclose(res.u, [0.5, 0.1], atol=1e-9)
        batch = solve_batch(flt, np.array([[0.8, 0.1]]), A[None], np.array([[0.5, b_zero]]))
        assert batch.status_names[0] == "optimal"
        np.testing.assert_allclose(batch.u[0], [0.5, 0.1], atol=1e-9)
    res = flt.solve(np.array([0.8, 0.1]), A, np.array([0.5, -1e-6]))  # beyond the tolerance
    assert res.status == "relaxed" and res.slack > 0
    batch = solve_batch(flt, np.array([[0.8, 0.1]]), A[None], np.array([[0.5, -1e-6]]))
    assert batch.status_names[0] != "optimal"
