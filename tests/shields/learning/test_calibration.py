"""Held-out coverage of the residual bound and the split-conformal β (shields.learning.calibration)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import betabinom

from scripts.gp_calibration import dataset, two_input_problem
from shields.learning import AffineGP, ResidualDataset
from shields.learning.calibration import (
    conformal_beta,
    conformal_quantile,
    coverage,
    normalised_residuals,
    split_holdout,
)

DELTA = 0.01
N_FIT, N_CAL, N_TEST = 200, 2000, 2000
SEEDS = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def fitted():
    """Per seed: a GP fitted on 200 noisy points, a calibration set and a fresh test set (noise-free
    true residuals), all i.i.d. from the same distribution (so exchangeable)."""
    out = {}
    for seed in SEEDS:
        rng = np.random.default_rng(seed)
        gp = AffineGP(1, 2, max_points=N_FIT)
        gp.fit(dataset(*two_input_problem(rng, N_FIT, noise=0.01)))
        out[seed] = (gp, dataset(*two_input_problem(rng, N_CAL)), dataset(*two_input_problem(rng, N_TEST)))
    return out


def slack_threshold(n_cal: int, n_test: int, delta: float, risk: float = 1e-3) -> float:
    """Lowest test coverage the split-conformal β reaches with probability ``1 − risk`` per seed:
    given the calibration set its coverage is Beta(k, n + 1 − k), ``k = ⌈(n + 1)(1 − δ)⌉``, so the
    number of covered test points is beta-binomial (Angelopoulos & Bates 2021, §3.2)."""
    k = math.ceil((n_cal + 1) * (1 - delta) - 1e-9)
    return float(betabinom.ppf(risk, n_test, k, n_cal + 1 - k)) / n_test


def test_gaussian_beta_under_covers_a_fresh_two_input_problem_where_conformal_beta_holds(fitted):
    """β = Φ⁻¹(0.99) = 2.326 falls short of 99 % on some seed (and of the conformal test's threshold);
    the conformal β from 2000 held-out points reaches ≥ 1 − δ − slack on fresh points on every seed.

    Slack: the 0.1 % quantile of the beta-binomial law of the test coverage (0.978 for 2000 calibration
    and 2000 test points at δ = 0.01), computed, not tuned."""
    thr = slack_threshold(N_CAL, N_TEST, DELTA)
    assert 0.975 < thr < 0.99
    gauss, conf, betas = [], [], []
    for seed in SEEDS:
        gp, cal, test = fitted[seed]
        gauss.append(coverage(gp, test, 2.326).overall)
        b = conformal_beta(gp, cal, DELTA)
        betas.append(b)
        conf.append(coverage(gp, test, b).overall)
    assert min(gauss) < 1 - DELTA  # the Gaussian β's stated 99 % does not hold on every seed
    assert min(gauss) < thr  # it would fail the check the conformal β passes
    assert min(conf) >= thr, (conf, thr)
    assert np.mean(conf) >= 1 - DELTA - 0.005  # averaged over seeds, closer to the nominal 1 − δ
    assert max(betas) > 2.326  # on the under-covered seed the conformal β is larger than Gaussian


def test_coverage_counts_the_lower_side_exactly():
    """A predictor with known mean and σ: coverage is the fraction with z ≥ μ − βσ, per row."""

    class Fixed:
        def predict(self, x, p):
            return np.array([[1.0, 0.0], [0.0, 2.0]]), np.array([[[0.5], [0.0]], [[0.0], [0.0]]])

    X = np.zeros((4, 1))
    U = np.array([[0.0], [0.0], [1.0], [1.0]])
    z = np.array([[1.0 - 1.0 - 1e-9, 5.0], [1.0 - 0.99, 2.0], [1.0, 1.9], [-3.0, 2.1]])  # β σ = 1.0 on row 0
    data = ResidualDataset(
        X, np.zeros((4, 0)), U, z, np.ones_like(z, bool), z, np.zeros(4, int), ("a", "b"), 0.1
    )
    c = coverage(Fixed(), data, beta=2.0)
    assert c.per_row.tolist() == [0.5, 0.75]  # row 0: points 1, 2; row 1 (σ = 0): z ≥ μ at 0, 1, 3
    assert c.overall == 5 / 8 and c.worst == 0.5 and c.n.tolist() == [4, 4]
    r = normalised_residuals(Fixed(), data)
    assert r[1, 0] == pytest.approx(0.99 / 0.5, rel=1e-12) and r[2, 1] == math.inf and r[0, 1] == -math.inf


def test_conformal_quantile_is_the_k_th_smallest_score_and_needs_enough_points():
    s = np.arange(1.0, 100.0)  # 99 scores
    assert conformal_quantile(s, 0.01) == 99.0  # k = ⌈100 · 0.99⌉ = 99
    assert conformal_quantile(np.arange(1.0, 201.0), 0.05) == 191.0  # k = ⌈201 · 0.95⌉ = 191
    with pytest.raises(ValueError, match="at least 99 held-out points, got 98"):
        conformal_quantile(np.arange(98.0), 0.01)
    with pytest.raises(ValueError, match="delta"):
        conformal_quantile(s, 1.0)


def test_fit_with_holdout_stores_the_held_out_calibration_and_split_by_episode():
    rng = np.random.default_rng(100000)
    X, U, z = two_input_problem(rng, 240, noise=0.01)
    data = dataset(X, U, z, episode=np.repeat(np.arange(4), 60))
    fit, held, how = split_holdout(data, 0.25, seed=7)
    assert how == "episodes" and len(held) == 60 and np.unique(held.episode).size == 1
    assert set(np.unique(fit.episode)).isdisjoint(np.unique(held.episode))
    gp = AffineGP(1, 2, max_points=200, maxiter=30)
    gp.fit(data, holdout=0.25, seed=7, delta=0.05)
    cal = gp.calibration
    assert cal is not None and cal.n_held == 60 and cal.n_train == 180 and cal.split == "episodes"
    assert cal.coverage_gaussian.overall == coverage(gp, held, cal.gaussian_beta).overall
    assert cal.conformal_beta == max(conformal_beta(gp, held, 0.05), 0.0)
    assert gp.n_points == [180]  # fitted on the rest only
    gp.fit(data)
    assert gp.calibration is None
    one = dataset(X, U, z)
    _, held1, how1 = split_holdout(one, 0.5, seed=0, block=40)
    assert how1 == "blocks" and len(held1) == 120 and np.unique(held1.episode).size == 3
    with pytest.raises(ValueError, match="holdout"):
        split_holdout(one, 1.5)


def test_batched_residuals_equal_the_per_point_prediction(fitted):
    gp, _, test = fitted[SEEDS[0]]

    class PerPoint:  # no residual_batch: the generic loop through predict()
        def predict(self, x, p):
            return gp.predict(x, p)

    sub = dataset(test.states[:200], test.inputs[:200], test.targets[:200, 0])
    a, b = normalised_residuals(gp, sub), normalised_residuals(PerPoint(), sub)
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
