"""Lie-derivative engine: automatic derivatives vs finite differences, relative degree, gains."""

from __future__ import annotations

import numpy as np
import pytest

from shields import Barrier, ControlAffineModel, SafetyModel, ecbf_gains_from_cascade
from shields import symbolic as s


def unicycle_model():
    # x = [px, py, v, theta], u = [a, omega]; an obstacle position as parameter
    return ControlAffineModel(
        "uni",
        4,
        2,
        f=lambda x, p: [x[2] * s.cos(x[3]), x[2] * s.sin(x[3]), 0, 0],
        g=lambda x, p: [[0, 0], [0, 0], [1, 0], [0, 1]],
        u_low=[-1, -1],
        u_high=[1, 1],
        param_dim=2,
    )


def _fd_rhs(model: SafetyModel, x, p, u):
    f, g = model.dynamics(x, p)
    return f + g @ u


def _fd_grad(fun, x, eps=1e-6):
    grad = np.zeros_like(x)
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        grad[i] = (fun(x + d) - fun(x - d)) / (2 * eps)
    return grad


@pytest.mark.parametrize("seed", range(5))
def test_lie_derivatives_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    bar = Barrier("obs", lambda x, p: (x[0] - p[0]) ** 2 + (x[1] - p[1]) ** 2 - 1.0, [1.0, 2.0])
    sm = SafetyModel(unicycle_model(), [bar], name="uni_test")
    assert sm.relative_degrees == (2,)
    x, p, u = rng.normal(size=4), rng.normal(size=2), rng.normal(size=2)
    lie, row = sm.lie_derivatives(0, x, p)
    xdot = _fd_rhs(sm, x, p, u)
    # d/dt L_f^j h along ẋ = f + g u equals L_f^{j+1} h + (L_g L_f^j h) u, the input term only at j = r-1
    for j in range(sm.relative_degrees[0]):
        grad = _fd_grad(lambda z: sm.lie_derivatives(0, z, p)[0][j], x)
        expected = lie[j + 1] + (row @ u if j == sm.relative_degrees[0] - 1 else 0.0)
        assert grad @ xdot == pytest.approx(expected, rel=1e-6, abs=1e-6)
    # the input-free part: L_f^{j} derivative with u=0 has no input term for j < r-1
    grad_h = _fd_grad(lambda z: sm.lie_derivatives(0, z, p)[0][0], x)
    f, g = sm.dynamics(x, p)
    np.testing.assert_allclose(grad_h @ g, 0.0, atol=1e-7)


def test_relative_degree_found_and_checked():
    m = unicycle_model()
    heading = Barrier("heading", lambda x, p: 0.5 - x[3], [2.0], "cbf")
    sm = SafetyModel(m, [heading, Barrier("speed", lambda x, p: 3 - x[2], [1.0], "cbf")], name="uni_rd")
    assert sm.relative_degrees == (1, 1)
    with pytest.raises(ValueError, match="relative degree 2"):
        SafetyModel(m, [Barrier("pos", lambda x, p: x[0], [1.0], "cbf")], name="uni_bad")
    with pytest.raises(ValueError, match="declared relative_degree"):
        SafetyModel(m, [Barrier("pos", lambda x, p: x[0], [1.0], "cbf", relative_degree=1)], name="uni_b2")


def test_no_relative_degree_raises():
    m = unicycle_model()
    with pytest.raises(ValueError, match="no input appears"):
        SafetyModel(m, [Barrier("param", lambda x, p: p[0] ** 2 + 1, [1.0], "cbf")], name="uni_none")


def test_ecbf_gain_check_and_cascade_equivalence():
    # thesis K1 = [1, 2, 2] read as an ECBF gain vector: s^3 + 2 s^2 + 2 s + 1 has complex roots
    with pytest.raises(ValueError, match="real negative poles"):
        Barrier("t", lambda x, p: x[0], [1.0, 2.0, 2.0], "ecbf")
    with pytest.raises(ValueError, match="> 0"):
        Barrier("t", lambda x, p: x[0], [1.0, -2.0], "hocbf")
    # cascade [1, 2, 2]: (s+1)(s+2)(s+2) = s^3 + 5 s^2 + 8 s + 4
    np.testing.assert_allclose(ecbf_gains_from_cascade([1, 2, 2]), [4, 8, 5])
    np.testing.assert_allclose(Barrier("t", lambda x, p: x[0], [4, 4]).ecbf_gains, [16, 8])
    Barrier("ok", lambda x, p: x[0], [16.0, 8.0], "ecbf")  # (s+4)^2: accepted


