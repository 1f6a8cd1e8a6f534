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
inside the limit at every plant sub-step ``t_k + iδ`` (``δ = Δ/S``, ``S`` RK4 sub-steps per period) of
a horizon ``T = N Δ``, with the road known over it (a road preview sensor)::

    h_ext(x_k) = min_{i=0…NS} z_max − x1(t_k + iδ | x_k, u ≡ −u_max)       (m)
    h_cmp(x_k) = min_{i=0…NS} z_max + x1(t_k + iδ | x_k, u ≡ +u_max)

The quarter car is linear, so every prediction is affine in the state and in the input:
:class:`BackupPredictor` builds them from the plant's own sub-step map ``x⁺ = A_δ x + B_δ u + r``
(one RK4 step of the nominal model, ``r`` the road's part from the previewed road velocity at the
integrator's stage times; ``S`` of them make the period map ``x_{k+1} = M x_k + N u_k + ρ_k``). The
road's part of every prediction comes from one road-driven trajectory of the whole ride (superposition).
Hence the zero-order hold needs no bound: the condition the shield enforces is the discrete-time CBF
condition (Agrawal & Sreenath 2017) on the travel at every sub-step of the held period and on the
backup set at the next sample, *exactly*::

    z_max ∓ x1(t_k + jδ | x_k, u)                     ≥ (1 − γ) h(x_k),   j = 1 … S − 1
    min_i z_max ∓ x1(t_{k+1} + iδ | x_{k+1}(u), u_b)  ≥ (1 − γ) h(x_k),   γ = α Δ ∈ (0, 1]

Each term is affine in ``u`` with a positive slope (``e1 Σ_{l<j} A_δ^l B_δ`` inside the period,
``e1 A_δ^i N`` after it: a force pulse raises the travel over the whole horizon at the defaults, the
wheel-hop dip stays above 0; the constructor checks it), so every term is a half-line and together
they are the single bound ``u ≤ u_hi`` (extension) or ``u ≥ u_lo`` (compression). **Invariance:** the
backup itself satisfies it — inside the period its travel terms are terms of ``h(x_k)``'s minimum,
and ``x_{k+1}(u_b)`` continues the backup trajectory of ``x_k``, so its predictions are those of
``x_k`` shifted by ``S`` sub-steps and ``h(x_{k+1}) ≥ h(x_k)`` — as long as the predicted travel does
not reach its extreme at the horizon's end (terminal condition; under held full force the travel
peaks within tens of milliseconds and then swings towards the other side, so ``T = 0.2 s`` covers it;
a step where it fails is reported as ``relaxed``). So ``h ≥ 0`` at one sample implies ``h ≥ 0`` at
every later sample and the travel limit at every plant sub-step, whatever the request, for the exact
nominal model with the previewed road (not assumed constant over a period: its profile at the stage
times enters ``r``). ``grid="samples"`` checks the samples ``i = 0, S, 2S, …`` only and has no rows
inside the period: the rows of version 0.2.0, under which the travel is not checked between samples.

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

from safe_envs.suspension.model import SuspensionParams, linear_matrices
from safe_envs.suspension.road import Road
from shields import Barrier, ControlAffineModel, SafetyModel

__all__ = [
    "CARRIER_TIME",
    "GRIDS",
    "BackupPredictor",
    "backup_safety_params",
    "row_margins",
    "travel_safety_model",
]

RoadTerms = tuple[np.ndarray, np.ndarray, np.ndarray]
"""``(ρ_k, road(k), road(k + 1))``: the preview's part of one step's rows (:meth:`BackupPredictor.road_terms`)."""

