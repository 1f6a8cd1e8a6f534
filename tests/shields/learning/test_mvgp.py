"""Matrix-variate GP (Dhiman et al. 2021): Kronecker posterior vs the dense GP, cone vs Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from shields import Barrier, ControlAffineModel, SafetyModel
from shields.learning.dataset import ResidualDataset
from shields.learning.models.mvgp import MatrixVariateGP, MVGPHyperparameters, MVGPPredictor, dynamics_targets


def _fixed_gp(seed: int = 0, N: int = 12, n: int = 2, m: int = 1):
    rng = np.random.default_rng(seed)
    X, U = rng.uniform(-1, 1, (N, n)), rng.uniform(-1, 1, (N, m))
    Y = rng.normal(size=(N, n))
    Ra, Rb = rng.normal(size=(n, n)), rng.normal(size=(m + 1, m + 1))
    hp = MVGPHyperparameters(
        np.array([0.7, 1.3])[:n], Ra @ Ra.T + 0.1 * np.eye(n), Rb @ Rb.T + 0.1 * np.eye(m + 1), 0.05
    )
    gp = MatrixVariateGP(n, m)
    gp.hyperparameters = hp
    gp.fit(X, U, Y, optimize=False)
    return gp, hp, X, U, Y


def _dense(hp: MVGPHyperparameters, X, U, Y, xs):
    """The GP on all N·n observations written out entry by entry (no Kronecker identity used)."""
    N, n = X.shape
    k = U.shape[1] + 1
    Ub = np.c_[np.ones(N), U]

    def kappa(a, b):
        return float(np.exp(-0.5 * np.sum(((a - b) / hp.lengthscales) ** 2)))

    K = np.zeros((N * n, N * n))
    for i in range(N):
        for j in range(N):
            for a in range(n):
                for b in range(n):
                    K[i * n + a, j * n + b] = Ub[i] @ hp.B @ Ub[j] * hp.A[a, b] * kappa(X[i], X[j])
    K += hp.noise * np.eye(N * n)
    C = np.zeros((k * n, N * n))  # cov(vec F(xs), y): vec column-major, index (column c, output a)
    for c in range(k):
        for a in range(n):
            for j in range(N):
                for b in range(n):
                    C[c * n + a, j * n + b] = (hp.B @ Ub[j])[c] * hp.A[a, b] * kappa(xs, X[j])
    prior = np.array(
        [[hp.B[c, d] * hp.A[a, b] for d in range(k) for b in range(n)] for c in range(k) for a in range(n)]
    )
    mean = C @ np.linalg.solve(K, Y.reshape(-1))
    cov = prior - C @ np.linalg.solve(K, C.T)
    nll = 0.5 * (
        Y.reshape(-1) @ np.linalg.solve(K, Y.reshape(-1))
        + np.linalg.slogdet(K)[1]
        + N * n * np.log(2 * np.pi)
    )
    return mean.reshape(k, n).T, cov, nll


def test_kronecker_posterior_equals_dense_gp():
    gp, hp, X, U, Y = _fixed_gp()
    xs = np.array([0.2, -0.4])
    M, cov, nll = _dense(hp, X, U, Y, xs)
    np.testing.assert_allclose(gp.mean(xs), M, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(gp.covariance(xs), cov, rtol=1e-8, atol=1e-11)
    np.testing.assert_allclose(gp.log_marginal_likelihood(), -nll, rtol=1e-10)
    W = np.array([[1.0, 0.0], [0.3, -2.0]])
    mu, Sigma = gp.projected(xs, W)
    k = 2
    for r, w in enumerate(W):
        np.testing.assert_allclose(mu[r], w @ M, rtol=1e-9, atol=1e-11)
        # Var[wᵀ F ū] = (ū ⊗ w)ᵀ cov (ū ⊗ w): the (c, d) block contracted with w
        S = np.array(
            [[w @ cov[c * 2 : c * 2 + 2, d * 2 : d * 2 + 2] @ w for d in range(k)] for c in range(k)]
        )
        np.testing.assert_allclose(Sigma[r], S, rtol=1e-8, atol=1e-11)


def test_induced_cone_matches_monte_carlo():
    gp, _, _, _, _ = _fixed_gp(seed=3)
    xs, w, ub = np.array([-0.1, 0.5]), np.array([0.5, 1.0]), np.array([1.0, -0.6])
    cov = gp.covariance(xs)
    rng = np.random.default_rng(1)
    F = gp.mean(xs).T.reshape(-1) + rng.multivariate_normal(
        np.zeros(len(cov)), cov, size=40000, method="eigh"
    )
    samples = F.reshape(-1, 2, 2).transpose(0, 2, 1) @ ub @ w  # wᵀ F ū per sample, F (n, 1+m)
    mu, Sigma = gp.projected(xs, w[None])
    mean, sd = float(mu[0] @ ub), float(np.sqrt(ub @ Sigma[0] @ ub))
    assert abs(samples.mean() - mean) < 4 * sd / np.sqrt(len(samples))
    assert abs(samples.std() / sd - 1) < 0.02
    beta = 1.645
    assert abs(np.mean(samples >= mean - beta * sd) - norm.cdf(beta)) < 0.006


def _double_integrator(name: str) -> SafetyModel:
    m = ControlAffineModel(
        name, 2, 1, f=lambda x, p: [x[1], 0], g=lambda x, p: [[0], [1]], u_low=[-5], u_high=[5]
    )
    return SafetyModel(m, [Barrier("wall", lambda x, p: 1 - x[0], gains=[2.0, 3.0])], name=name)


def _fit_predictor(sm: SafetyModel, residual) -> MVGPPredictor:
    rng = np.random.default_rng(0)
    X, U = rng.uniform(-1, 1, (60, 2)), rng.uniform(-1, 1, (60, 1))
    dt = 1e-3  # explicit Euler of the true model: the forward difference is exact
    Xn = X + dt * (np.c_[X[:, 1], U[:, 0]] + residual(X, U))
    pred = MVGPPredictor(sm, max_points=60, fit_points=60)
    pred.fit_transitions(X, U, Xn, None, dt)
    return pred


def test_relative_degree_two_linearisation_exact_for_an_acceleration_residual():
    """ẍ = 0.7 u + 0.3 (input gain and drift error in the acceleration only): ψ₂'s residual is
    ∇(L_f h)·d = −(0.3 − 0.3 u) exactly, which the cone's mean recovers."""
    sm = _double_integrator("mvgp_di_a")
    pred = _fit_predictor(sm, lambda X, U: np.c_[np.zeros(len(X)), 0.3 - 0.3 * U[:, 0]])
    mean, L = pred.predict(np.array([0.2, -0.3]), None)
    np.testing.assert_allclose(mean[0], [-0.3, 0.3], atol=0.02)
    assert mean.shape == (1, 2) and L.shape == (1, 2, 2)
    assert np.linalg.norm(L[0].T @ np.array([1.0, 0.5])) < 0.05


