"""The relaxation of an infeasible CBF-QP: least violation first, by priority tier (T eq. 3.44, 4.38).

When ``A u ≤ b`` (unit rows) and the box ``lb ≤ u ≤ ub`` have no common point, :class:`~shields.qp.QPFilter`
gives up as little safety as it can, whatever the request: the violations ``s = max(A u − b, 0)`` are
made least in the lexicographic order of the rows' *tiers* (:attr:`shields.model.Barrier.priority`,
higher = kept first), and only then is the action closest to the request chosen.

With one tier (every barrier's default) that is one least-squares problem, :func:`relaxed_problem`:
``s* = argmin ‖s‖²`` over ``A u − s ≤ b, s ≥ 0``, box. With tiers ``T_1 > T_2 > …``
(:func:`tiered_least_violation`): stage ``t`` minimises ``‖s_{T_t}‖²`` over the rows of ``T_t``
while the rows of the tiers above hold with the violations the stages before reached
(``A_i u ≤ b_i + s_i``), the tiers below free. So the top tier's violation is exactly the one it has
when it is relaxed alone, a tier is never violated to spare a lower one, and a tier that can be met
together with the tiers above it is met (no violation leaks down-to-up). This is the lexicographic
(pre-emptive) goal programming of multi-objective optimisation, one least-squares problem per tier.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

__all__ = [
    "RETRY_ROOM",
    "ROUND_ROOM",
    "RelaxedQP",
    "relaxed_problem",
    "tier_rows",
    "tiered_least_violation",
    "total_iterations",
]

ROUND_ROOM = 8 * np.finfo(float).eps
"""A later stage's room (relative to the row's scale) for the rounding of ``bn + s`` of the stages before."""
RETRY_ROOM = 1e-11
"""A later stage's room again, when a solver found no point in the thin set of least violation."""

#: ``solve(H, U, A, b, lb, ub) -> (X, optimal, iterations)``: ``N`` feasible backend problems
#: ``min ½ (z − U_i)ᵀ H (z − U_i)  s.t.  A_i z ≤ b_i, lb ≤ z ≤ ub`` (:meth:`shields.qp.QPFilter.relax`)
SolveMany = Callable[..., tuple[np.ndarray, np.ndarray, int]]


def total_iterations(*counts: int) -> int:
    """The sum of the known iteration counts (``-1``: a backend that reports none); ``-1`` if none is known."""
    known = [c for c in counts if c >= 0]
    return sum(known) if known else -1