GRIDS = ("substeps", "samples")
"""Where :class:`BackupPredictor` checks the travel: at every plant sub-step, or at the control samples only."""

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
        substeps: RK4 sub-steps ``S`` per period (the plant's integrator), sub-step ``δ = Δ/S``.
        horizon_steps: ``N``, the backup horizon in control periods (≥ 1).
        grid: ``"substeps"`` (default): the travel is checked at every plant sub-step, of the backup
            prediction and of the held period; ``"samples"``: at the control samples only (the rows
            of version 0.2.0, which leave the travel unchecked between samples).

    Attributes:
        M, N: the one-period map ``x_{k+1} = M x_k + N u_k + ρ_k`` (``u`` in newtons).
        n: ``N``; substeps: ``S``; grid: the checked grid.
    """

    def __init__(
        self, params: SuspensionParams, dt: float, substeps: int, horizon_steps: int, grid: str = "substeps"
    ) -> None:
        if grid not in GRIDS:
            raise ValueError(f"grid must be one of {GRIDS}, got {grid!r}")
        A, B, E = linear_matrices(params)
        self.params, self.dt, self.substeps, self.n = params, float(dt), int(substeps), int(horizon_steps)
        self.grid = grid
        self._A, self._E = A, E[:, 0]
        S, d = self.substeps, self.dt / self.substeps
        Ad = np.eye(4)
        term = np.eye(4)
        for i in range(1, 5):  # RK4 on a linear system is the 4th-order Taylor polynomial of e^{A d}
            term = term @ (d * A) / i
            Ad = Ad + term
        Bd = (d * np.eye(4) + d * d * A / 2 + d**3 * A @ A / 6 + d**4 * A @ A @ A / 24) @ B[:, 0]
        self._Ad, self._Bd = Ad, Bd
        M, Nv = np.eye(4), np.zeros(4)
        for _ in range(S):
            M, Nv = Ad @ M, Ad @ Nv + Bd
        self.M, self.N = M, Nv
        total = self.n * S  # sub-steps of the horizon
        rows = [np.eye(4)[0]]
        for _ in range(total):
            rows.append(rows[-1] @ Ad)
        C = np.array(rows)  # e1 Ad^i, (N S + 1, 4)
        held = np.concatenate([[0.0], np.cumsum(C[:-1] @ Bd)])  # e1 Σ_{l<i} Ad^l Bd: a held unit force
        stride = 1 if grid == "substeps" else S
        self._grid = slice(0, total + 1, stride)  # checked sub-step indices i of a horizon
        self._grid_next = slice(S, S + total + 1, stride)  # the same from t_{k+1}
        self._intra = slice(1, S) if grid == "substeps" else slice(1, 1)  # j inside the held period
        self._C, self._held = C[self._grid], held[self._grid]
        self._G = self._C.shape[0]
        self._C_in, self._held_in = C[self._intra], held[self._intra]
        self._C_k = np.vstack([self._C, self._C_in])  # every travel term from x_k: the grid, then inside
        self._slope = self._C @ Nv  # e1 Ad^i N: a force held over period k, seen at t_{k+1} + iδ
        self._slope_all = np.concatenate([self._held_in, self._slope])
        self._inv_in, self._inv_next = 1.0 / self._held_in, 1.0 / self._slope
        self._held_max = self._held * params.u_max  # the backup's held full force, per grid point
        self._preview = np.zeros((0, 4 + S))
        self._zr_dot = np.zeros(0)
        if not np.all(self._slope_all > 0.0):
            raise ValueError(
                f"a force pulse lowers the predicted travel somewhere in the {horizon_steps}-period horizon, "
                "so the one-step condition is not a single force bound; shorten the horizon"
            )

    def preview_terms(self, road: Road, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """The preview of a whole ride over ``road``: the table ``(steps + N + 2, 4 + S)`` and the road
        velocities (m/s) at the period starts ``t_0 … t_{steps + N + 1}``.

        Row ``k`` of the table is the *road-driven* trajectory (the plant's RK4 from ``x = 0`` at
        ``t = 0`` under ``u = 0``, the road velocity at the integrator's stage times): its state at
        ``t_k`` (columns 0–3) and its travel at the sub-steps ``t_k + sδ``, ``s = 0 … S − 1``
        (columns 4 …). By superposition (the plant is linear) the road's contribution to a prediction
        from ``x`` at ``t_k`` is that trajectory minus its own free response from ``t_k``.
        """
        S, d = self.substeps, self.dt / self.substeps
        K = steps + self.n + 2
        t = np.arange(K)[:, None] * self.dt + np.arange(S)[None, :] * d
        v0, vm, v1 = (road.velocities(t + c * d).reshape(-1) for c in (0.0, 0.5, 1.0))
        A, E, Ad = self._A, self._E, self._Ad
        # one RK4 sub-step from x = 0 (u = 0) per sub-step m: r_m; then z_{m+1} = Ad z_m + r_m
        k1 = np.multiply.outer(v0, E)
        k2 = (0.5 * d * k1) @ A.T + np.multiply.outer(vm, E)
        k3 = (0.5 * d * k2) @ A.T + np.multiply.outer(vm, E)
        k4 = (d * k3) @ A.T + np.multiply.outer(v1, E)
        r = (d / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        Z = np.zeros((K * S, 4))
        z = np.zeros(4)
        for m in range(K * S):
            Z[m] = z
            z = Ad @ z + r[m]
        table = np.concatenate([Z[::S], Z[:, 0].reshape(K, S)], axis=1)
        return table, v0.reshape(K, S)[:, 0]

    def preview(self, road: Road, steps: int) -> None:
        """Hold :meth:`preview_terms` of ``road`` for :meth:`force_bounds` and :meth:`road_velocity`."""
        self._preview, self._zr_dot = self.preview_terms(road, steps)

    def road_velocity(self, k: int) -> float:
        """The previewed road velocity at ``t_k`` (m/s)."""
        return float(self._zr_dot[k])

    def preview_window(self, k: int) -> np.ndarray:
        """Rows ``k … k + N + 1`` of the held preview table (:meth:`preview_terms`), what step ``k`` reads."""
        return self._preview[k : k + self.n + 2]

    def road_terms(self, k: int) -> RoadTerms:
        """What :meth:`bounds` reads of the held preview at step ``k`` (:meth:`road_terms_of` of one
        window): ``(4,)``, ``(G + S − 1,)``, ``(G,)``."""
        rho, road_k, road_k1 = self.road_terms_of(self.preview_window(k)[None])
        return rho[0], road_k[0], road_k1[0]

    def road_terms_of(self, windows: np.ndarray) -> RoadTerms:
        """The road's part of step ``k``'s rows from ``B`` preview windows (rows ``k … k + N + 1`` of
        :meth:`preview_terms`, ``(B, N + 2, 4 + S)``), one row per window: ``ρ_k`` ``(B, 4)``, the road
        contributions to the travel predictions from ``t_k`` at the checked grid (``G`` horizon points
        then the ``S − 1`` sub-steps inside the period, ``(B, G + S − 1)``) and from ``t_{k+1}``
        (``(B, G)``)."""
        Zk, Zk1 = windows[:, 0, :4], windows[:, 1, :4]
        z1 = windows[:, :, 4:].reshape(windows.shape[0], -1)  # road-driven travel at every sub-step
        rho = Zk1 - Zk @ self.M.T
        road_k = np.concatenate([z1[:, self._grid], z1[:, self._intra]], axis=1) - Zk @ self._C_k.T
        road_k1 = z1[:, self._grid_next] - Zk1 @ self._C.T
        return rho, road_k, road_k1

    def travel(self, x: np.ndarray, k: int, force: float) -> np.ndarray:
        """Predicted travel at the checked grid ``t_k + iδ`` (m) from ``x`` under the held ``force`` (N)."""
        return self._C @ x + self._held * force + self.road_terms(k)[1][: self._G]

    def _barriers(self, X: np.ndarray, road: np.ndarray) -> tuple[Any, Any]:
        """``(h_ext, h_cmp)`` with a trailing axis of length 1, at ``X`` (``(4,)`` or ``(B, 4)``)."""
        free = X @ self._C.T + road[..., : self._G]  # (..., G)
        z = self.params.z_max
        h_ext = (self._held_max - free).min(axis=-1, keepdims=True) + z
        h_cmp = (self._held_max + free).min(axis=-1, keepdims=True) + z
        return h_ext, h_cmp

    def barriers(self, x: np.ndarray, k: int) -> tuple[float, float]:
        """``(h_ext, h_cmp)`` of the backup set at ``x`` at step ``k`` (m)."""
        h_ext, h_cmp = self._barriers(x, self.road_terms(k)[1])
        return float(h_ext[0]), float(h_cmp[0])

    def bounds(self, x: np.ndarray, road: RoadTerms, gamma: float) -> tuple[Any, Any, Any, Any]:
        """``(u_lo, u_hi, h_ext, h_cmp)``: the forces (N) that keep every checked travel margin of the
        held period and every backup margin from ``x_{k+1}`` at least ``(1 − γ) h(x)``.

        ``x``: the state ``(4,)`` with its step's :meth:`road_terms` (floats out), or ``B`` states ``(4, B)``
        (one column each) with :meth:`road_terms_of` (``(B,)`` arrays out; a column equals the
        single-state call up to the rounding of a matrix product).
        """
        rho_k, road_k, road_k1 = road
        X = x.T  # one state per row
        h_ext, h_cmp = self._barriers(X, road_k)
        z, held = self.params.z_max, self._held_max
        c_ext = z - (1.0 - gamma) * h_ext  # travel each term may reach (extension), (..., 1)
        c_cmp = -z + (1.0 - gamma) * h_cmp  # and the least it may reach (compression)
        # travel at t_{k+1} + iδ from x_{k+1} with u_k = 0, under the backup afterwards (∓ held)
        nxt = (X @ self.M.T + rho_k) @ self._C.T + road_k1
        hi = ((c_ext - nxt + held) * self._inv_next).min(axis=-1)
        lo = ((c_cmp - nxt - held) * self._inv_next).max(axis=-1)
        if self._inv_in.size:  # travel at t_k + jδ, j = 1 … S − 1, from x_k with u_k = 0
            inside = X @ self._C_in.T + road_k[..., self._G :]
            hi = np.minimum(hi, ((c_ext - inside) * self._inv_in).min(axis=-1))
            lo = np.maximum(lo, ((c_cmp - inside) * self._inv_in).max(axis=-1))
        return lo, hi, h_ext[..., 0], h_cmp[..., 0]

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
