"""The CLF–CBF cone shield of a switching system with learned per-region residuals (T ch. 6).

Each step, at the state estimate ``x`` and parameters ``p`` from ``info``, the shield builds the nominal
rows ``A u ≤ b`` of every certificate of its safety model (``ψ̂ = b − A u``), adds the active region's
learned residual ``Δ = mean · ū`` with ``σ = ‖Lᵀ ū‖`` (a :class:`~shields.learning.ResidualPredictor`,
e.g. :class:`~shields.learning.switching.SwitchingResidualGP`) and solves::

    min ‖u − u_req‖²_W + ρ Σ s_j²
    s.t.  aᵢᵀ ū − β ‖Lᵢᵀ ū‖ ≥ 0          every active CBF row (hard cones)
          aⱼᵀ ū − β ‖Lⱼᵀ ū‖ ≥ −s_j, s_j ≥ 0   every CLF row (soft cones, T ch. 6)
          u in the region's box

with ``a = [b, −A] + mean`` (:func:`shields.learning.cone.solve_cone_filter`). A CLF ``V`` with the
condition ``V̇ ≤ −λ V`` is a row of the same safety model: the "barrier" ``−V`` with gain ``λ``
(``−V̇ − λ V ≥ 0``), marked soft. The region (and its input box) comes from ``region(x, p)``, the
known layout; ``active(x, p)`` may switch CBF rows on and off by region (e.g. a per-region barrier
enforced from a preview distance before its region starts).

The shield also records its transitions: :meth:`SwitchingGPShield.dataset` gives the residual targets
``z = (h(x_{k+1}) − h(x_k))/Δt + α h(x_k) − ψ̂(x_k, u_k)`` of every row (relative degree 1; the forward
difference along the logged trajectory, never the simulator's model), for the next fit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from shields.backends import Status
from shields.learning.cone import ConeConstraint, ConicFilter, solve_cone_filter
from shields.learning.dataset import ResidualDataset, ResidualPredictor
from shields.safety_model import SafetyModel
from shields.stale import StepCounter

__all__ = ["SwitchingGPShield"]

BoolFn = Callable[[np.ndarray, np.ndarray], Any]


class SwitchingGPShield(gym.Wrapper):
    """Soft CLF cones and hard CBF cones at the active region's learned residual (T ch. 6).

    Args:
        env: an env providing ``info["state_estimate"]`` (and ``info["safety_params"]`` if the model
            has parameters) on reset and step.
        safety_model: the nominal, unswitched model whose rows are the CLF and CBF conditions (all of
            relative degree 1), in the predictor's output order.
        predictor: the residual model (``predict(x, p) -> (mean (rows, m+1), L (rows, m+1, r))``);
            ``None``: the nominal rows alone.
        region: ``(x, p) -> r``, the active region (the known layout); default ``predictor.region``.
        step_regions: ``(x, p) -> regions`` the state may reach within the coming hold period (e.g.
            from the speed and the layout); at such a switching step the hard cones of every one of
            them are enforced, in the intersection of their boxes (needs ``predictor.predict_region``).
            Default: the present region only.
        soft: indices of the soft (CLF) rows.
        active: ``(x, p) -> bool (rows,)``, which rows to enforce; default all.
        boxes: per region ``(u_low, u_high)`` (intersected with the action space); default the
            model's box in every region.
        beta: cone multiplier ``β`` (``Φ⁻¹(0.99) = 2.326``: one-sided Gaussian, δ = 1 %).
        soft_penalty: ``ρ``, weight of the squared CLF slack (per squared condition unit, in units of
            the squared action): small, the request dominates; large, the CLF does.
        margin: subtracted from every hard row's condition, in its units (e.g. m/s): a bound on what the
            posterior does not describe — the interpolation error of the mean between data points and
            the finite-difference and sampled-data error of the targets.
        weights: ``W`` of ``‖u − u_req‖²_W`` (``None``: identity).
        intervention_tol: ``shield_intervened`` is ``‖applied − requested‖ > intervention_tol``.
        record: log transitions for :meth:`dataset`.

    Info keys added each step: ``shield_requested``, ``shield_applied``, ``shield_intervened``,
    ``shield_intervention``, ``shield_status``, ``shield_slack`` (largest hard-row violation when
    relaxed), ``shield_soft_slack`` (per row), ``shield_solve_time_s``, ``shield_h`` (nominal rows' ``h``
    on the estimate), ``shield_region``, ``shield_sigma`` (``σ`` of each row at the applied input).
    """

    def __init__(
        self,
        env: gym.Env,
        safety_model: SafetyModel,
        predictor: ResidualPredictor | None = None,
        *,
        region: Callable[[np.ndarray, np.ndarray], int] | None = None,
        step_regions: Callable[[np.ndarray, np.ndarray], Sequence[int]] | None = None,
        soft: Sequence[int] = (),
        active: BoolFn | None = None,
        boxes: Sequence[tuple[Any, Any]] | None = None,
        beta: float = 2.326,
        soft_penalty: float = 1e-2,
        margin: float = 0.0,
        weights: Any = None,
        intervention_tol: float = 1e-6,
        record: bool = True,
        **kwargs: Any,
    ) -> None:
        if kwargs:
            raise TypeError(f"SwitchingGPShield got unknown keyword arguments: {sorted(kwargs)}")
        super().__init__(env)
        if not isinstance(safety_model, SafetyModel):
            raise TypeError(f"safety_model must be a SafetyModel, got {type(safety_model).__name__}")
        if any(r != 1 for r in safety_model.relative_degrees):
            raise ValueError(
                f"SwitchingGPShield needs rows of relative degree 1, got {safety_model.relative_degrees}"
            )
        space = env.action_space
        if not isinstance(space, gym.spaces.Box) or space.shape != (safety_model.input_dim,):
            raise TypeError(
                f"the action space must be a Box of shape ({safety_model.input_dim},), got {space}"
            )
        self.safety_model, self.predictor = safety_model, predictor
        region = region if region is not None else getattr(predictor, "region", None)
        if region is None:
            raise ValueError("give region=(x, p) -> int (or a predictor with a `region` attribute)")
        self.region: Callable[[np.ndarray, np.ndarray], int] = region
        nb = safety_model.n_barriers
        self.soft = tuple(sorted({int(i) for i in soft}))
        if any(not 0 <= i < nb for i in self.soft):
            raise ValueError(f"soft must index the model's {nb} rows, got {soft!r}")
        self.active, self.step_regions = active, step_regions
        lo = np.maximum(space.low.astype(float), safety_model.u_low)
        hi = np.minimum(space.high.astype(float), safety_model.u_high)
        self._boxes = (
            [(lo, hi)]
            if boxes is None
            else [
                (np.maximum(lo, np.asarray(b[0], float)), np.minimum(hi, np.asarray(b[1], float)))
                for b in boxes
            ]
        )
        if not (math.isfinite(beta) and beta >= 0):
            raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
        if not (math.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")
        self.beta, self.weights, self.tol = float(beta), weights, float(intervention_tol)
        self.margin = float(margin)
        self._solver = ConicFilter(soft_penalty=float(soft_penalty))
        gains = [b.ecbf_gains[0] for b in safety_model.barriers] if safety_model.barriers else None
        if gains is None:
            raise ValueError("safety_model carries no barriers (unpickled?); give the original model")
        self._alpha = np.array(gains)
        self.record = bool(record)
        self._info: dict | None = None
        #: the stale-state guard (:mod:`shields.stale`): raises if the env stepped without the shield
        self.step_counter = StepCounter(env)
        self._rows: list[tuple] = []
        self._episode = -1

    # ----------------------------------------------------------------- state and filter
    def _state(self, info: dict) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(info["state_estimate"], dtype=float).reshape(-1)
        p = np.asarray(info.get("safety_params", np.zeros(0)), dtype=float).reshape(-1)
        if not (np.isfinite(x).all() and np.isfinite(p).all()):
            raise ValueError(f"SwitchingGPShield: non-finite state estimate {x} or parameters {p}")
        return x, p

    def filter_action(self, u_req: np.ndarray, x: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, dict]:
        """The filtered input at ``(x, p)`` and the ``shield_*`` info entries."""
        t0 = time.perf_counter()
        sm, m = self.safety_model, self.safety_model.input_dim
        c = sm.constraints(x, p if sm.param_dim else None)
        r = int(self.region(x, p))
        visit = [r] if self.step_regions is None else sorted({int(q) for q in self.step_regions(x, p)} | {r})
        lo, hi = self._box(visit[0])
        for q in visit[1:]:
            lo, hi = np.maximum(lo, self._box(q)[0]), np.minimum(hi, self._box(q)[1])
        on = np.ones(sm.n_barriers, bool) if self.active is None else np.asarray(self.active(x, p), bool)
        rows = [i for i in range(sm.n_barriers) if on[i] or i in self.soft]
        cons, of_row, sig_L = [], [], None
        for q in visit:
            mean, L = self._predict(x, p, q, len(visit) > 1)
            sig_L = L if q == r else sig_L
            for i in rows:
                if q != r and i in self.soft:  # the CLF rows of the present region only
                    continue
                a = np.r_[c.b[i] - (0.0 if i in self.soft else self.margin), -c.A[i]] + mean[i]
                cons.append(ConeConstraint(a, L[i], self.beta, sm.barrier_names[i], i in self.soft))
                of_row.append(i)
        assert sig_L is not None
        L = sig_L
        if m == 1 and np.isfinite(lo).all() and np.isfinite(hi).all():
            u, status, slack, row_slack = self._solve_1d(u_req, cons, float(lo[0]), float(hi[0]))
        else:
            sol = solve_cone_filter(u_req, self.weights, cons, lo, hi, solver=self._solver, margin=False)
            if sol.status == Status.SOLVER_ERROR:  # the conic solver failed: enforce the hard rows alone
                sol = solve_cone_filter(
                    u_req, self.weights, [c for c in cons if not c.soft], lo, hi, margin=False
                )
            u, status, slack, row_slack = sol.u, sol.status, sol.slack, sol.soft_slack
        soft_slack = np.zeros(sm.n_barriers)
        for j, i in enumerate(of_row):
            if cons[j].soft and j < row_slack.size:
                soft_slack[i] = row_slack[j]
        ub = np.r_[1.0, u]
        sigma = np.linalg.norm(np.einsum("bkr,k->br", L, ub), axis=1)
        dev = float(np.linalg.norm(u - u_req))
        return u, {
            "shield_requested": u_req.copy(),
            "shield_applied": u.copy(),
            "shield_intervened": dev > self.tol,
            "shield_intervention": dev,
            "shield_status": status,
            "shield_slack": slack,
            "shield_soft_slack": soft_slack,
            "shield_solve_time_s": time.perf_counter() - t0,
            "shield_h": c.h,
            "shield_region": r,
            "shield_sigma": sigma,
        }

    def _box(self, q: int) -> tuple[np.ndarray, np.ndarray]:
        if len(self._boxes) == 1:
            return self._boxes[0]
        if not 0 <= q < len(self._boxes):
            raise ValueError(f"region {q} has no box: boxes were given for {len(self._boxes)} regions")
        return self._boxes[q]

    def _predict(self, x: np.ndarray, p: np.ndarray, q: int, several: bool) -> tuple[np.ndarray, np.ndarray]:
        """Residual mean and factors of region ``q`` (zeros without a predictor)."""
        sm, m = self.safety_model, self.safety_model.input_dim
        if self.predictor is None:
            return np.zeros((sm.n_barriers, m + 1)), np.zeros((sm.n_barriers, m + 1, 1))
        by_region = getattr(self.predictor, "predict_region", None)
        if by_region is not None:
            return by_region(x, p, q)
        if several:
            raise TypeError("step_regions needs a predictor with predict_region(x, p, region)")
        return self.predictor.predict(x, p)

    def _solve_1d(self, u_req, cons, lo, hi) -> tuple[np.ndarray, Status, float, np.ndarray]:
        """One input: the hard cones' interval (closed form), then the soft rows' penalised slack.

        The hard rows give an interval ``[l, r]`` (projecting the box ends on it, relaxed to the least
        worst-row violation if empty); the objective ``w (u − u_req)² + ρ Σ max(0, −g_j(u))²`` over the
        soft rows is convex in ``u``, minimised on ``[l, r]`` by grid refinement (4 rounds of 65 points).
        """
        hard = [c for c in cons if not c.soft]
        status, l, r = Status.OPTIMAL, lo, hi
        if hard:
            left = solve_cone_filter([lo], None, hard, [lo], [hi], margin=False)
            right = solve_cone_filter([hi], None, hard, [lo], [hi], margin=False)
            status, l, r = left.status, float(left.u[0]), float(right.u[0])
        soft = [c for c in cons if c.soft]
        u = min(max(float(u_req[0]), l), r)  # no soft row to trade against (or a one-point interval)
        w = 1.0 if self.weights is None else float(np.asarray(self.weights, dtype=float).reshape(-1)[0])
        rho = self._solver.soft_penalty
        if soft and r > l:
            A = np.array([c.a for c in soft])  # (s, 2)
            Ls = np.array([c.L for c in soft])  # (s, 2, q)
            B = np.array([c.beta for c in soft])
            ur = float(u_req[0])
            lo_, hi_ = l, r
            best = u
            for _ in range(4):  # convex in u: grid refinement, exact to (r − l)/64⁴
                grid = np.r_[np.linspace(lo_, hi_, 65), best]
                sig = np.linalg.norm(Ls[:, 0, :, None] + Ls[:, 1, :, None] * grid, axis=1)
                short = np.maximum(0.0, B[:, None] * sig - A[:, :1] - A[:, 1:] * grid)
                cost = w * (grid - ur) ** 2 + rho * (short**2).sum(axis=0)
                best = float(grid[int(np.argmin(cost))])
                step = (hi_ - lo_) / 64
                lo_, hi_ = max(l, best - step), min(r, best + step)
            u = best
        g = np.array([c.value(np.array([u])) for c in cons])
        hard_g = [v for v, c in zip(g, cons, strict=True) if not c.soft]
        slack = max(0.0, -min(hard_g)) if hard_g and status is not Status.OPTIMAL else 0.0
        soft_slack = np.array([max(0.0, -v) if c.soft else 0.0 for v, c in zip(g, cons, strict=True)])
        return np.array([u]), status, slack, soft_slack

    # ----------------------------------------------------------------- gym API
    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        obs, info = self.env.reset(**kwargs)
        self.step_counter.seen()
        self._info = info
        self._episode += 1
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict]:
        if self._info is None:
            raise gym.error.ResetNeeded("call reset() before step() on a SwitchingGPShield")
        u_req = np.asarray(action, dtype=float).reshape(-1)
        if u_req.shape != (self.safety_model.input_dim,) or not np.isfinite(u_req).all():
            raise ValueError(f"action must be {self.safety_model.input_dim} finite numbers, got {action!r}")
        self.step_counter.check(type(self.env.unwrapped).__name__)
        x, p = self._state(self._info)
        u, sinfo = self.filter_action(u_req, x, p)
        obs, reward, terminated, truncated, info = self.env.step(u.astype(self.action_space.dtype))
        info = dict(info)
        info.update(sinfo)
        if self.record and not sinfo["shield_status"] == Status.SOLVER_ERROR:
            x1, p1 = self._state(info)
            self._rows.append((self._episode, x, p, u.astype(self.action_space.dtype).astype(float), x1, p1))
        self._info = info
        self.step_counter.seen()  # last: if anything above raised, the next call refuses the old info
        return obs, reward, terminated, truncated, info

    # ----------------------------------------------------------------- data
    def dataset(self, dt: float | None = None) -> ResidualDataset:
        """The recorded transitions as a :class:`~shields.learning.ResidualDataset` (one output per row).

        ``dt``: the hold period, s (default ``env.unwrapped.dt``).
        """
        if not self._rows:
            raise ValueError("no transitions recorded yet: run an episode with record=True first")
        dt = float(getattr(self.env.unwrapped, "dt", math.nan) if dt is None else dt)
        if not dt > 0:
            raise ValueError(f"dt must be > 0 (give dt=...), got {dt!r}")
        sm = self.safety_model
        ep, X, P, U, X1, P1 = (np.array([r[k] for r in self._rows]) for k in range(6))
        usep = sm.param_dim > 0
        c0 = sm.constraints_batch(X, P if usep else None)
        h1 = sm.constraints_batch(X1, P1 if usep else None).h
        psi_hat = c0.b - np.einsum("nbm,nm->nb", c0.A, U)
        z = (h1 - c0.h) / dt + self._alpha * c0.h - psi_hat
        regions = np.array([int(self.region(x, p)) for x, p in zip(X, P, strict=True)])
        regions1 = np.array([int(self.region(x, p)) for x, p in zip(X1, P1, strict=True)])
        valid = np.repeat((regions == regions1)[:, None], sm.n_barriers, axis=1) & np.isfinite(z)
        return ResidualDataset(
            X, P, U, np.where(valid, z, 0.0), valid, np.array(c0.h), ep, sm.barrier_names, dt
        )

    def clear_data(self) -> None:
        """Forget the recorded transitions."""
        self._rows.clear()