class RelaxedQP(NamedTuple):
    """Stage 1 of the relaxation in the variables ``z = (u, s)`` (built by :func:`relaxed_problem`).

    A backend problem ``min ½ (z − z_c)ᵀ H (z − z_c)  s.t.  A z ≤ b, lb ≤ z ≤ ub`` whose request ``z_c``
    is :attr:`center` (``q = −H z_c``).
    """

    H: np.ndarray  # (m + k, m + k)
    A: np.ndarray  # (..., k, m + k)
    lb: np.ndarray  # (m + k,)
    ub: np.ndarray  # (m + k,)
    center: np.ndarray  # (m + k,)
    m: int

    def slacks(self, An: np.ndarray, bn: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The violations ``max(An u − bn, 0)`` reached by the ``u`` part of solutions ``z``."""
        u = z[..., : self.m]
        return np.maximum(np.einsum("...ij,...j->...i", An, u) - bn, 0.0)


def relaxed_problem(
    W: np.ndarray, An: np.ndarray, lb: np.ndarray, ub: np.ndarray, slack_penalty: float
) -> RelaxedQP:
    """The least-violation problem over the box, for unit rows ``An (k, m)`` or ``(N, k, m)``::

        min  w̄ ‖s‖² + (w̄/ρ) (u − c)ᵀ (W/w̄) (u − c)   s.t.   An u − s ≤ bn,  s ≥ 0,  lb ≤ u ≤ ub

    with ``w̄ = max|W|``, ``ρ = slack_penalty`` and ``c = clip(0, lb, ub)``. The second term only makes
    the problem strictly convex (every backend needs that): the minimising ``s`` is the unique
    least-squares violation (up to ``O(1/ρ)``), and it does not depend on the request. The right-hand
    side ``bn`` is the problem's own. The one builder of this problem (single and batch paths).
    """
    m, k = W.shape[0], An.shape[-2]
    wbar = float(np.max(np.abs(W)))
    H = np.zeros((m + k, m + k))
    H[:m, :m] = W / slack_penalty
    H[m:, m:] = wbar * np.eye(k)
    AA = np.concatenate([An, np.broadcast_to(-np.eye(k), (*An.shape[:-2], k, k))], axis=-1)
    lo = np.concatenate([lb, np.zeros(k)])
    hi = np.concatenate([ub, np.full(k, np.inf)])
    center = np.concatenate([np.clip(np.zeros(m), lb, ub), np.zeros(k)])
    return RelaxedQP(H, AA, lo, hi, center, m)


def tier_rows(priorities: Sequence[int] | None) -> tuple[np.ndarray, ...] | None:
    """The row indices of each tier, highest priority first; ``None`` for a single tier (or none given).

    Raises:
        TypeError: a priority that is not an int (bool included).
    """
    if priorities is None:
        return None
    prio = tuple(priorities)
    for v in prio:
        if isinstance(v, bool) or not isinstance(v, int | np.integer):
            raise TypeError(f"priorities must be ints, got {v!r} in {prio!r}")
    levels = sorted(set(prio), reverse=True)
    if len(levels) <= 1:
        return None
    arr = np.asarray(prio)
    return tuple(np.flatnonzero(arr == level) for level in levels)


def tiered_least_violation(
    W: np.ndarray,
    An: np.ndarray,
    bn: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    slack_penalty: float,
    tiers: tuple[np.ndarray, ...],
    solve: SolveMany,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Stage 1 of the relaxation by tiers (module docstring), for ``N`` problems of unit rows
    ``An (N, k, m)``, ``bn (N, k)``: ``(u (N, m), violations (N, k), optimal (N,), iterations)``.

    Stage ``t`` first tries to meet tier ``t`` exactly (the plain QP towards ``clip(0, lb, ub)``); where
    it cannot, it is :func:`relaxed_problem` on the rows of tier ``t`` (the same regularisation and one
    proximal step). Both with the rows of the tiers above added as hard rows ``A_i u ≤ b_i + s_i + ε_i``,
    ``s_i`` their violations at the answer of stage ``t − 1`` (which satisfies them: each stage is
    feasible by construction) and ``ε_i = 8 eps · max(1, |b_i| + s_i)`` room for rounding (``1e-11 ·``
    the same when a solver finds no point in that thin set). If the solvers fail the top tier's stage
    (numerically: it is always feasible), ``optimal`` is ``False`` (the caller's numerical-failure path);
    a later stage they fail (a thin, degenerate set of least violation) keeps the answer before it:
    the tiers above keep their least violations, that tier and those below are then only reported.
    """
    N, k, m = An.shape
    order = np.concatenate(tiers)
    if sorted(order.tolist()) != list(range(k)):
        raise ValueError(f"the tiers must partition the {k} rows, got {[t.tolist() for t in tiers]}")
    u = np.broadcast_to(np.clip(np.zeros(m), lo, hi), (N, m)).copy()
    ok = np.ones(N, dtype=bool)
    its = -1
    above = np.zeros(0, dtype=int)
    c = np.broadcast_to(u[:1], (N, m))
    for t, rows in enumerate(tiers):
        A_f, b_f = An[:, rows, :], bn[:, rows]
        try_f = np.ones(N, dtype=bool)
        if above.size:  # the tiers above: hard rows at the violations their stages reached
            s_up = np.maximum(np.einsum("nkm,nm->nk", An[:, above, :], u) - bn[:, above], 0.0)
            room = np.maximum(1.0, np.abs(bn[:, above]) + s_up)
            b_up = bn[:, above] + s_up
            A_f = np.concatenate([An[:, above, :], A_f], axis=-2)
            b_f = np.concatenate([b_up + ROUND_ROOM * room, b_f], axis=-1)
            if t == len(tiers) - 1:  # where the tiers above are met, this is the infeasible QP itself
                try_f = np.any(s_up > 1e-9 * np.maximum(1.0, np.abs(bn[:, above])), axis=1)
        # the tier met exactly where it can be (the least-squares stage leaves an O(1/ρ²) bias)
        u_t, ok_t, it_f = u.copy(), np.zeros(N, dtype=bool), -1
        if try_f.any():
            idx = np.flatnonzero(try_f)
            Xf, ok_t[idx], it_f = solve(W, c[idx], A_f[idx], b_f[idx], lo, hi)
            u_t[idx] = np.clip(Xf, lo, hi)
        sel = np.flatnonzero(~ok_t)
        if sel.size:  # the least violation of the tier, the tiers above held
            rel = relaxed_problem(W, An[sel][:, rows, :], lo, hi, slack_penalty)
            A_t, bt = rel.A, bn[sel][:, rows]
            br = bt
            if above.size:
                n_up = above.size
                hard = np.concatenate([An[sel][:, above, :], np.zeros((sel.size, n_up, rows.size))], axis=-1)
                A_t = np.concatenate([hard, A_t], axis=-2)
                bt = np.concatenate([(b_up + ROUND_ROOM * room)[sel], bt], axis=-1)
                br = np.concatenate([(b_up + RETRY_ROOM * room)[sel], br], axis=-1)
            center = np.broadcast_to(rel.center, (sel.size, rel.center.size))
            X, ok_s, it = solve(rel.H, center, A_t, bt, rel.lb, rel.ub)
            redo = np.flatnonzero(~ok_s) if above.size else np.zeros(0, dtype=int)
            if redo.size:  # e.g. a degenerate vertex of the thin set: retry with room for the solver
                X[redo], ok_s[redo], _ = solve(rel.H, center[redo], A_t[redo], br[redo], rel.lb, rel.ub)
            prox = center.copy()  # one proximal step, as with a single tier (QPFilter.relax)
            prox[:, :m] = np.where(ok_s[:, None], X[:, :m], prox[:, :m])
            Xp, ok_p, it_p = solve(rel.H, prox, A_t, br if redo.size else bt, rel.lb, rel.ub)
            X = np.where((ok_s & ok_p)[:, None], Xp, X)
            u_t[sel], ok_t[sel] = np.clip(X[:, :m], lo, hi), ok_s
            it_f = total_iterations(it_f, it, it_p)
        its = total_iterations(its, it_f)
        if t == 0:
            u, ok = u_t, ok_t
        else:  # a failed later stage keeps the answer before it: the tiers above keep their violations
            u = np.where(ok_t[:, None], u_t, u)
        above = np.concatenate([above, rows])
    s = np.maximum(np.einsum("nkm,nm->nk", An, u) - bn, 0.0)
    return u, s, ok, its
