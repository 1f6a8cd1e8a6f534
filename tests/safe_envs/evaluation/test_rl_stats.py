"""rliable's estimators (Agarwal et al. 2021): IQM, probability of improvement, stratified bootstrap."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from safe_envs.evaluation.rl_stats import interval_estimate, iqm, probability_of_improvement


def test_iqm_is_the_mean_of_the_middle_half_of_all_scores():
    scores = np.array([[0.0, 100.0], [1.0, 2.0], [3.0, 4.0], [5.0, -50.0]])  # 8 scores, middle 4: 1..4
    assert iqm(scores) == pytest.approx(2.5, abs=1e-12)
    assert iqm([7.0]) == 7.0
    with pytest.raises(ValueError, match="NaN"):
        iqm([1.0, np.nan])
    with pytest.raises(ValueError, match="shape"):
        iqm(np.zeros((2, 2, 2)))


def test_probability_of_improvement_is_mann_whitney_u_over_nm_averaged_over_tasks():
    rng = np.random.default_rng(100_000)
    x, y = rng.normal(size=(5, 3)), rng.normal(size=(4, 3)) + 0.3
    y[0, 1] = x[2, 1]  # a tie counts one half
    expected = np.mean(
        [stats.mannwhitneyu(x[:, j], y[:, j], alternative="greater").statistic / 20 for j in range(3)]
    )
    assert probability_of_improvement(x, y) == pytest.approx(expected, abs=1e-12)
    assert probability_of_improvement(x + 100, x) == 1.0
    assert probability_of_improvement(x, x) == pytest.approx(0.5, abs=1e-12)
    with pytest.raises(ValueError, match="tasks"):
        probability_of_improvement(x, y[:, :2])


def test_stratified_bootstrap_resamples_runs_within_each_task():
    # task 0 is constant 0, task 1 constant 10: a stratified replicate always holds 3 of each, so the
    # mean is exactly 5 in every replicate (an unstratified one would vary)
    scores = np.array([[0.0, 10.0]] * 3)
    assert interval_estimate(lambda m: float(np.mean(m)), scores, reps=200, seed=1) == (5.0, 5.0)
    x = np.random.default_rng(100_001).normal(size=(20, 1))
    lo, hi = interval_estimate(iqm, x, reps=2000, seed=0)
    assert lo < iqm(x) < hi
    wide = interval_estimate(iqm, x[:5], reps=2000, seed=0)
    assert wide[1] - wide[0] > hi - lo  # fewer runs, a wider interval
    # the vectorised IQM path draws exactly what the generic loop draws
    assert interval_estimate(iqm, x[:5], reps=300, seed=3) == interval_estimate(
        lambda m: iqm(m), x[:5], reps=300, seed=3
    )


def test_interval_of_two_matrices_and_bad_arguments():
    x = np.arange(5.0)[:, None]
    lo, hi = interval_estimate(probability_of_improvement, x + 10, x, reps=100)
    assert (lo, hi) == (1.0, 1.0)
    with pytest.raises(ValueError, match="reps"):
        interval_estimate(iqm, x, reps=0)
    with pytest.raises(ValueError, match="confidence"):
        interval_estimate(iqm, x, confidence=1.0)
