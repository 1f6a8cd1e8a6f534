"""One-input cone constraints in closed form: intervals, their intersection and the margin search.

With one input ``u`` a cone ``aᵀū − β‖Lᵀū‖ ≥ 0`` (``ū = [1, u]``, see :mod:`shields.learning.cone`)
is ``g(u) = a0 + a1 u − β √(S00 + 2 S01 u + S11 u²) ≥ 0`` with ``S = L Lᵀ``. ``g`` is concave, so its
super-level sets are intervals; their ends are roots of the quadratic ``(a0 + a1 u)² − β² σ²(u)`` where
``a0 + a1 u ≥ 0``. The functions here work on the six numbers ``(a0, a1, S00, S01, S11, β)`` as Python
floats (cheaper than numpy for scalars).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["g1", "intersect", "interval", "margin_1d", "quad"]

_TOL = 1e-9  # relative feasibility tolerance of the closed form (in condition units, scaled by |a|)
_GRID = 65  # points per refinement level of the one-input margin search (2 levels: box / 64²)
_UNIT = np.linspace(0.0, 1.0, _GRID)

_Q = tuple[float, float, float, float, float, float]  # a0, a1, S00, S01, S11, beta (S = L Lᵀ)


def quad(c: Any) -> _Q:
    """The one-input cone as Python floats: ``g(u) = a0 + a1 u − β √(S00 + 2 S01 u + S11 u²)``."""
    (l0, l1) = c.L.tolist()
    s00 = sum(v * v for v in l0)
    s01 = sum(v * w for v, w in zip(l0, l1, strict=True))
    s11 = sum(w * w for w in l1)
    a0, a1 = c.a.tolist()
    return a0, a1, s00, s01, s11, c.beta


def g1(q: _Q, u: float) -> float:
    """``g(u)`` of the cone ``q``."""
    a0, a1, s00, s01, s11, beta = q
    return a0 + a1 * u - beta * math.sqrt(max(s00 + u * (2.0 * s01 + s11 * u), 0.0))


def interval(q: _Q, lo: float, hi: float, shift: float = 0.0) -> tuple[float, float] | None:
    """``{u ∈ [lo, hi] : g(u) ≥ shift}`` (an interval, ``g`` concave) or ``None`` if empty.

    Its ends are box ends or roots of ``(a0 − shift + a1 u)² − β² σ²(u)`` with ``a0 − shift + a1 u ≥ 0``:
    between consecutive breakpoints ``g − shift`` keeps its sign, tested at the midpoint.
    """
    a0, a1, s00, s01, s11, beta = q
    a0 -= shift
    b2 = beta * beta
    c2, c1, c0 = a1 * a1 - b2 * s11, a0 * a1 - b2 * s01, a0 * a0 - b2 * s00
    pts = []
    if a1 != 0.0:
        pts.append(-a0 / a1)
    if abs(c2) > 1e-14 * (a1 * a1 + b2 * s11 + 1e-300):
        disc = c1 * c1 - c2 * c0
        if disc >= 0.0:
            r = -(c1 + math.copysign(math.sqrt(disc), c1))
            pts.append(r / c2)
            if r != 0.0:
                pts.append(c0 / r)
    elif c1 != 0.0:
        pts.append(-c0 / (2.0 * c1))
    edges = [lo, *sorted(p for p in pts if lo < p < hi), hi]
    tol = _TOL * (abs(a0) + abs(a1) + 1.0)
    first = last = None
    for k in range(len(edges) - 1):
        left, right = edges[k], edges[k + 1]
        if math.isinf(left) and math.isinf(right):
            mid = 0.0
        elif math.isinf(left):
            mid = right - 1.0 - abs(right)
        elif math.isinf(right):
            mid = left + 1.0 + abs(left)
        else:
            mid = 0.5 * (left + right)
        if g1(q, mid) - shift >= -tol:
            first = left if first is None else first
            last = right
    if first is None or last is None:  # maybe one touching point (a root where g = shift)
        for p in edges:
            if math.isfinite(p) and g1(q, p) - shift >= -tol:
                return p, p
        return None
    return first, last


def intersect(qs: list[_Q], lo: float, hi: float, shift: float = 0.0) -> tuple[float, float] | None:
    """``{u ∈ [lo, hi] : g_i(u) ≥ shift ∀ i}`` or ``None`` if empty."""
    left, right = lo, hi
    for q in qs:
        iv = interval(q, lo, hi, shift)
        if iv is None:
            return None
        left, right = max(left, iv[0]), min(right, iv[1])
        if left > right:
            return None
    return left, right


def margin_1d(qs: list[_Q], lo: float, hi: float) -> tuple[float, float]:
    """``(t*, u*)``: the largest worst-row value ``min_i g_i`` over the box and where.

    Grid refinement (2 levels of 65 points, all rows in one numpy evaluation): ``u*`` to within
    ``(hi − lo)/4096``, so ``t*`` is low by at most that times the largest slope of ``g``. An infinite
    bound is replaced by one past every finite interval end (the margin is then over that range).
    """
    if not qs:
        return math.inf, min(max(0.0, lo), hi)
    if math.isinf(lo) or math.isinf(hi):
        ends = [0.0] + [v for v in (lo, hi) if math.isfinite(v)]
        for q in qs:
            iv = interval(q, -math.inf, math.inf)
            if iv is not None:
                ends += [v for v in iv if math.isfinite(v)]
        span = max(ends) - min(ends) + 1.0
        lo = lo if math.isfinite(lo) else min(ends) - span
        hi = hi if math.isfinite(hi) else max(ends) + span
    Q = np.array(qs)
    a0, a1, s00, s01, s11, beta = (Q[:, k : k + 1] for k in range(6))
    left, right = lo, hi
    best_t, best_u = -math.inf, lo
    for _ in range(2):
        u = left + (right - left) * _UNIT
        g = (a0 + a1 * u - beta * np.sqrt(np.abs(s00 + u * (2.0 * s01 + s11 * u)))).min(axis=0)
        k = int(np.argmax(g))
        if g[k] > best_t:
            best_t, best_u = float(g[k]), float(u[k])
        step = (right - left) / (_GRID - 1)
        left, right = max(lo, best_u - step), min(hi, best_u + step)
    return best_t, best_u
