"""The affine dot-product GP: posterior against scikit-learn, hyperparameter fit, coverage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shields.learning import AffineGP, ResidualDataset
from shields.learning.models.gp import JITTER, farthest_point_subset


def dataset(X, U, y, h=None):
    n = len(X)
    z = y.reshape(n, 1)
    return ResidualDataset(
        X,
        np.zeros((n, 0)),
        U,
        z,
        np.ones_like(z, bool),
        z if h is None else h,
        np.zeros(n, int),
        ("b",),
        0.01,
    )


def fixed_gp(X, U, y, s2, ell, noise):
    """A GP with given hyperparameters (in the units of the data) and no hyperparameter fit; the GP
    works in standardised features and targets, so the length scales and variances are converted."""
    gp = AffineGP(1, U.shape[1], max_points=len(X), fit_hyperparameters=False)
    ys = float(np.std(y))
    ell_std = np.asarray(ell, dtype=float) / X.std(axis=0)
    gp.theta = [np.log(np.concatenate([np.asarray(s2) / ys**2, np.ravel(ell_std), [noise / ys**2]]))]
    gp.fit(dataset(X, U, y))
    return gp, ys


def sklearn_gp(kernel, X, y, alpha):
    skg = pytest.importorskip("sklearn.gaussian_process")
    return skg.GaussianProcessRegressor(kernel, alpha=alpha, optimizer=None, normalize_y=False).fit(X, y)


def test_posterior_of_phi0_matches_sklearn_when_no_input_acts():
    kernels = pytest.importorskip("sklearn.gaussian_process.kernels")
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, (40, 2))
    y = np.sin(X[:, 0]) + 0.3 * X[:, 1]
    U = np.zeros((40, 1))
    s2, ell, noise = [0.8, 0.5], [[0.7, 1.3], [1.0, 1.0]], 1e-3
    gp, ys = fixed_gp(X, U, y, s2, ell, noise)
    ref = sklearn_gp(
        kernels.ConstantKernel(s2[0], "fixed") * kernels.RBF(ell[0], "fixed"), X, y, noise + JITTER * ys**2
    )
    Xt = rng.uniform(-2, 2, (25, 2))
    mu_ref, sd_ref = ref.predict(Xt, return_std=True)
    for x, m_r, s_r in zip(Xt, mu_ref, sd_ref, strict=True):
        mean, L = gp.predict(x, None)
        cov = L[0] @ L[0].T
        assert mean[0, 0] == pytest.approx(m_r, abs=1e-6)
        assert math.sqrt(cov[0, 0]) == pytest.approx(s_r, abs=1e-6)
        # phi_1 was never excited: its posterior is its prior, uncorrelated with phi0
        assert mean[0, 1] == pytest.approx(0.0, abs=1e-9) and cov[1, 1] == pytest.approx(s2[1], rel=1e-6)


def test_posterior_with_a_held_input_matches_sklearn_sum_kernel():
    kernels = pytest.importorskip("sklearn.gaussian_process.kernels")
    rng = np.random.default_rng(1)
    c = 0.7
    X = rng.uniform(-2, 2, (50, 1))
    U = np.full((50, 1), c)
    y = np.cos(X[:, 0]) + c * (1 + 0.5 * X[:, 0])
    s2, ell, noise = [1.0, 0.6], [[0.8], [1.7]], 1e-3
    gp, ys = fixed_gp(X, U, y, s2, ell, noise)
    k = kernels.ConstantKernel(s2[0], "fixed") * kernels.RBF(ell[0], "fixed") + kernels.ConstantKernel(
        c * c * s2[1], "fixed"
    ) * kernels.RBF(ell[1], "fixed")
    ref = sklearn_gp(k, X, y, noise + JITTER * ys**2)
    Xt = np.linspace(-2.5, 2.5, 21).reshape(-1, 1)
    mu_ref, sd_ref = ref.predict(Xt, return_std=True)
    for x, m_r, s_r in zip(Xt, mu_ref, sd_ref, strict=True):
        mu, sd = gp.residual(x, None, [c])
        assert mu[0] == pytest.approx(m_r, abs=1e-6)
        assert sd[0] == pytest.approx(s_r, abs=1e-6)


def synthetic(rng, n):
    X = rng.uniform(-3, 3, (n, 1))
    U = rng.uniform(-1, 1, (n, 1))
    true = np.sin(X[:, 0]) + (1.0 + 0.5 * np.cos(X[:, 0])) * U[:, 0]
    return X, U, true


def test_fitted_gp_covers_the_true_residual():
    """true residual >= mean - beta sigma at >= 1 - delta of test points (beta = 2.326, delta = 0.01)."""
    rng = np.random.default_rng(2)
    X, U, true = synthetic(rng, 300)
    y = true + 0.01 * rng.normal(size=300)
    gp = AffineGP(1, 1, max_points=150)
    gp.fit(dataset(X, U, y))
    assert gp.n_points == [150]
    Xt, Ut, true_t = synthetic(rng, 1000)
    lower = np.array(
        [gp.residual(x, None, u)[0][0] - 2.326 * gp.residual(x, None, u)[1][0] for x, u in zip(Xt, Ut)]
    )
    mean = np.array([gp.residual(x, None, u)[0][0] for x, u in zip(Xt, Ut)])
    assert np.mean(true_t >= lower) >= 0.99
    assert np.sqrt(np.mean((mean - true_t) ** 2)) < 0.05  # and it is informative


def test_fit_improves_the_marginal_likelihood():
    rng = np.random.default_rng(3)
    X, U, true = synthetic(rng, 80)
    gp = AffineGP(1, 1, max_points=80)
    D2 = gp._sqdist(X)
    Ub = np.hstack([np.ones((80, 1)), U])
    yn = true / np.std(true)
    theta0 = gp._theta0(1)
    nll0, grad = gp._nll(theta0, D2, Ub, yn)
    # analytic gradient against central differences
    eps = 1e-6
    for k in range(theta0.size):
        e = np.zeros_like(theta0)
        e[k] = eps
        fd = (gp._nll(theta0 + e, D2, Ub, yn)[0] - gp._nll(theta0 - e, D2, Ub, yn)[0]) / (2 * eps)
        assert grad[k] == pytest.approx(fd, rel=1e-4, abs=1e-4)
    gp.fit(dataset(X, U, true))
    assert gp._nll(gp.theta[0], D2, Ub, yn)[0] < nll0 - 10


def test_farthest_point_subset_keeps_the_start_and_spreads():
    Z = np.concatenate([np.zeros((50, 1)), np.ones((50, 1))])
    idx = farthest_point_subset(Z, 2, start=3)
    assert 3 in idx and np.ptp(Z[idx]) == 1.0
    assert len(farthest_point_subset(Z, 200, 0)) == 100


def test_unfitted_gp_is_the_nominal_model_and_errors_name_the_argument():
    gp = AffineGP(2, 1)
    mean, L = gp.predict(np.zeros(3), None)
    assert mean.shape == (2, 2) and not L.any()
    with pytest.raises(ValueError, match="kernels"):
        AffineGP(1, 1, kernels="linear")
    with pytest.raises(ValueError, match="outputs"):
        gp.fit(dataset(np.zeros((3, 1)), np.zeros((3, 1)), np.zeros(3)))
