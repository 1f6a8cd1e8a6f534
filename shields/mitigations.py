"""Shield mitigations against the field failure causes of Q §IV: estimate errors, disturbances, delay.

Each mitigation is a small frozen object, usable alone or combined in a list
(``MitigatedCBFShield(env, mitigations=[DisturbanceObserver(tau_s=0.3), DelayCompensation(0.06)])``):
:class:`UncertaintyMargin` (a), :class:`DisturbanceObserver` (b), :class:`DelayCompensation` (c) and
:class:`InnovationGate` (d). :class:`Mitigations` runs the ones it is given and holds the state they
carry between steps; :class:`~shields.wrappers.MitigatedCBFShield` plugs it into the shield core
(:class:`~shields.core.ShieldCore`) through the row hook. The former flat keywords
(``uncertainty_margin=True, beta=…``, ``disturbance_observer=True, dob_tau_s=…``, ``delay_s=…``,
``innovation_gate=True, gate_meas_std=…``) still work and warn (:func:`from_flat_keywords`). Like the rest of :mod:`shields` it knows
nothing of any particular environment: it uses only the safety model's ``f``, ``g`` and constraint
rows, the state estimate and what the caller tells it (noise levels, delay, control period).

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
import warnings
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from shields.core import RowHook, ShieldCore, nonnegative, rows_finite
from shields.qp import QPFilter

__all__ = [
    "FLAT_KEYWORDS",
    "DelayCompensation",
    "DisturbanceObserver",
    "InnovationGate",
    "Mitigation",
    "Mitigations",
    "UncertaintyMargin",
    "checked_mitigations",
    "chi2_quantile",
    "from_flat_keywords",
]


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


def _positive_or_inf(name: str, value: Any) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float | np.integer | np.floating)
        or not value > 0
    ):
        raise ValueError(f"{name} must be > 0 (inf allowed), got {value!r}")
    return float(value)


@dataclass(frozen=True, eq=False)
class UncertaintyMargin:
    """(a) The estimate-uncertainty margin ``β √(∇ₓcᵀ Σ ∇ₓc) + Σ_j |∂c/∂x_j| ε_j`` (module docstring).

    Attributes:
        beta: multiplier of the standard deviation (3 ≈ 99.87 % one-sided per step), ``>= 0``.
        cov: estimate covariance, ``(n, n)`` matrix or ``(n,)`` variances; ``None`` reads
            ``info[cov_key]`` each step (no Gaussian term if absent).
        cov_key: info key of the estimator's covariance.
        error_bound: worst-case ``|e_j|`` per state (scalar or ``(n,)``, ``>= 0``), added to the margin.
    """

    beta: float = 3.0
    cov: Any = None
    cov_key: str = "state_estimate_cov"
    error_bound: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "beta", nonnegative("beta", self.beta))
        if not isinstance(self.cov_key, str):
            raise TypeError(f"cov_key must be a str, got {self.cov_key!r}")


@dataclass(frozen=True, eq=False)
class DisturbanceObserver:
    """(b) The matched-disturbance observer ``d̂`` (first-order low-pass of the input-channel residual).

    Attributes:
        tau_s: low-pass time constant, s (``>= 0``; 0: no filtering).
        bound: clip ``‖d̂‖`` to this (input units, ``> 0``); ``None``: no clip.
    """

    tau_s: float = 0.5
    bound: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "tau_s", nonnegative("tau_s", self.tau_s))
        b = self.bound
        if b is not None and (
            isinstance(b, bool)
            or not isinstance(b, int | float | np.integer | np.floating)
            or not (math.isfinite(b) and b > 0)
        ):
            raise ValueError(f"bound must be None or a finite number > 0, got {b!r}")


@dataclass(frozen=True, eq=False)
class DelayCompensation:
    """(c) Build the rows at the state predicted over a known input delay (also aligns the inputs the
    observer (b) and the gate (d) use with the delay).

    Attributes:
        delay_s: the known input delay, s (``>= 0``; rounded to whole control periods; 0: off).
    """

    delay_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "delay_s", nonnegative("delay_s", self.delay_s))


@dataclass(frozen=True, eq=False)
class InnovationGate:
    """(d) Per-component innovation gating of estimate jumps against the one-step prediction.

    Attributes:
        meas_std: white-noise std of the estimate per state (scalar or ``(n,)``, ``>= 0``).
        process_std: std of unmodelled state change per step (scalar or ``(n,)``, ``>= 0``).
        threshold: threshold on each ``ν_j²/S_jj`` (``> 0``); ``None``: the 1e-4 upper χ²₁ quantile (≈ 15.1).
        blend_tau_s: time constant at which a rejected innovation is folded in, s (``> 0``; ``inf``:
            pure rejection).
    """

    meas_std: Any
    process_std: Any
    threshold: float | None = None
    blend_tau_s: float = 3.0

    def __post_init__(self) -> None:
        if self.meas_std is None or self.process_std is None:
            raise ValueError("InnovationGate needs meas_std and process_std (per state), got None")
        object.__setattr__(self, "blend_tau_s", _positive_or_inf("blend_tau_s", self.blend_tau_s))
        if self.threshold is not None:
            t = self.threshold
            if isinstance(t, bool) or not isinstance(t, int | float | np.integer | np.floating) or not t > 0:
                raise ValueError(f"threshold must be None or a number > 0, got {t!r}")


#: One mitigation object.
Mitigation = UncertaintyMargin | DisturbanceObserver | DelayCompensation | InnovationGate
_KINDS = (UncertaintyMargin, DisturbanceObserver, DelayCompensation, InnovationGate)

#: The former flat keywords of :class:`Mitigations` / :class:`~shields.wrappers.MitigatedCBFShield`,
#: each with the mitigation object and field that replaces it.
FLAT_KEYWORDS: dict[str, str] = {
    "uncertainty_margin": "UncertaintyMargin()",
    "beta": "UncertaintyMargin(beta=...)",
    "cov": "UncertaintyMargin(cov=...)",
    "cov_key": "UncertaintyMargin(cov_key=...)",
    "error_bound": "UncertaintyMargin(error_bound=...)",
    "disturbance_observer": "DisturbanceObserver()",
    "dob_tau_s": "DisturbanceObserver(tau_s=...)",
    "dob_bound": "DisturbanceObserver(bound=...)",
    "delay_s": "DelayCompensation(delay_s=...)",
    "innovation_gate": "InnovationGate(...)",
    "gate_meas_std": "InnovationGate(meas_std=...)",
    "gate_process_std": "InnovationGate(process_std=...)",
    "gate_threshold": "InnovationGate(threshold=...)",
    "gate_blend_tau_s": "InnovationGate(blend_tau_s=...)",
}


def from_flat_keywords(flat: Mapping[str, Any], owner: str = "Mitigations", stacklevel: int = 3) -> list[Any]:
    """The mitigation objects that the former flat keywords ``flat`` (:data:`FLAT_KEYWORDS`) describe,
    with one ``DeprecationWarning`` naming the objects that replace them. As before, every given value
    is checked even when its mitigation is off (``beta=-1`` raises), and a mitigation is on only with its
    switch (``uncertainty_margin=True``, ``disturbance_observer=True``, ``delay_s > 0``,
    ``innovation_gate=True``). ``TypeError`` naming ``owner`` for a key that is not one of them."""
    unknown = sorted(set(flat) - set(FLAT_KEYWORDS))
    if unknown:
        raise TypeError(f"{owner} got unknown keyword arguments: {unknown}")
    if not flat:
        return []
    warnings.warn(
        f"{owner}: the flat mitigation keywords {sorted(flat)} are deprecated; pass "
        f"mitigations=[...] with {sorted({FLAT_KEYWORDS[k].split('(')[0] for k in flat})} "
        "(shields.mitigations) instead",
        DeprecationWarning,
        stacklevel=stacklevel,
    )
    g = flat.get
    um = UncertaintyMargin(g("beta", 3.0), g("cov"), g("cov_key", "state_estimate_cov"), g("error_bound"))
    dob = DisturbanceObserver(g("dob_tau_s", 0.5), g("dob_bound"))
    delay = DelayCompensation(g("delay_s", 0.0))
    out: list[Any] = []
    if g("uncertainty_margin", False):
        out.append(um)
    if g("disturbance_observer", False):
        out.append(dob)
    if delay.delay_s > 0:
        out.append(delay)
    if g("innovation_gate", False):
        if g("gate_meas_std") is None or g("gate_process_std") is None:
            raise ValueError("innovation_gate needs gate_meas_std and gate_process_std (per state)")
        out.append(
            InnovationGate(
                g("gate_meas_std"), g("gate_process_std"), g("gate_threshold"), g("gate_blend_tau_s", 3.0)
            )
        )
    else:
        _positive_or_inf("gate_blend_tau_s", g("gate_blend_tau_s", 3.0))
    return out


def checked_mitigations(mitigations: Iterable[Any] | Any) -> tuple[Any, ...]:
    """``mitigations`` (``None``, one mitigation object or an iterable of them) as a tuple; ``TypeError``
    for anything else in it, ``ValueError`` for two objects of one kind."""
    if mitigations is None:
        return ()
    if isinstance(mitigations, _KINDS):
        mitigations = [mitigations]
    items = tuple(mitigations)
    seen: set[type] = set()
    for item in items:
        if not isinstance(item, _KINDS):
            raise TypeError(
                "mitigations must hold UncertaintyMargin, DisturbanceObserver, DelayCompensation or "
                f"InnovationGate objects (shields.mitigations), got {item!r}"
            )
        if type(item) in seen:
            raise ValueError(
                f"mitigations holds two {type(item).__name__} objects; give each kind at most once"
            )
        seen.add(type(item))
    return items


class Mitigations:
    """Options (a)–(d) of the module docstring and the state they carry between steps.

    Use: :meth:`reset` at every episode start; per step :meth:`shield_state` (the state to build the
    constraints at), :meth:`adjust_rows` (the row hook, given the request), :meth:`diagnostics`,
    then :meth:`observe` with the new estimate and the applied input.

    Args:
        core: the shield core whose safety model, rows and QP the mitigations use.
        mitigations: the mitigation objects to run (at most one of each kind; order does not matter:
            the stages run in the order of the module docstring), or one object; ``None``/empty: none.
        dt: control period, s; needed by (b)–(d) (ignored otherwise).
        free_solver: backend of the box-free diagnostic QP.
        **flat: the former flat keywords (:data:`FLAT_KEYWORDS`), deprecated: converted by
            :func:`from_flat_keywords` (``DeprecationWarning``) and added to ``mitigations``.
    """

    def __init__(
        self,
        core: ShieldCore,
        mitigations: Iterable[Any] | Any = None,
        *,
        dt: float | None = None,
        free_solver: str = "daqp",
        **flat: Any,
    ) -> None:
        items = checked_mitigations(mitigations) + tuple(from_flat_keywords(flat, type(self).__name__))
        items = checked_mitigations(items)
        #: the mitigation objects this instance runs
        self.items: tuple[Any, ...] = items
        kinds = {type(it): it for it in items}
        um: UncertaintyMargin = kinds.get(UncertaintyMargin, UncertaintyMargin())
        dob: DisturbanceObserver = kinds.get(DisturbanceObserver, DisturbanceObserver())
        delay: DelayCompensation = kinds.get(DelayCompensation, DelayCompensation(0.0))
        gate: InnovationGate | None = kinds.get(InnovationGate)
        self.core = core
        sm = core.safety_model
        n, m = sm.state_dim, sm.input_dim
        self.uncertainty_margin = UncertaintyMargin in kinds
        self.disturbance_observer = DisturbanceObserver in kinds
        self.innovation_gate = gate is not None
        self.beta = um.beta
        self.dob_tau_s = dob.tau_s
        self.delay_s = delay.delay_s
        self.gate_blend_tau_s = 3.0 if gate is None else gate.blend_tau_s
        self.cov_key = um.cov_key
        self.cov = None if um.cov is None else self._as_cov(um.cov)
        self.error_bound = None if um.error_bound is None else _vector("error_bound", um.error_bound, n)
        self.dob_bound = dob.bound
        if self.disturbance_observer or self.innovation_gate or self.delay_s > 0:
            if dt is None:
                raise ValueError("dt (control period, s) is needed for the observer, gate or delay: pass dt=")
            self.dt = float(dt)
            if not (math.isfinite(self.dt) and self.dt > 0):
                raise ValueError(f"dt must be a positive number, got {dt!r}")
        else:
            self.dt = float(dt) if dt is not None else 0.0
        self.delay_steps = round(self.delay_s / self.dt) if self.delay_s > 0 else 0
        if gate is not None:
            meas = _vector("gate_meas_std", gate.meas_std, n)
            proc = _vector("gate_process_std", gate.process_std, n)
            s_diag = 2 * meas**2 + proc**2
            if np.any(s_diag <= 0):
                raise ValueError("gate_meas_std and gate_process_std must not both be 0 for a state")
            self._gate_s_inv = 1.0 / s_diag
            self.gate_threshold = chi2_quantile(1) if gate.threshold is None else float(gate.threshold)
        # the diagnostic QP: the same weights, no input box
        self._free = QPFilter(np.full(m, -np.inf), np.full(m, np.inf), weights=core.qp.W, solver=free_solver)
        self.margins = np.zeros(sm.n_barriers)
        self._rows: tuple[np.ndarray, np.ndarray] | None = None
        self.reset(None)

    # ------------------------------------------------------------------ state between steps
    def reset(self, x0: np.ndarray | None) -> None:
        """Start an episode at estimate ``x0`` (``None``: unknown yet)."""
        m = self.core.safety_model.input_dim
        self.x_shield = None if x0 is None else np.array(x0, dtype=float)
        self.dhat = np.zeros(m)
        self._ubuf: deque[np.ndarray] = deque([np.zeros(m)] * self.delay_steps)
        self.gated = False
        self.innovation = 0.0

    def _as_cov(self, cov: Any) -> np.ndarray:
        n = self.core.safety_model.state_dim
        c = np.asarray(cov, dtype=float)
        if c.shape == (n,):
            c = np.diag(c)
        if c.shape != (n, n) or not np.all(np.isfinite(c)):
            raise ValueError(f"cov must be an ({n}, {n}) matrix or ({n},) variances, got shape {c.shape}")
        return c

    def covariance(self, info: dict | None) -> np.ndarray | None:
        """(a) the estimate covariance: the ``cov`` argument, else ``info[cov_key]``, else ``None``."""
        if self.cov is not None:
            return self.cov
        c = info.get(self.cov_key) if info is not None else None
        return None if c is None else self._as_cov(c)

    # ------------------------------------------------------------------ model helpers
    def _rhs(self, x: np.ndarray, p: np.ndarray | None, u: np.ndarray) -> np.ndarray:
        f, g = self.core.safety_model.dynamics(x, p)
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

    def uncertainty_margins(
        self, x: np.ndarray, p: np.ndarray | None, u: np.ndarray, cov: np.ndarray | None
    ) -> np.ndarray:
        """Margin (a) for every row at ``(x, u)``: ``β√(∇cᵀΣ∇c) + Σ|∇c| ε`` with ``c = b − A u``."""
        n = self.core.safety_model.state_dim
        nb = self.core.safety_model.n_barriers
        grad = np.zeros((nb, n))
        for j in range(n):
            step = 1e-5 * max(1.0, abs(float(x[j])))
            xp, xm = x.copy(), x.copy()
            xp[j] += step
            xm[j] -= step
            _, Ap, bp = self.core.raw_rows(xp, p)
            _, Am, bm = self.core.raw_rows(xm, p)
            grad[:, j] = ((bp - Ap @ u) - (bm - Am @ u)) / (2 * step)
        margin = np.zeros(nb)
        if cov is not None:
            margin += self.beta * np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", grad, cov, grad), 0.0))
        if self.error_bound is not None:
            margin += np.abs(grad) @ self.error_bound
        return margin

    # ------------------------------------------------------------------ one step
    def shield_state(self, x_est: Any, p: np.ndarray | None) -> np.ndarray:
        """The state to build the constraints at: (d) the gated estimate, (c) predicted over the delay."""
        x = np.asarray(x_est, dtype=float)
        if self.innovation_gate and self.x_shield is not None:
            x = self.x_shield
        if self.delay_steps:
            extra = self.dhat if self.disturbance_observer else 0.0
            x = self.predict(x, p, [u + extra for u in self._ubuf])
        return x

    def adjust_rows(
        self,
        A: np.ndarray,
        b: np.ndarray,
        x: np.ndarray,
        p: np.ndarray | None,
        u_req: np.ndarray,
        cov: np.ndarray | None,
        then: RowHook,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(b) ``b − A d̂``, (a) ``b − margin``, then the hook ``then``; returns the rows to enforce.

        The margin (a) is linearised at the request clipped to the box, then once more at the
        solution of the QP with that margin (solved here; the caller solves the final one).
        """
        if self.disturbance_observer:
            b = b - A @ self.dhat
        margin = np.zeros_like(b)
        b0 = b
        if self.uncertainty_margin:
            qp = self.core.qp
            margin = self.uncertainty_margins(x, p, np.clip(u_req, qp.u_low, qp.u_high), cov)
            b = b0 - margin
        A, b = then(A, b, x, p)
        if self.uncertainty_margin and rows_finite(A, b):  # refresh the linearisation at the solution, once
            margin = self.uncertainty_margins(x, p, self.core.qp.solve(u_req, A, b).u, cov)
            A, b = then(A, b0 - margin, x, p)
        self.margins = margin
        self._rows = (A, b)
        return A, b

    def diagnostics(self, u_req: np.ndarray, x: np.ndarray) -> dict[str, Any]:
        """The ``shield_unclipped_*``, ``shield_required`` and mitigation keys of the last rows."""
        if self._rows is None:
            raise RuntimeError("diagnostics() needs a step of adjust_rows() first")
        A, b = self._rows
        free = self._free.solve(u_req, A, b)
        norms = np.sqrt(np.einsum("ij,ij->i", A, A))
        required = float(np.max(np.maximum(-b, 0.0) / np.maximum(norms, 1e-300), initial=0.0))
        return {
            "shield_unclipped_action": free.u.copy(),
            "shield_unclipped_demand": float(np.linalg.norm(free.u)),
            "shield_unclipped_status": free.status,
            "shield_required": required,
            "shield_margin": self.margins,
            "shield_dhat": self.dhat.copy(),
            "shield_gated": self.gated,
            "shield_innovation": self.innovation,
            "shield_state": x.copy(),
        }

    def observe(self, x_new: Any, p: np.ndarray | None, u_applied: np.ndarray) -> None:
        """Update gate state, observer and input buffer with a new estimate after applying ``u``."""
        x_new = np.asarray(x_new, dtype=float)
        u_act = self._ubuf[0] if self.delay_steps else u_applied  # the input acting this period
        prev = self.x_shield
        if self.delay_steps:
            self._ubuf.append(np.array(u_applied, dtype=float))
            self._ubuf.popleft()
        if prev is None or not (self.innovation_gate or self.disturbance_observer):
            self.x_shield = x_new.copy()
            return
        extra = self.dhat if self.disturbance_observer else 0.0
        x_pred = self.predict(prev, p, [u_act + extra])
        accepted = True  # whether the input-channel (matched) components were accepted
        if self.innovation_gate:
            nu = x_new - x_pred
            z2 = nu * nu * self._gate_s_inv  # per-component normalised squared innovation
            self.innovation = float(math.sqrt(z2.max()))
            reject = z2 > self.gate_threshold
            if reject.any():
                w = min(1.0, self.dt / self.gate_blend_tau_s)
                self.x_shield = np.where(reject, x_pred + w * nu, x_new)
                _, g = self.core.safety_model.dynamics(prev, p)
                accepted = not reject[np.abs(g).sum(axis=1) > 0].any()
            else:
                self.x_shield = x_new.copy()
            self.gated = bool(reject.any())
        else:
            self.x_shield = x_new.copy()
        if self.disturbance_observer and accepted:
            x_pred0 = self.predict(prev, p, [u_act])
            _, g = self.core.safety_model.dynamics(prev, p)
            delta = np.linalg.pinv(g) @ ((x_new - x_pred0) / self.dt)
            a = min(1.0, self.dt / self.dob_tau_s) if self.dob_tau_s > 0 else 1.0
            self.dhat = self.dhat + a * (delta - self.dhat)
            if self.dob_bound is not None:
                nrm = float(np.linalg.norm(self.dhat))
                if nrm > self.dob_bound:
                    self.dhat *= self.dob_bound / nrm


def __getattr__(name: str) -> Any:
    # the wrapper moved to shields.wrappers in 0.2.0; its old path here imported it back from there (an
    # import circle: the wrapper imports this module), so the old path now only says where it went
    if name == "MitigatedCBFShield":
        raise AttributeError(
            "shields.mitigations.MitigatedCBFShield moved: import it as `from shields import "
            "MitigatedCBFShield` (defined in shields.wrappers.mitigated)"
        )
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
