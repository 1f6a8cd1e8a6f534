"""Shield options against the field failure causes of Q §IV: estimate errors, disturbances, delay.

:class:`MitigatedCBFShield` is a :class:`~shields.wrappers.CBFShield` with four independent options,
each usable alone or combined. Like the rest of :mod:`shields` it knows nothing of any particular
environment: it uses only the safety model's ``f``, ``g`` and constraint rows, ``info["state_estimate"]``
and what the caller tells it (noise levels, delay, control period).

Order of operations in one step (each stage only when enabled)::

    estimate x̂_k ──(d) innovation gate──► x_s ──(c) predict over delay──► x_c
    constraints A(x_c) u ≤ b(x_c) ──(b) − A d̂ ──(a) − margin(x_c, u) ──► QP

(a) **Estimate-uncertainty margin** (measurement-robust / stochastic CBF, first order). The constraint
    ``c(x, u) = b(x) − A(x) u ≥ 0`` evaluated at the estimate differs from the true one by
    ``≈ ∇ₓc · e`` for an estimate error ``e``. With a covariance ``Σ`` (``info[cov_key]`` or the
    ``cov`` argument) the margin is ``β √(∇ₓcᵀ Σ ∇ₓc)`` (chance constraint, per step, Gaussian ``e``);
    with a worst-case bound ``|e_j| ≤ ε_j`` (``error_bound``) it adds ``Σ_j |∂c/∂x_j| ε_j``.
    ``∇ₓc`` is taken by central differences of the compiled rows, linearised at the clipped request
    and refreshed once at the first solution. *Guarantees*: safety to first order in ``e`` while the
    error stays inside the bound (worst case) or with per-step probability ≈ Φ(β) (Gaussian). *Cannot*
    cover errors outside the stated bound — a VIO covariance does not include jumps — and the margin
    grows with ``∇ₓc``, so it is conservative far from the boundary's curvature.

(b) **Disturbance observer** (matched exogenous input). With ``Φ`` the model's one-step prediction,
    ``δ_k = g⁺ (x_k − Φ(x_{k−1}, u_act))/dt`` is the input-channel residual (``g⁺`` the
    pseudo-inverse, so only the matched part is kept); ``d̂`` is its first-order low-pass (time
    constant ``dob_tau_s``), optionally clipped to ``‖d̂‖ ≤ dob_bound``, and enters the constraint as an
    input offset: ``A (u + d̂) ≤ b``. *Guarantees*: exact for a constant matched disturbance after the
    filter has converged (error ∝ exp(−t/τ)); for a slowly varying one the lag error is about
    ``τ · ‖ḋ‖``. *Cannot* see unmatched disturbances, and it also absorbs all other model error
    (drag, attitude lag), which is usually what one wants but makes it noisy under estimate noise.

(c) **Delay compensation**. The commands issued during the last ``delay_s`` have not acted yet; the
    state at which the current command starts to act is predicted by integrating the nominal model
    from the (gated) estimate over the buffered applied inputs (plus ``d̂`` if (b) is on), and the
    constraints are built there. *Guarantees*: exact for a known transport delay when the plant is the
    model (test: double integrator). A first-order actuator lag of time constant τ is approximated by
    a dead time τ (pass ``delay_s`` = transport delay + τ). *Cannot* remove the prediction error from
    unmodelled disturbances, which grows with the delay.

(d) **Innovation gating** (estimate jumps). Each new estimate is compared with the one-step model
    prediction ``Φ(x_s, u_act + d̂)``; the innovation ``ν`` is normalised with
    ``S = 2 diag(gate_meas_std²) + diag(gate_process_std²)`` (white estimate noise on both ends,
    unmodelled motion per step). The test is per state component (``S`` is diagonal): components
    with ``ν_j²/S_jj > gate_threshold`` (default the 1e-4 upper χ²₁ quantile, ≈ 15.1) are rejected
    and coast on the prediction, folding the innovation in at a bounded rate
    (``x_s,j = x_pred,j + (dt/gate_blend_tau_s) ν_j``); the other components take the estimate. A
    persistent offset is thus eventually accepted, and the state the shield uses never jumps. The
    observer (b) skips a step only when a component in the range of ``g`` was rejected.
    *Guarantees*: the barrier the shield sees changes at a bounded rate, so a jump cannot produce
    the impulsive demands of Q F1; a jump larger than the gate is rejected within one step.
    *Cannot* detect jumps below the gate (those must be covered by (a)), cannot tell a jump from a
    real abrupt motion (a collision, or a gust far beyond the process noise), and while coasting
    the state error grows with the model error.

Diagnostics added to ``info`` (for Q F1): ``shield_unclipped_action`` / ``shield_unclipped_demand``
— the solution of the same QP *without* the input box and its norm (what the ECBF "asks for"; Q F1
reports 2000 m/s²) — and ``shield_required`` — ``max_i max(0, −b_i)/‖A_i‖``, the smallest input norm
that satisfies the most demanding row on its own. Also ``shield_margin`` (per row), ``shield_dhat``,
``shield_gated``, ``shield_innovation`` (largest normalised ``|ν_j|/√S_jj``) and ``shield_state`` (the
state the constraints were built at).
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

from shields.qp import QPFilter
from shields.wrappers import CBFShield

__all__ = ["MitigatedCBFShield", "chi2_quantile"]


def chi2_quantile(dof: int, tail: float = 1e-4) -> float:
    """Upper ``tail`` quantile of the χ² distribution with ``dof`` degrees of freedom."""
    from scipy.stats import chi2

    return float(chi2.isf(tail, dof))


def _vector(name: str, value: Any, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be a scalar or {n} finite numbers >= 0, got {value!r}")
    return arr


class MitigatedCBFShield(CBFShield):
    """CBF shield with estimate-uncertainty margin, disturbance observer, delay compensation and
    innovation gating (module docstring: assumptions and guarantees). All options off gives exactly
    :class:`~shields.wrappers.CBFShield` (plus diagnostics).

    Args:
        env: as for :class:`CBFShield`.
        uncertainty_margin: enable (a).
        beta: (a) multiplier of the standard deviation (3 ≈ 99.87 % one-sided per step).
        cov: (a) estimate covariance, ``(n, n)`` matrix or ``(n,)`` variances; ``None`` reads
            ``info[cov_key]`` each step (0 if absent).
        cov_key: (a) info key of the estimator's covariance.
        error_bound: (a) worst-case ``|e_j|`` per state (scalar or ``(n,)``), added to the margin.
        disturbance_observer: enable (b).
        dob_tau_s: (b) low-pass time constant, s.
        dob_bound: (b) clip ``‖d̂‖`` to this (input units); ``None``: no clip.
        delay_s: (c) known input delay, s (0 disables the prediction). Also aligns the inputs used by
            (b) and (d) with the delay.
        innovation_gate: enable (d).
        gate_meas_std: (d) white-noise std of the estimate per state (scalar or ``(n,)``).
        gate_process_std: (d) std of unmodelled state change per step (scalar or ``(n,)``).
        gate_threshold: (d) threshold on each ``ν_j²/S_jj``; default the 1e-4 upper χ²₁ quantile.
        gate_blend_tau_s: (d) time constant at which a rejected innovation is folded in, s
            (``inf``: pure rejection).
        dt: control period, s; ``None`` reads ``env.unwrapped.dt``. Needed by (b)–(d).
        **kwargs: passed to :class:`CBFShield` (solver, weights, margin, …).
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        uncertainty_margin: bool = False,
        beta: float = 3.0,
        cov: Any = None,
        cov_key: str = "state_estimate_cov",
        error_bound: Any = None,
        disturbance_observer: bool = False,
        dob_tau_s: float = 0.5,
        dob_bound: float | None = None,
        delay_s: float = 0.0,
        innovation_gate: bool = False,
        gate_meas_std: Any = None,
        gate_process_std: Any = None,
        gate_threshold: float | None = None,
        gate_blend_tau_s: float = 3.0,
        dt: float | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        sm = self.safety_model
        n, m = sm.state_dim, sm.input_dim
        self.uncertainty_margin = bool(uncertainty_margin)
        self.disturbance_observer = bool(disturbance_observer)
        self.innovation_gate = bool(innovation_gate)
        for name, val in (("beta", beta), ("dob_tau_s", dob_tau_s), ("delay_s", delay_s)):
            if not isinstance(val, int | float) or not math.isfinite(val) or val < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {val!r}")
        if not (isinstance(gate_blend_tau_s, int | float) and gate_blend_tau_s > 0):
            raise ValueError(f"gate_blend_tau_s must be > 0 (inf allowed), got {gate_blend_tau_s!r}")
        self.beta = float(beta)
        self.cov_key = cov_key
        self.cov = None if cov is None else self._as_cov(cov)
        self.error_bound = None if error_bound is None else _vector("error_bound", error_bound, n)
        self.dob_tau_s = float(dob_tau_s)
        if dob_bound is not None and not (math.isfinite(dob_bound) and dob_bound > 0):
            raise ValueError(f"dob_bound must be None or a number > 0, got {dob_bound!r}")
        self.dob_bound = dob_bound
        needs_dt = self.disturbance_observer or self.innovation_gate or delay_s > 0
        if dt is None and needs_dt:
            dt = getattr(env.unwrapped, "dt", None)
            if dt is None:
                raise ValueError("dt (control period, s) is needed for the observer, gate or delay: pass dt=")
        self.dt = float(dt) if dt is not None else 0.0
        if needs_dt and not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        self.delay_s = float(delay_s)
        self.delay_steps = round(self.delay_s / self.dt) if self.delay_s > 0 else 0
        if self.innovation_gate:
            if gate_meas_std is None or gate_process_std is None:
                raise ValueError("innovation_gate needs gate_meas_std and gate_process_std (per state)")
            meas = _vector("gate_meas_std", gate_meas_std, n)
            proc = _vector("gate_process_std", gate_process_std, n)
            s_diag = 2 * meas**2 + proc**2
            if np.any(s_diag <= 0):
                raise ValueError("gate_meas_std and gate_process_std must not both be 0 for a state")
            self._gate_s_inv = 1.0 / s_diag
            self.gate_threshold = chi2_quantile(1) if gate_threshold is None else float(gate_threshold)
            if not self.gate_threshold > 0:
                raise ValueError(f"gate_threshold must be > 0, got {gate_threshold!r}")
        self.gate_blend_tau_s = float(gate_blend_tau_s)
        self._free = QPFilter(
            np.full(m, -np.inf),
            np.full(m, np.inf),
            weights=kwargs.get("weights"),
            solver=kwargs.get("solver", "daqp"),
        )
        self._reset_filters(None)

    # ------------------------------------------------------------------ helpers
    def _as_cov(self, cov: Any) -> np.ndarray:
        n = self.safety_model.state_dim
        c = np.asarray(cov, dtype=float)
        if c.shape == (n,):
            c = np.diag(c)
        if c.shape != (n, n) or not np.all(np.isfinite(c)):
            raise ValueError(f"cov must be an ({n}, {n}) matrix or ({n},) variances, got shape {c.shape}")
        return c

    def _reset_filters(self, x0: np.ndarray | None) -> None:
        m = self.safety_model.input_dim
        self._xs = None if x0 is None else np.array(x0, dtype=float)
        self._dhat = np.zeros(m)
        self._ubuf: deque[np.ndarray] = deque([np.zeros(m)] * self.delay_steps)
        self._gated = False
        self._innov = 0.0

    def _rhs(self, x: np.ndarray, p: np.ndarray | None, u: np.ndarray) -> np.ndarray:
        f, g = self.safety_model.dynamics(x, p)
        return f + g @ u

    def predict(self, x: np.ndarray, p: np.ndarray | None, inputs: list[np.ndarray]) -> np.ndarray:
        """Integrate the nominal model from ``x`` over ``inputs`` (one per control period, RK4)."""
        h = self.dt
        for u in inputs:
            k1 = self._rhs(x, p, u)
            k2 = self._rhs(x + 0.5 * h * k1, p, u)
            k3 = self._rhs(x + 0.5 * h * k2, p, u)
            k4 = self._rhs(x + h * k3, p, u)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def _rows(self, x: np.ndarray, p: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        out = self.safety_model.evaluate(x, p)
        nb, m = self.safety_model.n_barriers, self.safety_model.input_dim
        return out[:nb].copy(), out[nb : nb + nb * m].reshape(nb, m).copy(), out[nb + nb * m :].copy()

    def _cov_now(self) -> np.ndarray | None:
        if self.cov is not None:
            return self.cov
        c = self.last_info.get(self.cov_key) if self.last_info is not None else None
        return None if c is None else self._as_cov(c)

    def uncertainty_margins(self, x: np.ndarray, p: np.ndarray | None, u: np.ndarray) -> np.ndarray:
        """Margin (a) for every row at ``(x, u)``: ``β√(∇cᵀΣ∇c) + Σ|∇c| ε`` with ``c = b − A u``."""
        n = self.safety_model.state_dim
        nb = self.safety_model.n_barriers
        grad = np.zeros((nb, n))
        for j in range(n):
            step = 1e-5 * max(1.0, abs(float(x[j])))
            xp, xm = x.copy(), x.copy()
            xp[j] += step
            xm[j] -= step
            _, Ap, bp = self._rows(xp, p)
            _, Am, bm = self._rows(xm, p)
            grad[:, j] = ((bp - Ap @ u) - (bm - Am @ u)) / (2 * step)
        margin = np.zeros(nb)
        cov = self._cov_now()
        if cov is not None:
            margin += self.beta * np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", grad, cov, grad), 0.0))
        if self.error_bound is not None:
            margin += np.abs(grad) @ self.error_bound
        return margin

    def _acting_input(self, u_now: np.ndarray) -> np.ndarray:
        """The applied input that acts during the coming period (delay-aligned)."""
        return self._ubuf[0] if self.delay_steps else u_now

    def _g_pinv(self, x: np.ndarray, p: np.ndarray | None) -> np.ndarray:
        _, g = self.safety_model.dynamics(x, p)
        return np.linalg.pinv(g)

    # ------------------------------------------------------------------ the filter
    def filter_action(self, action: Any) -> tuple[np.ndarray, dict[str, Any]]:
        u_req = self.validate_action(action)
        x_raw, p = self.current_state()
        t0 = time.perf_counter()
        x = np.asarray(x_raw, dtype=float)
        if self.innovation_gate and self._xs is not None:
            x = self._xs
        if self.delay_steps:
            extra = self._dhat if self.disturbance_observer else 0.0
            x = self.predict(x, p, [u + extra for u in self._ubuf])
        h, A, b = self._rows(x, p)
        if self.margin:
            b = b - self.margin * np.sqrt(np.einsum("ij,ij->i", A, A))
        if self.disturbance_observer:
            b = b - A @ self._dhat
        margin = np.zeros_like(b)
        b0 = b
        if self.uncertainty_margin:
            u_lin = np.clip(u_req, self.filter.u_low, self.filter.u_high)
            margin = self.uncertainty_margins(x, p, u_lin)
            b = b0 - margin
        A, b = self.adjust_constraints(A, b, x, p)
        res = self.filter.solve(u_req, A, b)
        if self.uncertainty_margin:  # refresh the linearisation at the solution, once
            margin = self.uncertainty_margins(x, p, res.u)
            A2, b2 = self.adjust_constraints(A, b0 - margin, x, p)
            res = self.filter.solve(u_req, A2, b2)
            A, b = A2, b2
        dt = time.perf_counter() - t0
        free = self._free.solve(u_req, A, b)
        norms = np.sqrt(np.einsum("ij,ij->i", A, A))
        required = float(np.max(np.maximum(-b, 0.0) / np.maximum(norms, 1e-300), initial=0.0))
        self.check_rows(A)
        u = res.u.astype(self._dtype)
        info = self.shield_info(u_req, u, res, dt, h)
        info |= {
            "shield_unclipped_action": free.u.copy(),
            "shield_unclipped_demand": float(np.linalg.norm(free.u)),
            "shield_unclipped_status": free.status,
            "shield_required": required,
            "shield_margin": margin,
            "shield_dhat": self._dhat.copy(),
            "shield_gated": self._gated,
            "shield_innovation": self._innov,
            "shield_state": x.copy(),
        }
        return u, info

    # ------------------------------------------------------------------ bookkeeping
    def _observe(self, x_new: np.ndarray, p: np.ndarray | None, u_applied: np.ndarray) -> None:
        """Update gate state, observer and input buffer with a new estimate after applying ``u``."""
        x_new = np.asarray(x_new, dtype=float)
        u_act = self._acting_input(u_applied)
        prev = self._xs
        if self.delay_steps:
            self._ubuf.append(np.array(u_applied, dtype=float))
            self._ubuf.popleft()
        if prev is None:
            self._xs = x_new.copy()
            return
        uses_model = self.innovation_gate or self.disturbance_observer
        if not uses_model:
            self._xs = x_new.copy()
            return
        extra = self._dhat if self.disturbance_observer else 0.0
        x_pred = self.predict(prev, p, [u_act + extra])
        accepted = True  # whether the input-channel (matched) components were accepted
        if self.innovation_gate:
            nu = x_new - x_pred
            z2 = nu * nu * self._gate_s_inv  # per-component normalised squared innovation
            self._innov = float(math.sqrt(z2.max()))
            reject = z2 > self.gate_threshold
            if reject.any():
                w = min(1.0, self.dt / self.gate_blend_tau_s)
                self._xs = np.where(reject, x_pred + w * nu, x_new)
                _, g = self.safety_model.dynamics(prev, p)
                accepted = not reject[np.abs(g).sum(axis=1) > 0].any()
            else:
                self._xs = x_new.copy()
            self._gated = bool(reject.any())
        else:
            self._xs = x_new.copy()
        if self.disturbance_observer and accepted:
            x_pred0 = self.predict(prev, p, [u_act])
            delta = self._g_pinv(prev, p) @ ((x_new - x_pred0) / self.dt)
            a = min(1.0, self.dt / self.dob_tau_s) if self.dob_tau_s > 0 else 1.0
            self._dhat = self._dhat + a * (delta - self._dhat)
            if self.dob_bound is not None:
                nrm = float(np.linalg.norm(self._dhat))
                if nrm > self.dob_bound:
                    self._dhat *= self.dob_bound / nrm

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        self._reset_filters(np.asarray(info["state_estimate"], dtype=float))
        return obs, info

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = super().step(action)
        self._observe(
            info["state_estimate"], info.get("safety_params"), np.asarray(info["shield_applied"], float)
        )
        return obs, reward, terminated, truncated, info
