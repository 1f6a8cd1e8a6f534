"""``"proxsuite"``: ProxQP (Bambade et al., RSS 2022), dense, from the proxsuite package.

With proxsuite's default settings the stopping test ignores the duality gap and reports ``SOLVED`` far
from the optimum on many CBF problems, so our defaults differ on purpose: ``check_duality_gap=True``,
``eps_abs = eps_duality_gap_abs = eps_duality_gap_rel = 1e-9``, ``eps_rel = 0`` and
``eps_primal_inf = 1e-14`` (fewer false "infeasible" answers), ``max_iter = 200`` outer and
``max_iter_in = 50`` inner iterations (proxsuite's own ``max_iter_in = 1500`` per outer iteration let one
solve run 2.8 million iterations, > 5 s). Its median solve is 3–6× daqp's on the problems of
``safe-envs-bench --sections shield`` (README's solver table; 2.5–4.5× in a run on the 2-core machine
shared with other jobs), and on the filter's relaxation problems (``shields.qp``: a least-violation
stage with a Hessian of condition ≈ ``slack_penalty``, then a nearly degenerate feasible set) it often
stops at ``max_iter``; such uncertified answers go to its declared fallback, daqp. A "solved" answer is
verified (rows and box within 1e-9 relative, :func:`~shields.backends.base.violation`): ProxQP's
residual test on the equilibrated problem let an answer 5e-5 outside the box through.

Limits: at most ``max_iter · max_iter_in`` (10⁴) inner iterations per solve (no command here times the
worst case; proxsuite offers no wall-time limit); an answer that is not
``PROXQP_SOLVED`` is uncertified (the filter asks daqp, then reports ``solver_error``).

Options: the keys of :attr:`ProxsuiteBackend.default_options` (proxsuite ``settings`` attributes).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shields.backends.base import VERIFY_TOL, QPBackend, QPSolution, Status, missing_package, violation

__all__ = ["ProxsuiteBackend"]

_INF = 1e30


class ProxsuiteBackend(QPBackend):
    """ProxQP dense (module docstring)."""

    name = "proxsuite"
    fallback = "daqp"
    default_options = {
        "eps_abs": 1e-9,
        "eps_rel": 0.0,
        "check_duality_gap": True,
        "eps_duality_gap_abs": 1e-9,
        "eps_duality_gap_rel": 1e-9,
        "eps_primal_inf": 1e-14,
        "eps_dual_inf": 1e-4,
        "max_iter": 200,
        "max_iter_in": 50,
        "verbose": False,
    }

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        from proxsuite import proxqp

        self._proxqp = proxqp

    @classmethod
    def check_available(cls) -> None:
        try:
            from proxsuite import proxqp  # noqa: F401
        except ImportError as exc:
            raise missing_package("proxsuite", cls.name) from exc

    def solve(self, H, q, A, b, lb, ub) -> QPSolution:
        proxqp = self._proxqp
        n, m = H.shape[0], A.shape[0]
        C = np.vstack([A, np.eye(n)])
        lo = np.concatenate([np.full(m, -_INF), np.maximum(lb, -_INF)])
        hi = np.concatenate([b, np.minimum(ub, _INF)])
        qp = proxqp.dense.QP(n, 0, m + n)
        for key, value in self.options.items():
            setattr(qp.settings, key, value)
        qp.init(H, q, None, None, C, lo, hi)
        qp.solve()
        out = qp.results.info.status
        x, iterations = np.array(qp.results.x), int(qp.results.info.iter)
        if out == proxqp.QPSolverOutput.PROXQP_SOLVED:
            if violation(x, A, b, lb, ub) <= VERIFY_TOL:  # verified; the box then applied exactly
                return QPSolution(np.minimum(np.maximum(x, lb), ub), Status.OPTIMAL, iterations)
            return QPSolution(x, Status.INFEASIBLE, iterations, certified=False)  # "solved", but violating
        certified = out == proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE
        return QPSolution(x, Status.INFEASIBLE, iterations, certified)
