"""Aggregate statistics of RL runs as in rliable (Agarwal et al. 2021): IQM, stratified bootstrap
confidence intervals and the probability of improvement.

Agarwal, Schwarzer, Castro, Courville and Bellemare, "Deep Reinforcement Learning at the Edge of the
Statistical Precipice", NeurIPS 2021, and their ``rliable`` package. Scores are a matrix ``(runs,
tasks)``: one row per training seed, one column per env (task).

* :func:`iqm`: the interquartile mean, the mean of the middle 50 % of all ``runs × tasks`` scores
  (``scipy.stats.trim_mean(scores, 0.25, axis=None)``, rliable's ``aggregate_iqm``);
* :func:`probability_of_improvement`: ``P(X > Y)`` averaged over tasks, each the Mann–Whitney ``U``
  statistic over ``n·m`` (ties count one half; rliable's ``probability_of_improvement``);
* :func:`interval_estimate`: the percentile 95 % confidence interval of any such statistic by the
  *stratified* bootstrap: each replicate resamples the runs of every task with replacement,
  independently per task (and per score matrix), as rliable's ``StratifiedBootstrap``.

Why not ``rliable`` itself: rliable 1.2.0 needs ``arch < 8``; arch 7.2 fails to import with pandas 3
(``deprecate_kwarg`` signature), and arch 8 rejects the ``random_state=None`` keyword that rliable
passes (checked on Python 3.11 with numpy 2.4 and pandas 3.1). The estimators are short; this module
implements them with numpy and scipy and is tested against their definitions
(``tests/safe_envs/evaluation/test_rl_stats.py``).

Example:
    >>> import numpy as np
    >>> scores = np.array([[0.0], [1.0], [2.0], [3.0]])
    >>> float(iqm(scores))  # the middle two of four
    1.5
    >>> float(probability_of_improvement(scores + 10, scores))
    1.0
    >>> lo, hi = interval_estimate(iqm, scores, reps=500, seed=0)
    >>> bool(lo <= 1.5 <= hi)
    True
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from scipy import stats

from safe_envs.typing import ArrayLike

__all__ = ["as_score_matrix", "interval_estimate", "iqm", "probability_of_improvement"]


def as_score_matrix(scores: Any, name: str = "scores") -> np.ndarray:
    """``scores`` as a float ``(runs, tasks)`` matrix: a 1-d array is one task; ``ValueError`` when
    empty, of another rank, or holding a NaN."""
    array = np.asarray(scores, dtype=float)
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2 or array.size == 0:
        raise ValueError(
            f"{name} must be a non-empty (runs, tasks) matrix or 1-d array, got shape {array.shape}"
        )
    if np.isnan(array).any():
        raise ValueError(f"{name} must not hold NaN (drop the missing runs first), got {array.tolist()}")
    return array


def iqm(scores: Any) -> float:
    """Interquartile mean of all scores of a ``(runs, tasks)`` matrix (25 % trimmed from each end)."""
    return float(stats.trim_mean(as_score_matrix(scores), proportiontocut=0.25, axis=None))


def probability_of_improvement(x: ArrayLike, y: ArrayLike) -> float:
    """``P(X > Y) + ½ P(X = Y)`` per task, averaged over tasks; ``x`` ``(n, tasks)``, ``y`` ``(m, tasks)``."""
    a, b = as_score_matrix(x, "x"), as_score_matrix(y, "y")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"x and y must have the same number of tasks, got {a.shape[1]} and {b.shape[1]}")
    # U / (n m) of the Mann-Whitney test, counted over all pairs: (x_i > y_k) + 1/2 (x_i = y_k)
    greater = (a[:, None, :] > b[None, :, :]).mean(axis=(0, 1))
    ties = (a[:, None, :] == b[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(greater + 0.5 * ties))


def interval_estimate(
    statistic: Callable[..., float],
    *scores: Any,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile confidence interval of ``statistic(*scores)`` by the stratified bootstrap.

    Args:
        statistic: a function of one or more ``(runs, tasks)`` matrices (:func:`iqm`,
            :func:`probability_of_improvement`, ``np.mean`` …).
        scores: the matrices; each replicate resamples the rows of every column of every matrix with
            replacement, independently.
        reps: bootstrap replicates (rliable's default is 50 000; 2000 give the 2.5 % and 97.5 %
            quantiles to about ±0.01 of the score range for the 5-seed cells here).
        confidence: the interval's coverage, in ``(0, 1)``.
        seed: the resampling's seed (the interval is reproducible).

    Returns:
        ``(lower, upper)``. A single run per task gives the degenerate interval ``(s, s)``.
    """
    if not scores:
        raise ValueError("interval_estimate needs at least one score matrix")
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
        raise ValueError(f"reps must be an int >= 1, got {reps!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    matrices = [as_score_matrix(s, f"scores[{k}]") for k, s in enumerate(scores)]
    rng = np.random.default_rng(seed)
    if statistic is iqm and len(matrices) == 1:  # vectorised: all replicates in one trim_mean
        m = matrices[0]
        rows = rng.integers(0, m.shape[0], size=(reps, *m.shape))
        batch = m[rows, np.arange(m.shape[1])[None, None, :]].reshape(reps, -1)
        values = stats.trim_mean(batch, proportiontocut=0.25, axis=1)
    else:
        values = np.empty(reps)
        for r in range(reps):
            resampled = [
                m[rng.integers(0, m.shape[0], size=m.shape), np.arange(m.shape[1])] for m in matrices
            ]
            values[r] = statistic(*resampled)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(values, [alpha, 1.0 - alpha])
    return float(lo), float(hi)
