"""The GP-HOCBF shield for a ``gymnasium.vector`` env (T ch. 5; one cone per barrier and sub-env).

:class:`VectorGPCBFShield` is the :class:`~shields.VectorCBFShield` sibling of
:class:`~shields.learning.GPCBFShield`: the nominal rows of all ``N`` sub-envs come from one native
call (:meth:`~shields.ShieldCore.rows_batch`), then each sub-env's cones are built from the residual
predictor and solved — in closed form for one input, with one persistent Clarabel solver otherwise.
The per-sub-env solves run one after another (the one-input closed form costs tens of microseconds;
a vectorised interval computation over the batch is not implemented). The info holds the same keys as
the single-env shield, as ``(N,)`` arrays (``(N, n_barriers)`` for the residual keys).
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from shields.backends import Status
from shields.core import InvalidStateError, rows_finite
from shields.learning.cone import ConeConstraint, ConicFilter, solve_cone_filter
from shields.learning.dataset import ResidualPredictor
from shields.learning.shield import check_beta_predictor, pin_blas_threads
from shields.wrappers.vector import VectorCBFShield

__all__ = ["VectorGPCBFShield"]


class VectorGPCBFShield(VectorCBFShield):
    """Chance-constrained cone filter for every sub-env of a vector env.

    Args:
        env: the vector env (sub-envs provide the safety model and ``state_estimate``).
        predictor: a :class:`~shields.learning.ResidualPredictor` shared by the sub-envs, or ``None``.
        beta, feasibility_margin, soft_penalty, pin_threads: as in :class:`~shields.learning.GPCBFShield`.
        **kwargs: the options of :class:`~shields.VectorCBFShield`.
    """

    def __init__(
        self,
        env: gym.vector.VectorEnv,
        predictor: ResidualPredictor | None = None,
        *,
        beta: float | str = 2.326,
        feasibility_margin: bool = True,
        soft_penalty: float = 1e4,
        pin_threads: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        beta = check_beta_predictor(beta, predictor)
        self.beta, self.predictor, self.want_margin = beta, predictor, bool(feasibility_margin)
        self.conic = ConicFilter(soft_penalty=soft_penalty)
        if pin_threads:
            pin_blas_threads(1)

    def filter_actions(self, actions: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter a batch ``(N, m)`` of actions at the last state estimates (invalid sub-envs: the
        declared fallback, as in :class:`~shields.VectorCBFShield`)."""
        core, n = self.core, self.num_envs
        u_req = core.validate_actions(actions, n)
        X, P, bad = self.current_states()
        ok = np.ones(n, dtype=bool) if bad is None else ~bad
        sm = core.safety_model
        nb, c = sm.n_barriers, sm.input_dim + 1
        u = np.empty(u_req.shape, dtype=core.dtype)
        status = np.full(n, Status.INVALID_INPUT.value, dtype=object)
        slack, dt, margin = np.zeros(n), np.zeros(n), np.full(n, np.nan)
        h_all, mu_all, sd_all = np.full((n, nb), np.nan), np.full((n, nb), np.nan), np.full((n, nb), np.nan)
        idx = np.flatnonzero(ok)
        if idx.size:
            t0 = time.perf_counter()
            h, A, b = core.rows_batch(X[idx], P[idx] if sm.param_dim else None)
            if not rows_finite(A, b):  # the nominal rows of some sub-envs cannot be solved
                over = core.overflowing(A, b)
                if core.on_invalid_state == "raise":
                    Pv = P[idx[over]] if sm.param_dim else None
                    raise core.invalid_rows(X[idx[over]], Pv, A[over], b[over], idx[over].tolist())
                ok[idx[over]] = False
            core.check_rows(A)
            for k, i in enumerate(idx):
                if not ok[i]:
                    continue
                a = np.hstack([b[k][:, None], -A[k]])
                if self.predictor is None:
                    mean, L = np.zeros((nb, c)), np.zeros((nb, c, 1))
                else:
                    mean, L = self.predictor.predict(X[i], P[i] if sm.param_dim else None)
                a = a + mean
                if not (np.isfinite(a).all() and np.isfinite(L).all()):
                    raise ValueError(
                        f"the residual predictor {type(self.predictor).__name__} returned non-finite values "
                        f"for sub-env {i}"
                    )
                names = sm.barrier_names
                cones = [ConeConstraint.unchecked(a[j], L[j], self.beta, names[j]) for j in range(nb)]
                res = solve_cone_filter(
                    u_req[i],
                    core.qp.W,
                    cones,
                    core.qp.u_low,
                    core.qp.u_high,
                    solver=self.conic,
                    margin=self.want_margin,
                )
                u[i] = res.u.astype(core.dtype)
                status[i], slack[i], margin[i] = res.status.value, res.slack, res.feasibility_margin
                ub = np.concatenate([[1.0], res.u])
                mu_all[i] = mean @ ub
                sd_all[i] = np.linalg.norm(np.einsum("bcr,c->br", L, ub), axis=1)
            h_all[idx] = h
            dt[idx] = (time.perf_counter() - t0) / idx.size
            core.record_batch(ok, X[ok], P[ok] if sm.param_dim else None, u[ok], n)
        bad = ~ok
        if bad.any():
            u_bad, _ = core.on_invalid(u_req[bad], self._infos, _invalid(bad), bad)
            u[bad] = u_bad
        info = core.shield_info(u_req, u, status.astype(str), slack, dt, h_all)
        info.update(shield_feasibility_margin=margin, shield_residual_mean=mu_all, shield_residual_std=sd_all)
        return u, info


def _invalid(bad: np.ndarray) -> InvalidStateError:
    return InvalidStateError(f"invalid sub-env rows {np.flatnonzero(bad).tolist()}")