def test_cascade_rows_equal_manual_cascade():
    """b of the cascade form equals m^r built by hand from the Lie derivatives (T eq. 4.34)."""
    rng = np.random.default_rng(1)
    bar = Barrier("obs", lambda x, p: (x[0] - p[0]) ** 2 + (x[1] - p[1]) ** 2 - 1.0, [1.5, 3.0])
    sm = SafetyModel(unicycle_model(), [bar], name="uni_casc")
    x, p = rng.normal(size=4), rng.normal(size=2)
    (h, h1, h2), row = sm.lie_derivatives(0, x, p)
    k1, k2 = 1.5, 3.0
    # m1 = ḣ + k1 h ; m2 = ṁ1 + k2 m1 = ḧ + (k1 + k2) ḣ + k1 k2 h
    c = sm.constraints(x, p)
    assert c.b[0] == pytest.approx(h2 + (k1 + k2) * h1 + k1 * k2 * h)
    np.testing.assert_allclose(c.A[0], -row)


def test_batch_matches_single():
    rng = np.random.default_rng(2)
    bar = Barrier("obs", lambda x, p: (x[0] - p[0]) ** 2 + (x[1] - p[1]) ** 2 - 1.0, [1.0, 2.0])
    sm = SafetyModel(unicycle_model(), [bar, Barrier("v", lambda x, p: 2 - x[2], [1.0], "cbf")], name="uni_b")
    X, P = rng.normal(size=(7, 4)), rng.normal(size=(7, 2))
    cb = sm.constraints_batch(X, P)
    for i in range(7):
        c = sm.constraints(X[i], P[i])
        np.testing.assert_allclose(cb.A[i], c.A, rtol=1e-12)
        np.testing.assert_allclose(cb.b[i], c.b, rtol=1e-12)
        np.testing.assert_allclose(cb.h[i], c.h, rtol=1e-12)


def test_bad_model_inputs():
    with pytest.raises(ValueError, match="u_low"):
        ControlAffineModel("m", 1, 1, f=lambda x, p: [0], g=lambda x, p: [[1]], u_low=[1], u_high=[0])
    with pytest.raises(TypeError):
        ControlAffineModel("m", 1.5, 1, f=lambda x, p: [0], g=lambda x, p: [[1]], u_low=[0], u_high=[1])
    m = ControlAffineModel("m", 1, 1, f=lambda x, p: [0, 0], g=lambda x, p: [[1]], u_low=[0], u_high=[1])
    with pytest.raises(ValueError, match="f\\(x, p\\)"):
        SafetyModel(m, [Barrier("b", lambda x, p: x[0], [1.0], "cbf")], name="bad_f")
    with pytest.raises(ValueError, match="form"):
        Barrier("b", lambda x, p: x[0], [1.0], "linear")
    sm = SafetyModel(
        ControlAffineModel("m1", 1, 1, f=lambda x, p: [0], g=lambda x, p: [[1]], u_low=[0], u_high=[1]),
        [Barrier("b", lambda x, p: x[0], [1.0], "cbf")],
        name="ok_m1",
    )
    with pytest.raises(ValueError, match="shape"):
        sm.constraints([0.0, 1.0])


def test_vanishing_row_warns_at_build():
    # the input enters through a coefficient that is structurally non-zero but negligible everywhere
    m = ControlAffineModel(
        "van", 1, 1, f=lambda x, p: [0], g=lambda x, p: [[1e-20 * s.sin(x[0])]], u_low=[-1], u_high=[1]
    )
    with pytest.warns(RuntimeWarning, match="vanished"):
        SafetyModel(m, [Barrier("b", lambda x, p: 1 - x[0], [1.0], "cbf")], name="van_m")


