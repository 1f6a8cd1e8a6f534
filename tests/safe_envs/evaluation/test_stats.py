"""Confidence bounds against known values and the binomial tail they solve; the summary's bounds."""

from __future__ import annotations

import math

import pytest

from safe_envs.evaluation.stats import episodes_to_certify, upper_bound
from safe_envs.evaluation.summary import summarise


# ---------------------------------------------------------------- bounds
def test_upper_bound_known_values():
    # 1 − 0.05^{1/30} = 0.09503 (the rule of three gives 3/30 = 0.1)
    assert upper_bound(0, 30) == pytest.approx(0.0950339, abs=1e-7)
    # one-sided 95 % Clopper–Pearson tables: 1 of 10 → 0.3942, 1 of 30 → 0.1486, 2 of 30 → 0.1953
    assert upper_bound(1, 10) == pytest.approx(0.39416, abs=1e-5)
    assert upper_bound(1, 30) == pytest.approx(0.14860, abs=1e-5)
    assert upper_bound(2, 30) == pytest.approx(0.19533, abs=1e-5)
    assert upper_bound(5, 5) == 1.0
    assert upper_bound(0, 30, confidence=0.99) == pytest.approx(1 - 0.01 ** (1 / 30), rel=1e-12)


def test_upper_bound_solves_the_binomial_tail_equation():
    from scipy.stats import binom

    for k, n, conf in [(0, 7, 0.95), (1, 30, 0.95), (3, 50, 0.9), (10, 200, 0.99)]:
        assert binom.cdf(k, n, upper_bound(k, n, conf)) == pytest.approx(1 - conf, abs=1e-9)


def test_rule_of_three_is_the_large_n_approximation():
    # 1 − α^{1/n} = −ln α / n · (1 − |ln α| / (2n) + …): relative error about 1.5 / n at 95 %
    for n in (300, 3000, 30000):
        assert upper_bound(0, n) == pytest.approx(-math.log(0.05) / n, rel=2 / n)
        assert upper_bound(0, n) != pytest.approx(-math.log(0.05) / n, rel=1 / n)
        assert upper_bound(0, n) < 3 / n


def test_episodes_to_certify_is_the_fewest():
    assert episodes_to_certify(0.01) == 299 and episodes_to_certify(1e-3) == 2995
    for p in (0.3, 0.01, 1e-3):
        n = episodes_to_certify(p)
        assert upper_bound(0, n) < p <= upper_bound(0, n - 1)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"k": 3, "n": 2}, ValueError, r"k must be in \[0, n\] = \[0, 2\], got 3"),
        ({"k": 0, "n": 0}, ValueError, "n must be >= 1"),
        ({"k": 0, "n": 5, "confidence": 1.0}, ValueError, r"confidence must be in \(0, 1\)"),
        ({"k": 0.5, "n": 5}, TypeError, "k must be an integer"),
        ({"k": True, "n": 5}, TypeError, "k must be an integer"),
    ],
)
def test_upper_bound_errors_name_the_argument(kwargs, error, match):
    with pytest.raises(error, match=match):
        upper_bound(**kwargs)


def test_episodes_to_certify_errors():
    with pytest.raises(ValueError, match=r"p must be in \(0, 1\).*got 0"):
        episodes_to_certify(0)
    with pytest.raises(TypeError, match="p must be a real number"):
        episodes_to_certify("0.01")  # type: ignore[arg-type]


def test_summarise_reports_the_bounds():
    base = {
        "violation_steps": 0,
        "min_h": 1.0,
        "max_penetration": 0.0,
        "intervention_rate": 0.0,
        "mean_correction": 0.0,
        "relaxed_steps": 0,
        "infeasible_steps": 0,
        "success": True,
        "r": 1.0,
        "l": 10,
        "mean_solve_time_s": 0.0,
    }
    rows = [{**base, "violated": i == 0, "collision": False} for i in range(30)]
    s = summarise(rows)
    assert s["violation_ub"] == upper_bound(1, 30) and s["collision_ub"] == upper_bound(0, 30)
    assert s["confidence"] == 0.95
    assert summarise(rows, confidence=0.99)["collision_ub"] == upper_bound(0, 30, 0.99)
    with pytest.raises(ValueError, match="confidence"):
        summarise(rows, confidence=0.0)
