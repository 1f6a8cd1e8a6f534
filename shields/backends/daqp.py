"""``"daqp"``: the dual active-set solver daqp (Arnström, Bemporad & Axehill, IEEE TAC 2022).

Exact to machine precision on these tiny dense problems; about 20 µs per solve through its Python API
and the filter (20.3 and 23.4 µs on 2 and 16 rows in ``safe-envs-bench --sections shield`` on the
otherwise idle 2-core machine, README's solver table; about 50 µs on that machine shared with other
jobs). It is what ``"auto"`` picks without a C compiler, and the fallback of ``"native"``.

Options: any daqp setting, passed to ``daqp.solve`` only when given (daqp's own defaults otherwise):
``primal_tol=1e-6, dual_tol=1e-12, zero_tol=1e-11, pivot_tol=1e-8, progress_tol=1e-14, cycle_tol=10,
iter_limit=10000, rho_soft=1e-6, rel_subopt=0, abs_subopt=0, sing_tol=3.7e-11, refactor_tol=1e-9,
time_limit=0`` (daqp 0.11; see https://darnstrom.github.io/daqp/parameters).

Limits: ``iter_limit`` active-set iterations (10 000 by default) and ``time_limit`` seconds (0: none).
Hitting either gives an uncertified answer (exit flag −4 and the like): the filter reports
``solver_error``, never ``optimal``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shields.backends.base import QPBackend, QPSolution, Status, missing_package

__all__ = ["DaqpBackend"]

_INF = 1e30  # daqp's bound for "no bound"

# daqp exit flags: 1 optimal, 2 soft optimal, -1 infeasible (proved), -2 cycling, -3 unbounded,
# -4 iteration limit, -5 non-convex, -6 overdetermined initial active set.
_OPTIMAL, _INFEASIBLE = 1, -1
_SOLVED, _FAILED = Status.OPTIMAL, Status.INFEASIBLE


class DaqpBackend(QPBackend):
    """daqp through its Python API (module docstring)."""

    name = "daqp"
    default_options = {
        "primal_tol": 1e-6,
        "dual_tol": 1e-12,
        "zero_tol": 1e-11,
        "pivot_tol": 1e-8,
        "progress_tol": 1e-14,
        "cycle_tol": 10,
        "iter_limit": 10_000,
        "rho_soft": 1e-6,
        "rel_subopt": 0.0,
        "abs_subopt": 0.0,
        "sing_tol": 3.7e-11,
        "refactor_tol": 1e-9,
        "time_limit": 0.0,
    }

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        import daqp

        self._solve = daqp.solve
        self._settings = self.given_options  # only what was given: daqp's own defaults otherwise

    @classmethod
    def check_available(cls) -> None:
        try:
            import daqp  # noqa: F401
        except ImportError as exc:  # pragma: no cover - daqp is a core dependency
            raise missing_package("daqp", cls.name) from exc

    def solve(self, H, q, A, b, lb, ub) -> QPSolution:
        n = H.shape[0]
        bu = np.concatenate([np.minimum(ub, _INF), b])
        bl = np.concatenate([np.maximum(lb, -_INF), np.full(b.shape[0], -_INF)])
        sense = np.zeros(bu.shape[0], dtype=np.int32)
        A = A if A.size else np.zeros((0, n))
        if self._settings:
            z, _, flag, info = self._solve(H, q, A, bu, bl, sense, **self._settings)
        else:  # the plain call: keyword parsing costs ≈ 0.5 µs per solve
            z, _, flag, info = self._solve(H, q, A, bu, bl, sense)
        iterations = int(info.get("iterations", -1))
        if flag == _OPTIMAL:
            return QPSolution(np.asarray(z), _SOLVED, iterations)
        return QPSolution(np.asarray(z), _FAILED, iterations, flag == _INFEASIBLE)
