"""Confidence bounds on a per-episode event probability (violation, collision).

Episodes on distinct seeds are independent trials of one experiment (the env's start-state and
disturbance distribution, the policy's random draws), so the number ``k`` of episodes with the event in
``n`` is binomial with the unknown per-episode probability ``p``. :func:`upper_bound` is the exact
one-sided Clopper–Pearson upper bound at confidence ``1 − α`` (Clopper and Pearson 1934, "The use of
confidence or fiducial limits illustrated in the case of the binomial", Biometrika 26(4)): the largest
``p`` that still gives ``k`` or fewer events with probability ``α``,

    P[Bin(n, p_U) ≤ k] = α   ⇔   p_U = B⁻¹(1 − α; k + 1, n − k)   (k < n),   p_U = 1 (k = n),

with ``B⁻¹`` the inverse of the regularised incomplete beta function (``scipy.stats.beta.ppf``). At
``k = 0`` it is ``1 − α^{1/n}`` in closed form; its first-order expansion ``−ln α / n`` is the "rule of
three", ``≈ 3/n`` at 95 % (``−ln 0.05 = 2.996``; Hanley and Lippman-Hand 1983, "If nothing goes
wrong, is everything all right?", JAMA 249(13)). So "0 violating episodes of 30" reads as
"``p ≤ 0.095`` at 95 % confidence", and 299 clean episodes are the fewest that put ``p`` below 1 %
(:func:`episodes_to_certify`).

The bound is about the distribution the seeds sample. A fixed scene under a deterministic policy
repeats one episode for every seed (``distinct_episodes = 1``,
:func:`~safe_envs.evaluation.summary.summarise`):
its ``p`` is 0 or 1 and ``n`` copies say no more than one episode does about other scenes.

Example:
    >>> round(upper_bound(0, 30), 4), round(upper_bound(1, 30), 4)
    (0.095, 0.1486)
    >>> episodes_to_certify(0.01), episodes_to_certify(1e-3)
    (299, 2995)
"""

from __future__ import annotations

import math
import numbers

__all__ = ["DEFAULT_CONFIDENCE", "check_confidence", "episodes_to_certify", "upper_bound"]

DEFAULT_CONFIDENCE = 0.95
"""The confidence ``1 − α`` of every reported bound unless told otherwise."""


def check_confidence(confidence: object, name: str = "confidence") -> float:
    """``confidence`` as a float if it is a real number strictly between 0 and 1, else an error naming it."""
    if isinstance(confidence, bool) or not isinstance(confidence, numbers.Real):
        raise TypeError(f"{name} must be a real number in (0, 1), got {confidence!r}")
    value = float(confidence)
    if not 0.0 < value < 1.0:
        raise ValueError(f"{name} must be in (0, 1) (e.g. 0.95), got {confidence!r}")
    return value


def _check_count(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    return int(value)


def upper_bound(k: int, n: int, confidence: float = DEFAULT_CONFIDENCE) -> float:
    """One-sided Clopper–Pearson upper bound on a binomial probability (module docstring).

    Args:
        k: episodes with the event, ``0 ≤ k ≤ n``.
        n: episodes, ``n ≥ 1``.
        confidence: ``1 − α`` in (0, 1).

    Returns:
        ``p_U`` in (0, 1]: ``P[Bin(n, p) ≤ k] ≤ α`` for every ``p > p_U``, so ``p ≤ p_U`` holds with
        confidence ``1 − α``; ``1 − α^{1/n}`` at ``k = 0`` (≈ ``−ln α / n``, the rule of three), 1 at
        ``k = n``.

    Raises:
        TypeError: ``k`` or ``n`` not an integer, ``confidence`` not a real number.
        ValueError: ``n < 1``, ``k`` outside ``[0, n]`` or ``confidence`` outside (0, 1).
    """
    k, n = _check_count("k", k), _check_count("n", n)
    alpha = 1.0 - check_confidence(confidence)
    if n < 1:
        raise ValueError(f"n must be >= 1 episode, got {n}")
    if not 0 <= k <= n:
        raise ValueError(f"k must be in [0, n] = [0, {n}], got {k}")
    if k == n:
        return 1.0
    if k == 0:
        return -math.expm1(math.log(alpha) / n)  # 1 − α^{1/n}, exact and accurate for large n
    from scipy.stats import beta  # scipy is a core dependency; imported here to keep imports light

    return float(beta.ppf(1.0 - alpha, k + 1, n - k))


def episodes_to_certify(p: float, confidence: float = DEFAULT_CONFIDENCE) -> int:
    """The fewest event-free episodes ``n`` with ``upper_bound(0, n, confidence) < p``.

    ``1 − α^{1/n} < p ⇔ n > ln α / ln(1 − p)``, so ``n = ⌊ln α / ln(1 − p)⌋ + 1`` (checked against
    :func:`upper_bound` at the float boundary): 299 for ``p = 0.01`` and 2995 for ``p = 0.001`` at 95 %.

    Raises:
        TypeError, ValueError: ``p`` not a real number in (0, 1); ``confidence`` as :func:`upper_bound`.
    """
    if isinstance(p, bool) or not isinstance(p, numbers.Real):
        raise TypeError(f"p must be a real number in (0, 1), got {p!r}")
    if not 0.0 < float(p) < 1.0:
        raise ValueError(f"p must be in (0, 1) (a per-episode probability, e.g. 0.01), got {p!r}")
    alpha = 1.0 - check_confidence(confidence)
    n = max(1, math.floor(math.log(alpha) / math.log1p(-float(p))) + 1)
    while upper_bound(0, n, confidence) >= p:  # rounding at the boundary
        n += 1
    while n > 1 and upper_bound(0, n - 1, confidence) < p:
        n -= 1
    return n
