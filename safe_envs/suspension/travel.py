"""Input-limit-aware travel protection: a backup set of the quarter car and its exact sampled-data rows.

**Why the stated set is not enough.** The travel limit ``|x1| ≤ z_max`` (``x1 = z_s − z_u``) is not
control invariant under the force bound ``|u| ≤ u_max``: the relative acceleration is ``ẍ1 = d(x) +
κ u`` with ``κ = 1/m_s + 1/m_u`` (the reduced mass) and a drift ``d = −κ (k_s x1 + b_s ẋ1) + (k_t/m_u)
x3`` that holds the *dynamic tyre force*: no bound on the travel limits it, and on a bump's far side
or a rough road it exceeds the actuator's ``κ u_max = 50 m/s²``, so near the limit even full force may
not stop the deflection. Fixed high-order CBF gains (T ch. 5 setting; HOCBF: Xiao & Belta 2019,
T eq. 4.34) ignore both the bound and the tyre.

**The defended set** is a backup set (Gurriet et al. 2018, "Towards a framework for realizable safety
critical control through active set invariance"; Chen et al. 2021, backup CBFs): per travel direction
the states from which the *backup* — full counter-force ``u_b = ∓u_max`` held — keeps the travel
inside the limit at every control sample of a horizon ``T = N Δ``, with the road known over it (a road
preview sensor)::

    h_ext(x_k) = min_{j=0…N} z_max − x1(t_k + jΔ | x_k, u ≡ −u_max)       (m)
    h_cmp(x_k) = min_{j=0…N} z_max + x1(t_k + jΔ | x_k, u ≡ +u_max)

The quarter car is linear, so every prediction is affine in the state and in the input:
:class:`BackupPredictor` builds them from the plant's own one-step map ``x_{k+1} = M x_k + N u_k + ρ_k``
(``substeps`` RK4 steps of the nominal model over the held period ``Δ = dt``, ``ρ_k`` the road's
contribution from the previewed road velocity at the integrator's stage times). Hence the zero-order
hold needs no bound: the condition the shield enforces is the discrete-time CBF condition
(Agrawal & Sreenath 2017) on the next sample, *exactly*::

    min_j z_max ∓ x1(t_{k+1} + jΔ | x_{k+1}(u), u_b) ≥ (1 − γ) h(x_k),        γ = α Δ ∈ (0, 1]

It is affine in ``u`` term by term, and every term's slope ``e1 M^j N`` is positive (a force pulse
raises the travel over the whole horizon at the defaults: the wheel-hop dip stays above 0), so it is
the single bound ``u ≤ u_hi`` (extension) or ``u ≥ u_lo`` (compression). **Invariance:** the backup
itself satisfies it — ``x_{k+1}(u_b)`` continues the backup trajectory of ``x_k``, so its predictions
are those of ``x_k`` shifted by one sample and ``h(x_{k+1}) ≥ h(x_k)`` — as long as the predicted
travel does not reach its extreme at the horizon's end (terminal condition; under held full force the
travel peaks within tens of milliseconds and then swings towards the other side, so ``T = 0.2 s``
covers it; a step where it fails is reported as ``relaxed``). So ``h ≥ 0`` at one sample implies
``h ≥ 0`` at every later sample and the travel limit at every sample, whatever the request, for the
exact nominal model with the previewed road. Between samples the travel is not checked.

**The shield's rows.** The model's barriers are carriers that give each row its direction: ``z_max ∓
x1 ∓ τ ẋ1`` (relative degree 1, T Def. 3.8, ``τ`` = :data:`CARRIER_TIME`) minus ``μ/α``, where the
margin ``μ`` (a parameter, not differentiated) is set by :func:`row_margins` so that the CBF row
``ḣ ≥ −α h + μ`` (T Def. 3.9) admits exactly ``u ≤ u_hi`` (``u ≥ u_lo``). This is possible because
the input is scalar: a one-input row is a half-line, and a margin moves its end point.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from safe_envs.suspension.model import SuspensionParams, _matrices
from safe_envs.suspension.road import Road
from shields import Barrier, ControlAffineModel, SafetyModel

__all__ = ["CARRIER_TIME", "BackupPredictor", "backup_safety_params", "row_margins", "travel_safety_model"]

RoadTerms = tuple[np.ndarray, np.ndarray, np.ndarray]
"""``(ρ_k, road(k), road(k + 1))``: the preview's part of one step's rows (:meth:`BackupPredictor.road_terms`)."""

CARRIER_TIME = 0.02
"""``τ`` of the carrier barriers, s: ``L_g h = ∓τ κ u_max = ∓1`` per normalised action at the defaults."""


@lru_cache(maxsize=16)
def travel_safety_model(
    params: SuspensionParams = SuspensionParams(),
    cbf_rate: float = 50.0,
    action_scale: float | None = None,
) -> SafetyModel:
    """Quarter-car safety model with the two carrier rows of the backup travel set (module docstring).

    State ``x = [z_s − z_u, ż_s, z_u − z_r, ż_u]`` (m, m/s, m, m/s); parameters ``p = [ż_r, μ_ext,
    μ_cmp]`` (road velocity from the preview, m/s, and the row margins of :func:`row_margins`, m/s);
    input the env's action (force ``= action_scale · action`` N). Barriers (m, relative degree 1,
    rate ``cbf_rate`` ``α``, 1/s): ``extension = z_max − x1 − τ ẋ1 − μ_ext/α`` and ``compression =
    z_max + x1 + τ ẋ1 − μ_cmp/α``. Cached: one compiled function per distinct argument set.
    """
    P = params
    scale = P.u_max if action_scale is None else float(action_scale)
    bound = P.u_max / scale
    alpha, tau = float(cbf_rate), CARRIER_TIME

    def f(x: Any, p: Any) -> list[Any]:
        fs = P.k_s * x[0] + P.b_s * (x[1] - x[3])
        return [x[1] - x[3], -fs / P.m_s, x[3] - p[0], (fs - P.k_t * x[2]) / P.m_u]

    def g(x: Any, p: Any) -> list[list[float]]:
        return [[0.0], [scale / P.m_s], [0.0], [-scale / P.m_u]]

    model = ControlAffineModel(
        "quarter_car_preview",
        4,
        1,
        f=f,
        g=g,
        u_low=[-bound],
        u_high=[bound],
        param_dim=3,
        state_names=("travel", "vs", "tyre", "vu"),
        input_names=("u",),
        param_names=("road_velocity", "margin_extension", "margin_compression"),
    )
    barriers = [
        Barrier(
            "extension",
            lambda x, p: P.z_max - x[0] - tau * (x[1] - x[3]) - p[1] / alpha,
            [alpha],
            "cbf",
            relative_degree=1,
            units="m",
        ),
        Barrier(
            "compression",
            lambda x, p: P.z_max + x[0] + tau * (x[1] - x[3]) - p[2] / alpha,
            [alpha],
            "cbf",
            relative_degree=1,
            units="m",
        ),
    ]
    return SafetyModel(model, barriers, name="suspension_backup")


class BackupPredictor:
    """Affine backup predictions of the travel and the exact one-step force bounds (module docstring).

    Args:
        params: the nominal quarter car (the shield's model; the plant may differ).
        dt: control period ``Δ``, s.
        substeps: RK4 sub-steps per period (the plant's integrator).
        horizon_steps: ``N``, the backup horizon in control periods (≥ 1).

    Attributes:
        M, N: the one-period map ``x_{k+1} = M x_k + N u_k + ρ_k`` (``u`` in newtons).
    """

    def __init__(self, params: SuspensionParams, dt: float, substeps: int, horizon_steps: int) -> None:
        A, B, E = _matrices(params)
        self.params, self.dt, self.substeps, self.n = params, float(dt), int(substeps), int(horizon_steps)
        self._A, self._E = A, E[:, 0]
        d = self.dt / self.substeps
        Ad = np.eye(4)
        term = np.eye(4)
        for i in range(1, 5):  # RK4 on a linear system is the 4th-order Taylor polynomial of e^{A d}
            term = term @ (d * A) / i
            Ad = Ad + term
        Bd = (d * np.eye(4) + d * d * A / 2 + d**3 * A @ A / 6 + d**4 * A @ A @ A / 24) @ B[:, 0]
        M, Nv = np.eye(4), np.zeros(4)
        for _ in range(self.substeps):
            M, Nv = Ad @ M, Ad @ Nv + Bd
        self.M, self.N = M, Nv
        powers = [np.eye(4)]
        for _ in range(self.n):
            powers.append(M @ powers[-1])
        self._C = np.array([P[0] for P in powers])  # e1 M^j, (N+1, 4)
        self._slope = self._C @ Nv  # e1 M^j N, (N+1,)
        self._held = np.concatenate([[0.0], np.cumsum(self._slope[:-1])])  # e1 Σ_{i<j} M^i N
        L = np.zeros((self.n + 1, self.n, 4))  # e1 M^{j-1-i} for i < j
        for j in range(1, self.n + 1):
            for i in range(j):
                L[j, i] = self._C[j - 1 - i]
        self._L = L.reshape(self.n + 1, 4 * self.n)
        self._rho = np.zeros((0, 4))
        self._zr_dot = np.zeros(0)
        if not np.all(self._slope > 0.0):
            raise ValueError(
                f"a force pulse lowers the predicted travel somewhere in the {horizon_steps}-period horizon, "
                "so the one-step condition is not a single force bound; shorten the horizon"
            )

    def preview_terms(self, road: Road, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Road contributions ``ρ_k`` ``(steps + N + 2, 4)`` of the periods ``0 … steps + N + 1`` and the
        road velocities (m/s) at their starts: the preview of a whole ride over ``road``."""
        d = self.dt / self.substeps
        K = steps + self.n + 2
        t = np.arange(K)[:, None] * self.dt + np.arange(self.substeps)[None, :] * d
        v0, vm, v1 = (road.velocities(t + c * d) for c in (0.0, 0.5, 1.0))
        A, E = self._A, self._E
        X = np.zeros((K, 4))
        for s in range(self.substeps):  # the plant's RK4 with x = 0, u = 0, all periods at once
            b0, bm, b1 = (np.multiply.outer(v[:, s], E) for v in (v0, vm, v1))
            k1 = X @ A.T + b0
            k2 = (X + 0.5 * d * k1) @ A.T + bm
            k3 = (X + 0.5 * d * k2) @ A.T + bm
            k4 = (X + d * k3) @ A.T + b1
            X = X + (d / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return X, v0[:, 0]

    def preview(self, road: Road, steps: int) -> None:
        """Hold :meth:`preview_terms` of ``road`` for :meth:`force_bounds` and :meth:`road_velocity`."""
        self._rho, self._zr_dot = self.preview_terms(road, steps)

    def road_velocity(self, k: int) -> float:
        """The previewed road velocity at ``t_k`` (m/s)."""
        return float(self._zr_dot[k])

    def _road(self, k: int) -> np.ndarray:
        """Road contribution to ``x1(t_k + jΔ)`` from the zero state, ``j = 0 … N``."""
        return self._L @ self._rho[k : k + self.n].reshape(-1)

    def road_terms(self, k: int) -> RoadTerms:
        """What :meth:`bounds` reads of the held preview at step ``k``: ``ρ_k`` ``(4,)`` and the road
        contributions to the travel predictions from ``t_k`` and from ``t_{k+1}`` ``(N + 1,)``."""
        return self._rho[k], self._road(k), self._road(k + 1)

    def road_terms_of(self, windows: np.ndarray) -> RoadTerms:
        """:meth:`road_terms` of ``B`` previews at once, from their rows ``ρ_k … ρ_{k+N}`` ``(B, N + 1, 4)``:
        ``(4, B)``, ``(N + 1, B)``, ``(N + 1, B)`` (a column equals :meth:`road_terms` up to the rounding of
        a matrix product)."""
        B, n = windows.shape[0], self.n
        return (
            windows[:, 0].T,
            self._L @ windows[:, :n].reshape(B, -1).T,
            self._L @ windows[:, 1:].reshape(B, -1).T,
        )

    def travel(self, x: np.ndarray, k: int, force: float) -> np.ndarray:
        """Predicted travel ``x1(t_k + jΔ)``, ``j = 0 … N``, from ``x`` under the held ``force`` (N)."""
        return self._C @ x + self._held * force + self._road(k)

    def _barriers(self, x: np.ndarray, road: np.ndarray) -> tuple[Any, Any]:
        col = (slice(None),) + (None,) * (x.ndim - 1)  # per-j vectors against (N + 1, B) columns
        free = self._C @ x + road
        held = (self._held * self.params.u_max)[col]
        z = self.params.z_max
        return (z - free + held).min(axis=0), (z + free + held).min(axis=0)

    def barriers(self, x: np.ndarray, k: int) -> tuple[float, float]:
        """``(h_ext, h_cmp)`` of the backup set at ``x`` at step ``k`` (m)."""
        h_ext, h_cmp = self._barriers(x, self._road(k))
        return float(h_ext), float(h_cmp)

    def bounds(self, x: np.ndarray, road: RoadTerms, gamma: float) -> tuple[Any, Any, Any, Any]:
        """``(u_lo, u_hi, h_ext, h_cmp)``: the forces (N) whose next state keeps ``h ≥ (1 − γ) h(x)``.

        ``x``: the state ``(4,)`` with its step's :meth:`road_terms` (floats out), or ``B`` states ``(4, B)``
        (one column each) with :meth:`road_terms_of` (``(B,)`` arrays out; a column equals the
        single-state call up to the rounding of a matrix product).
        """
        rho_k, road_k, road_k1 = road
        h_ext, h_cmp = self._barriers(x, road_k)
        col = (slice(None),) + (None,) * (x.ndim - 1)
        z, held = self.params.z_max, (self._held * self.params.u_max)[col]
        free = self._C @ (self.M @ x + rho_k) + road_k1  # x1 predictions from x_{k+1} with u_k = 0
        hi = (z - (1.0 - gamma) * h_ext - (free - held)) / self._slope[col]
        lo = (-z + (1.0 - gamma) * h_cmp - (free + held)) / self._slope[col]
        return lo.max(axis=0), hi.min(axis=0), h_ext, h_cmp

    def force_bounds(self, x: np.ndarray, k: int, gamma: float) -> tuple[float, float, float, float]:
        """:meth:`bounds` at ``x`` at step ``k`` of the held preview (floats)."""
        u_lo, u_hi, h_ext, h_cmp = self.bounds(x, self.road_terms(k), gamma)
        return float(u_lo), float(u_hi), float(h_ext), float(h_cmp)


def backup_safety_params(
    predictor: BackupPredictor,
    x: np.ndarray,
    road: RoadTerms,
    zr_dot: Any,
    cbf_rate: float,
    action_scale: float,
    action_bound: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``(safety_params, backup_h)`` of :func:`travel_safety_model` at the estimate ``x``.

    ``safety_params = [ż_r, μ_ext, μ_cmp]`` (m/s): the previewed road velocity ``zr_dot`` and the row
    margins (:func:`row_margins`) that make the rows admit exactly the forces of
    :meth:`BackupPredictor.bounds` (``γ = cbf_rate · dt``), as actions clipped to ``±2 action_bound``;
    ``backup_h = [h_ext, h_cmp]`` (m). ``x (4,)`` with its :meth:`~BackupPredictor.road_terms` gives
    ``(3,)`` and ``(2,)``; ``x (4, B)`` with batched terms and ``zr_dot (B,)`` gives ``(B, 3)`` and ``(B, 2)``.
    """
    u_lo, u_hi, h_ext, h_cmp = predictor.bounds(x, road, cbf_rate * predictor.dt)
    if x.ndim == 1:
        u_lo, u_hi, h_ext, h_cmp = float(u_lo), float(u_hi), float(h_ext), float(h_cmp)
    a_lo, a_hi = (np.clip(u / action_scale, -2.0 * action_bound, 2.0 * action_bound) for u in (u_lo, u_hi))
    mu = row_margins(x, (a_lo, a_hi), predictor.params, cbf_rate, action_scale)
    if x.ndim == 1:
        return np.array([zr_dot, mu[0], mu[1]]), np.array([h_ext, h_cmp])
    return np.column_stack([zr_dot, mu[0], mu[1]]), np.column_stack([h_ext, h_cmp])


def row_margins(
    x: np.ndarray,
    action_bounds: tuple[Any, Any],
    params: SuspensionParams,
    cbf_rate: float,
    action_scale: float,
) -> tuple[Any, Any]:
    """``(μ_ext, μ_cmp)`` (m/s) that make the carrier rows of :func:`travel_safety_model` admit exactly
    ``a_lo ≤ a ≤ a_hi`` (``action_bounds``, action units).

    ``extension`` ``h = z_max − x1 − τ v`` (``v = ẋ1``): ``ḣ = −v − τ (d + κ s a)`` with ``s =
    action_scale``, so ``ḣ ≥ −α h + μ`` reads ``a ≤ (−v − τ d + α h − μ)/(τ κ s)`` and ``μ_ext = −v − τ d
    + α h − τ κ s a_hi``; ``compression`` mirrored, ``μ_cmp = v + τ d + α h + τ κ s a_lo``. ``x (4,)``
    gives floats; ``x (4, B)`` (one state per column) with ``(B,)`` bounds gives ``(B,)`` arrays.
    """
    P = params
    kappa = 1.0 / P.m_s + 1.0 / P.m_u
    x1, v, x3 = x[0], x[1] - x[3], x[2]
    d = -kappa * (P.k_s * x1 + P.b_s * v) + P.k_t / P.m_u * x3
    tau, alpha, gain = CARRIER_TIME, float(cbf_rate), CARRIER_TIME * kappa * float(action_scale)
    h_ext, h_cmp = P.z_max - x1 - tau * v, P.z_max + x1 + tau * v
    mu_ext = -v - tau * d + alpha * h_ext - gain * action_bounds[1]
    mu_cmp = v + tau * d + alpha * h_cmp + gain * action_bounds[0]
    if np.ndim(mu_ext) == 0:
        return float(mu_ext), float(mu_cmp)
    return mu_ext, mu_cmp