def test_relative_degree_two_linearisation_misses_lower_order_error():
    """A velocity residual ṗ = v + δ enters ψ₂ only through ḣ (−c₁ δ, c₁ = 5 for cascade [2, 3]); the
    linearisation through ∇(L_f h) does not see it: the stated limit of the approximation."""
    sm = _double_integrator("mvgp_di_v")
    delta = 0.2
    pred = _fit_predictor(sm, lambda X, U: np.c_[np.full(len(X), delta), np.zeros(len(X))])
    mean, _ = pred.predict(np.array([0.0, 0.1]), None)
    np.testing.assert_allclose(mean[0], [0.0, 0.0], atol=0.02)  # the true ψ₂ residual is −5 · 0.2 = −1
    np.testing.assert_allclose(pred.gp.mean(np.array([0.0, 0.1]))[0, 0], delta, atol=0.02)  # but F has it


def test_predictor_fits_from_a_residual_dataset_and_checks_inputs():
    sm = _double_integrator("mvgp_di_d")
    rng = np.random.default_rng(2)
    dt, x, rows = 0.01, np.array([0.0, 0.0]), []
    for _ in range(40):
        u = rng.uniform(-1, 1, 1)
        rows.append((x.copy(), u))
        x = x + dt * np.array([x[1], 0.5 * u[0]])  # plant gain 0.5
    X, U = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
    N = len(X)
    ds = ResidualDataset(
        X,
        np.zeros((N, 0)),
        U,
        np.zeros((N, 1)),
        np.ones((N, 1), bool),
        np.zeros((N, 1)),
        np.zeros(N, int),
        ("wall",),
        dt,
    )
    pred = MVGPPredictor(sm)
    pred.fit(ds)
    Y = dynamics_targets(sm, X[:-1], U[:-1], X[1:], None, dt)
    np.testing.assert_allclose(Y[:, 1], -0.5 * U[:-1, 0], atol=1e-12)
    assert pred.gp.n_points == N - 1
    mean, _ = pred.predict(np.array([0.0, 0.0]), None)
    assert abs(mean[0, 1] - 0.5) < 0.1  # ψ residual −(−0.5 u) = +0.5 u
    with pytest.raises(ValueError, match="X, U, Y must have shapes"):
        pred.gp.fit(X, U, Y)
    with pytest.raises(ValueError, match="features"):
        MatrixVariateGP(2, 1, features=[5])
    with pytest.raises(RuntimeError, match="fit"):
        MatrixVariateGP(2, 1).mean(np.zeros(2))


def test_predictor_fit_with_holdout_keeps_transitions_within_blocks():
    """One episode: blocks of 50 rows are held out whole, so every fitted transition is a real step."""
    sm = _double_integrator("mvgp_di_h")
    rng = np.random.default_rng(3)
    dt, x, rows = 0.01, np.array([0.0, 0.0]), []
    for _ in range(200):
        u = rng.uniform(-1, 1, 1)
        rows.append((x.copy(), u))
        x = x + dt * np.array([x[1], 0.5 * u[0]])
    X, U = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
    N = len(X)
    z = 0.5 * U  # the condition's residual targets the coverage is measured on
    ds = ResidualDataset(
        X, np.zeros((N, 0)), U, z, np.ones((N, 1), bool), np.zeros((N, 1)), np.zeros(N, int), ("wall",), dt
    )
    pred = MVGPPredictor(sm, fit_points=40)
    pred.fit(ds, holdout=0.25, seed=1)
    cal = pred.calibration
    assert cal is not None and cal.split == "blocks" and cal.n_held == 50 and cal.n_train == 150
    assert pred.gp.n_points == 147  # 3 fitted blocks of 50 rows, 49 transitions each
    assert cal.coverage_gaussian.n.tolist() == [50]