def test_interpreter_fallback_matches_native(tmp_path):
    """Without a compiler (SAFE_ENVS_CODEGEN=0) the CasADi interpreter gives the same rows and QP."""
    import json
    import os
    import subprocess
    import sys

    code = (
        "import json, numpy as np, gymnasium as gym, safe_envs\n"
        "from shields import CBFShield\n"
        "env = CBFShield(gym.make('safe_envs/ACC-v2'))\n"
        "sm = env.safety_model\n"
        "c = sm.constraints([0.0, 22.0, 40.0], [14.0])\n"
        "env.reset(seed=0)\n"
        "u, info = env.filter_action(np.ones(1))\n"
        "print(json.dumps([sm.codegen, env.filter.solver_name, c.A.tolist(), c.b.tolist(), u.tolist()]))\n"
    )
    env = {**os.environ, "SAFE_ENVS_CODEGEN": "0", "PYTHONWARNINGS": "ignore"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    backend, solver, A, b, u = json.loads(out.stdout.strip().splitlines()[-1])
    assert backend == "casadi" and solver == "daqp"
    import gymnasium as gym

    import safe_envs  # noqa: F401
    from shields import CBFShield

    ref = CBFShield(gym.make("safe_envs/ACC-v2"))
    c = ref.safety_model.constraints([0.0, 22.0, 40.0], [14.0])
    np.testing.assert_allclose(A, c.A, rtol=1e-12)
    np.testing.assert_allclose(b, c.b, rtol=1e-12)
    ref.reset(seed=0)
    np.testing.assert_allclose(u, ref.filter_action(np.ones(1))[0], atol=1e-6)


def test_constraint_functions_and_qp_solver_share_one_compile_path(monkeypatch):
    """Constraint functions and the C QP solver are both compiled by codegen.compile_library."""
    from shields import codegen
    from shields.backends import native

    seen = []
    real = codegen.compile_library

    def spy(source, name):
        seen.append(name)
        return real(source, name)

    monkeypatch.setattr(codegen, "compile_library", spy)
    sm = SafetyModel(unicycle_model(), [Barrier("v", lambda x, p: 2 - x[2], [1.0], "cbf")], name="uni_path")
    native.native_qp.cache_clear()
    try:
        native.native_qp()
    finally:
        native.native_qp.cache_clear()
    assert seen == [sm._fn_name, "se_qp"]


def test_wrong_length_state_names_the_expected_shape():
    sm = SafetyModel(unicycle_model(), [Barrier("v", lambda x, p: 2 - x[2], [1.0], "cbf")], name="uni_len")
    # the fast path: a wrong length (including one that numpy would broadcast) is refused
    for x in (np.zeros(3), np.zeros(1), np.zeros(5)):
        with pytest.raises(ValueError, match="x must have 4 entries"):
            sm.evaluate(x, np.zeros(2))
    with pytest.raises(ValueError, match="p must have 2 entries"):
        sm.evaluate(np.zeros(4), np.zeros(1))
    with pytest.raises(ValueError, match=r"x must have shape \(4,\), got \(3,\)"):
        sm.constraints(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match=r"P must have shape \(2, 2\), got \(2, 3\)"):
        sm.constraints_batch(np.zeros((2, 4)), np.zeros((2, 3)))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_inputs_to_checked_paths_raise(bad):
    sm = SafetyModel(unicycle_model(), [Barrier("v", lambda x, p: 2 - x[2], [1.0], "cbf")], name="uni_fin")
    x, p = np.zeros(4), np.zeros(2)
    xb, pb = x.copy(), p.copy()
    xb[1], pb[0] = bad, bad
    for call in (sm.constraints, sm.barrier_values, sm.dynamics):
        with pytest.raises(ValueError, match="x must be finite"):
            call(xb, p)
        with pytest.raises(ValueError, match="p must be finite"):
            call(x, pb)
    with pytest.raises(ValueError, match="X must be finite"):
        sm.constraints_batch(np.stack([x, xb]), np.stack([p, p]))
    with pytest.raises(ValueError, match="P must be finite"):
        sm.constraints_batch(np.stack([x, x]), np.stack([p, pb]))
    with pytest.raises(ValueError, match="x must be real numbers"):
        sm.constraints(["a", 0, 0, 0], p)


def test_dynamics_using_p_without_param_dim_is_named():
    def f(x, p):
        return [x[1], p[0]]

    m = ControlAffineModel("pd0", 2, 1, f=f, g=lambda x, p: [[0], [1]], u_low=[-1], u_high=[1])
    with pytest.raises(ValueError, match=r"f\(x, p\) indexes p beyond its 0 entries \(param_dim=0\)"):
        SafetyModel(m, [Barrier("b", lambda x, p: 1 - x[0], [1.0, 1.0])], name="pd0")
    ok = ControlAffineModel(
        "pd1", 2, 1, f=lambda x, p: [x[1], 0], g=lambda x, p: [[0], [1]], u_low=[-1], u_high=[1]
    )
    with pytest.raises(ValueError, match=r"barrier 'b': h\(x, p\) indexes p beyond its 0 entries"):
        SafetyModel(ok, [Barrier("b", lambda x, p: p[0] - x[0], [1.0, 1.0])], name="pd1")
    with pytest.raises(ValueError, match=r"indexes x beyond its 2 entries \(state_dim=2\)"):
        SafetyModel(ok, [Barrier("b", lambda x, p: 1 - x[2], [1.0, 1.0])], name="pd2")


@pytest.mark.parametrize("how", ["pickle", "cloudpickle", "deepcopy"])
def test_safety_model_round_trips_give_identical_rows(how):
    import copy
    import pickle

    cloudpickle = pytest.importorskip("cloudpickle")
    bar = Barrier("obs", lambda x, p: (x[0] - p[0]) ** 2 + (x[1] - p[1]) ** 2 - 1.0, [1.0, 2.0])
    sm = SafetyModel(
        unicycle_model(), [bar, Barrier("v", lambda x, p: 2 - x[2], [1.0], "cbf")], name="uni_pk"
    )
    sm.dynamics(np.zeros(4), np.zeros(2))  # a built lazy function must not block the copy
    if how == "pickle":
        copied = pickle.loads(pickle.dumps(sm))
    elif how == "cloudpickle":
        copied = cloudpickle.loads(cloudpickle.dumps(sm))
    else:
        copied = copy.deepcopy(sm)
    assert copied.codegen == sm.codegen
    rng = np.random.default_rng(3)
    X, P = rng.normal(size=(5, 4)), rng.normal(size=(5, 2))
    for x, p in zip(X, P, strict=True):
        np.testing.assert_array_equal(copied.evaluate(x, p), sm.evaluate(x, p))
        np.testing.assert_array_equal(copied.dynamics(x, p)[1], sm.dynamics(x, p)[1])
    np.testing.assert_array_equal(copied.constraints_batch(X, P).b, sm.constraints_batch(X, P).b)
    # the copy's buffers are its own
    out = sm.evaluate(X[0], P[0])
    before = out.copy()
    copied.evaluate(X[1], P[1])
    np.testing.assert_array_equal(out, before)
    # a NativeFunction alone round trips too
    fn = pickle.loads(pickle.dumps(sm._fn))
    np.testing.assert_array_equal(fn(X[2], P[2]), sm.evaluate(X[2], P[2]))


def test_sampled_form_is_the_taylor_bound_at_the_sample_times():
    """``form="sampled"``: one row, ``b = c · min_j [L_f²h + (2/t_j²) h + (2/t_j) L_f h − t_j M/3]``,
    ``c = t_N²/2`` (double integrator, ``h = 1 − x₀``, relative degree 2); exact when ``M`` bounds
    ``h⃛ = 0``: the row holding means ``x₀(t) ≤ 1`` at every sample time."""
    import numpy as np
    import pytest

    from shields import Barrier, ControlAffineModel, SafetyModel

    m = ControlAffineModel(
        "di_sd", 2, 1, f=lambda x, p: [x[1], 0], g=lambda x, p: [[0], [1]], u_low=[-1], u_high=[1]
    )
    times = [0.1, 0.2]
    bar = Barrier("wall", lambda x, p: 1 - x[0], times, "sampled", remainder=lambda x, p: 0.5 + 0 * x[0])
    sm = SafetyModel(m, [bar], name="di_sd")
    x = np.array([0.9, 0.4])
    c = sm.constraints(x)
    h, hd, M = 0.1, -0.4, 0.5
    rows = [2 / t**2 * h + 2 / t * hd - t * M / 3 for t in times]
    assert c.A[0, 0] == pytest.approx(0.2**2 / 2, rel=1e-12)  # −c·L_g L_f h, L_g L_f h = −1
    assert c.b[0] == pytest.approx(0.2**2 / 2 * min(rows), rel=1e-12)
    u = c.b[0] / c.A[0, 0]  # the largest admissible input: x₀(t) = 0.9 + 0.4 t + u t²/2 ≤ 1 at each t
    assert max(0.9 + 0.4 * t + u * t * t / 2 for t in times) <= 1.0 + 1e-12
    with pytest.raises(ValueError, match="increasing sample times"):
        Barrier("bad", lambda x, p: 1 - x[0], [0.2, 0.1], "sampled")
    with pytest.raises(TypeError, match="only with form='sampled'"):
        Barrier("bad", lambda x, p: 1 - x[0], [1.0, 2.0], "hocbf", remainder=lambda x, p: 0)
