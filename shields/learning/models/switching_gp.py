"""Batch multi-output GP for switching systems and its CLF/CBF cone shield (T ch. 6).

On a switching system ``ẋ = Σ_r σ_r(x) (f_r(x) + g_r(x) u)`` (T §3.1.3, eq. 3.4) with one unswitched
nominal model, the condition of every certificate (CLF or CBF) carries a residual that is control
affine *per region* ``r``: ``Δ_{r,o}(x, u) = [φ0, φ]_{r,o}(x) · ū``, ``ū = [1; u]`` (T ch. 6). One GP per
(region, output) with the affine dot-product kernel of Castañeda et al. 2021,

    k((x, u), (x', u')) = Σ_i ū_i ū'_i s_i² exp(−½ Σ_d (z_d − z'_d)² / ℓ_{i,d}²),     z = features of (x, p)

learns them; the ``R × O`` GPs' hyperparameters are fitted as one batch: the sum of their negative log
marginal likelihoods, minimised in one L-BFGS-B call over the stacked vector with the exact gradient,
on batched (padded) Cholesky factors (:class:`BatchAffineGP`). The GPs are independent, so the batch
optimum is each GP's own optimum; the batch saves the per-GP optimiser overhead.

The active region is *given* (the road layout is known): ``region(x, p)`` is an argument of the
predictor and of the shield, never learned. :class:`SwitchingGPShield` enforces, at the active
region's residual model, a soft cone for each CLF row (slack penalised in the objective) and a hard
cone for each CBF row (:func:`shields.learning.cone.solve_cone_filter`).

**What the bound covers.** At one (state, input), if the residual is a sample of the region's GP with
these hyperparameters, ``P(ψ ≥ 0) ≥ Φ(β)`` for each hard row; it does not cover hyperparameters fitted on
the same data, finite-difference error of the targets, a wrong region map, the step at which the region
switches (the residual there mixes two regions), the sampled-data hold of ``u`` beyond what the forward
difference absorbs, or the union over rows and steps.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.linalg import solve_triangular
from scipy.linalg.lapack import dpotri
from scipy.optimize import minimize

from shields.learning.calibration import Calibration, fit_with_holdout
from shields.learning.dataset import ResidualDataset

__all__ = ["BatchAffineGP", "SwitchingResidualGP"]

_LOG2PI = float(np.log(2.0 * np.pi))
_JITTER = 1e-9  # diagonal jitter relative to the largest prior variance over the data's inputs
RegionFn = Callable[[np.ndarray, np.ndarray], int]


class BatchAffineGP:
    """``G`` independent GPs with the affine dot-product kernel, hyperparameters fitted as one batch.

    Args:
        n_inputs: ``m`` (the kernel has ``m + 1`` components, one per entry of ``ū``).
        n_features: ``d``, length of each feature vector ``z``.
        max_points: data kept per GP (deterministic even-stride subsample above it).
        noise_floor: lower bound of each noise variance, relative to that GP's target variance.

    Hyperparameters (per GP, natural logs, :attr:`theta` of shape ``(G, P)``): ``log s_i²`` (``m + 1``),
    ``log ℓ_{i,d}`` (``(m + 1) d``, in units of the features' overall standard deviation) and
    ``log σ²``.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> Z = rng.uniform(-1, 1, (50, 1)); U = rng.uniform(-1, 1, (50, 1))
        >>> y = np.sin(2 * Z[:, 0]) + 0.5 * U[:, 0]       # φ0 = sin 2z, φ1 = 0.5
        >>> gp = BatchAffineGP(1, 1).fit([Z], [U], [y])
        >>> mean, L = gp.predict(0, np.array([0.3]))
        >>> bool(np.allclose(mean, [np.sin(0.6), 0.5], atol=0.05))
        True
    """

    def __init__(self, n_inputs: int, n_features: int, *, max_points: int = 200, noise_floor: float = 1e-6):
        for name, v, lo in (
            ("n_inputs", n_inputs, 1),
            ("n_features", n_features, 1),
            ("max_points", max_points, 2),
        ):
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")
        if not noise_floor > 0:
            raise ValueError(f"noise_floor must be > 0, got {noise_floor!r}")
        self.m, self.d = n_inputs, n_features
        self.max_points, self.noise_floor = max_points, float(noise_floor)
        self.theta: np.ndarray | None = None
        self._fitted: list[bool] = []

    @property
    def n_params(self) -> int:
        """Hyperparameters per GP."""
        k = self.m + 1
        return k + k * self.d + 1

    # ------------------------------------------------------------------ batched likelihood
    def _split(self, th: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = self.m + 1
        return th[:, :k], th[:, k : k + k * self.d].reshape(-1, k, self.d), th[:, -1]

    def _comps(self, th, Z1, Z2, U1, U2, scale):
        """Per-component kernels ``(G, k, N1, N2)`` (``ū`` products included) and squared distances."""
        ls2, lell, _ = self._split(th)
        G, N1, N2, k = Z1.shape[0], Z1.shape[1], Z2.shape[1], self.m + 1
        D2 = ((Z1[:, :, None, :] - Z2[:, None, :, :]) / scale) ** 2  # (G, N1, N2, d)
        ell2 = np.exp(2.0 * lell)  # (G, k, d)
        quad = D2.reshape(G, N1 * N2, self.d) @ np.swapaxes(1.0 / ell2, 1, 2)  # (G, N1 N2, k)
        E = np.exp(-0.5 * np.swapaxes(quad, 1, 2)).reshape(G, k, N1, N2)
        UU = np.swapaxes(U1, 1, 2)[:, :, :, None] * np.swapaxes(U2, 1, 2)[:, :, None, :]
        return np.exp(ls2)[:, :, None, None] * E * UU, D2, ell2

    def _objective(self, flat: np.ndarray) -> tuple[float, np.ndarray]:
        th = flat.reshape(self._G, self.n_params)
        y, mask, yvar = self._yp, self._mask, self._yvar
        G, N, k = y.shape[0], y.shape[1], self.m + 1
        M2, D2 = self._M2, self._D2
        ls2, lell, _ = self._split(th)
        ell2 = np.exp(2.0 * lell)  # (G, k, d)
        quad = D2.reshape(G, N * N, self.d) @ np.swapaxes(1.0 / ell2, 1, 2)  # (G, N N, k)
        Kc = np.exp(ls2)[:, :, None, None] * np.exp(-0.5 * np.swapaxes(quad, 1, 2)).reshape(G, k, N, N)
        Kc *= self._UU  # ū products, zero on padded entries
        noise = np.exp(th[:, -1]) + self.noise_floor * yvar
        jitter = _JITTER * np.exp(th[:, :k]).sum(axis=1) * self._u2max
        eye = np.eye(N)
        K = Kc.sum(axis=1) + np.where(mask[:, :, None], (noise + jitter)[:, None, None] * eye, eye)
        try:  # padded rows and columns are the identity: they add nothing to the likelihood
            L = np.linalg.cholesky(K)
        except np.linalg.LinAlgError:  # a step far outside the data's scale: reject it
            return 1e30, np.zeros_like(flat)
        Kinv = np.empty_like(K)
        for g in range(G):  # K⁻¹ from its Cholesky factor (LAPACK potri)
            Li, _ = dpotri(L[g], lower=1)
            Kinv[g] = np.tril(Li) + np.tril(Li, -1).T
        alpha = (Kinv @ y[:, :, None])[:, :, 0]
        nll = 0.5 * ((y * alpha).sum(axis=1) + 2 * np.log(np.diagonal(L, 0, 1, 2)).sum(axis=1))
        nll = nll + 0.5 * mask.sum(axis=1) * _LOG2PI
        Wm = (Kinv - alpha[:, :, None] * alpha[:, None, :]) * M2  # dNLL/dK = ½ Wm
        WK = Wm[:, None] * Kc  # (G, k, N, N)
        grad = np.zeros_like(th)
        grad[:, :k] = 0.5 * WK.sum(axis=(2, 3))
        grad[:, k:-1] = (0.5 * (WK.reshape(G, k, N * N) @ D2.reshape(G, N * N, self.d)) / ell2).reshape(G, -1)
        grad[:, -1] = 0.5 * np.exp(th[:, -1]) * np.trace(Wm, axis1=1, axis2=2)
        return float(nll.sum()), grad.reshape(-1)

    def fit(
        self, Z: Sequence[np.ndarray], U: Sequence[np.ndarray], y: Sequence[np.ndarray], *, maxiter: int = 300
    ) -> BatchAffineGP:
        """Fit ``G = len(Z)`` GPs: features ``Z[g] (N_g, d)``, inputs ``U[g] (N_g, m)``, targets ``y[g]``.

        One L-BFGS-B call over all ``G`` hyperparameter vectors (warm-started from the last fit when the
        batch size is unchanged). A GP with fewer than 2 points is not fitted: it predicts zero mean
        and zero variance (:meth:`predict` then reports it as unfitted).
        """
        if not (len(Z) == len(U) == len(y)) or not Z:
            raise ValueError(
                f"Z, U, y must be equal-length non-empty lists, got {len(Z)}, {len(U)}, {len(y)}"
            )
        data = []
        for g, (z, u, t) in enumerate(zip(Z, U, y, strict=True)):
            z = np.asarray(z, dtype=float).reshape(-1, self.d)
            u = np.asarray(u, dtype=float).reshape(len(z), self.m)
            t = np.asarray(t, dtype=float).reshape(len(z))
            if not (np.isfinite(z).all() and np.isfinite(u).all() and np.isfinite(t).all()):
                raise ValueError(f"GP {g}: features, inputs and targets must be finite")
            keep = _stride(len(z), self.max_points)
            data.append((z[keep], np.c_[np.ones(len(keep)), u[keep]], t[keep]))
        G, N = len(data), max(2, max(len(t) for _, _, t in data))
        self._G = G
        allz = (
            np.concatenate([z for z, _, _ in data])
            if any(len(z) for z, _, _ in data)
            else np.zeros((1, self.d))
        )
        self._scale = np.maximum(allz.std(axis=0), 1e-6) if len(allz) > 1 else np.ones(self.d)
        self._Zp, self._Up = np.zeros((G, N, self.d)), np.zeros((G, N, self.m + 1))
        self._yp, self._mask = np.zeros((G, N)), np.zeros((G, N), bool)
        self._yvar = np.ones(G)
        for g, (z, u, t) in enumerate(data):
            n = len(t)
            self._Zp[g, :n], self._Up[g, :n], self._yp[g, :n], self._mask[g, :n] = z, u, t, True
            self._yvar[g] = max(float(t.var()) if n > 1 else 0.0, 1e-12)
        self._M2 = self._mask[:, :, None] & self._mask[:, None, :]
        self._D2 = ((self._Zp[:, :, None, :] - self._Zp[:, None, :, :]) / self._scale) ** 2
        Ut = np.swapaxes(self._Up, 1, 2)
        self._UU = Ut[:, :, :, None] * Ut[:, :, None, :] * self._M2[:, None]
        self._fitted = [len(t) >= 2 for _, _, t in data]
        self._u2max = np.array([float((u**2).sum(axis=1).max()) if len(u) else 1.0 for _, u, _ in data])
        if self.theta is None or self.theta.shape[0] != G:
            th0 = np.zeros((G, self.n_params))
            k = self.m + 1
            u2 = np.array([(u**2).mean(axis=0) if len(u) else np.ones(k) for _, u, _ in data])
            th0[:, :k] = np.log(self._yvar[:, None] / (k * np.maximum(u2, 1e-6)))
            th0[:, -1] = np.log(0.01 * self._yvar)
            self.theta = th0
        lo = np.tile(
            np.r_[np.full(self.m + 1, -40.0), np.full((self.m + 1) * self.d, np.log(0.02)), -40.0], G
        )
        hi = np.tile(np.r_[np.full(self.m + 1, 20.0), np.full((self.m + 1) * self.d, np.log(50.0)), 20.0], G)
        x0 = np.clip(self.theta.reshape(-1), lo, hi)
        res = minimize(
            self._objective,
            x0,
            jac=True,
            method="L-BFGS-B",
            bounds=list(zip(lo, hi, strict=True)),
            options={"maxiter": maxiter, "ftol": 1e-11, "gtol": 1e-6},
        )
        self.theta = res.x.reshape(G, self.n_params)
        self.nll = float(res.fun)
        self._cache()
        return self

    def _cache(self) -> None:
        assert self.theta is not None
        self._L, self._alpha, self._n = [], [], []
        for g in range(self._G):
            n = int(self._mask[g].sum())
            self._n.append(n)
            if not self._fitted[g]:
                self._L.append(np.zeros((0, 0)))
                self._alpha.append(np.zeros(0))
                continue
            th = self.theta[g : g + 1]
            Z, U = self._Zp[g : g + 1, :n], self._Up[g : g + 1, :n]
            K = self._comps(th, Z, Z, U, U, self._scale)[0][0].sum(axis=0)
            jitter = _JITTER * np.exp(th[0, : self.m + 1]).sum() * self._u2max[g]
            K[np.diag_indices(n)] += np.exp(th[0, -1]) + self.noise_floor * self._yvar[g] + jitter
            L = np.linalg.cholesky(K)
            self._L.append(L)
            self._alpha.append(solve_triangular(L.T, solve_triangular(L, self._yp[g, :n], lower=True)))
        N = self._Zp.shape[1]
        self._Linv_p = np.zeros((self._G, N, N))  # padded L⁻¹ and α for the batched prediction
        self._alpha_p = np.zeros((self._G, N))
        for g in range(self._G):
            n = self._n[g]
            if self._fitted[g]:
                self._Linv_p[g, :n, :n] = solve_triangular(self._L[g], np.eye(n), lower=True)
                self._alpha_p[g, :n] = self._alpha[g]

    def hyperparameters(self, g: int) -> dict[str, np.ndarray | float]:
        """GP ``g``'s hyperparameters in physical units: component variances ``s_i²`` ``(m+1,)``,
        lengthscales ``ℓ_{i,d}`` ``(m+1, d)`` in the features' units, noise variance ``σ²``."""
        if self.theta is None:
            raise RuntimeError("BatchAffineGP: call fit() first")
        ls2, lell, ln = self._split(self.theta[g : g + 1])
        noise = float(np.exp(ln[0])) + self.noise_floor * float(self._yvar[g])
        return {"variances": np.exp(ls2[0]), "lengthscales": np.exp(lell[0]) * self._scale, "noise": noise}

    def nll_per_gp(self) -> np.ndarray:
        """Negative log marginal likelihood of each GP at the fitted hyperparameters, ``(G,)``."""
        out = np.zeros(self._G)
        for g in range(self._G):
            if self._fitted[g]:
                n = self._n[g]
                y = self._yp[g, :n]
                out[g] = 0.5 * (y @ self._alpha[g]) + np.log(np.diag(self._L[g])).sum() + 0.5 * n * _LOG2PI
        return out

    def predict(self, g: int, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """GP ``g`` at features ``z (d,)``: posterior mean of ``[φ0, φ]`` ``(m+1,)`` and a factor
        ``L (m+1, m+1)`` of its covariance (``σ(ū) = ‖Lᵀ ū‖``). Unfitted GP: zeros."""
        mean, L = self.predict_many([g], z)
        return mean[0], L[0]

    def predict_many(self, gs: Sequence[int], z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` for the GPs ``gs`` at one feature vector, batched: ``(len(gs), m+1)`` means
        and ``(len(gs), m+1, m+1)`` factors (cached ``L⁻¹`` and ``α``; zeros for unfitted GPs)."""
        k, idx = self.m + 1, np.asarray(gs, dtype=int)
        if self.theta is None:
            return np.zeros((idx.size, k)), np.zeros((idx.size, k, k))
        th = self.theta[idx]
        Zs = np.broadcast_to(np.asarray(z, dtype=float).reshape(1, 1, self.d), (idx.size, 1, self.d))
        Kc = self._comps(th, Zs, self._Zp[idx], np.ones((idx.size, 1, k)), self._Up[idx], self._scale)[0]
        C = Kc[:, :, 0, :]  # (G', k, N): cov(φ_i(z), y_j) = k_i(z, z_j) ū_{j,i}; 0 on padding
        mean = (C @ self._alpha_p[idx][:, :, None])[:, :, 0]
        V = self._Linv_p[idx] @ np.swapaxes(C, 1, 2)  # (G', N, k)
        S = np.exp(th[:, :k])[:, :, None] * np.eye(k) - np.swapaxes(V, 1, 2) @ V
        lam, Q = np.linalg.eigh(0.5 * (S + np.swapaxes(S, 1, 2)))
        L = Q * np.sqrt(np.maximum(lam, 0.0))[:, None, :]
        off = ~np.array([self._fitted[g] for g in idx], dtype=bool)
        mean[off], L[off] = 0.0, 0.0
        return mean, L


def _stride(N: int, k: int) -> np.ndarray:
    if N <= k:
        return np.arange(N)
    return np.unique(np.linspace(0, N - 1, k).round().astype(int))


class SwitchingResidualGP:
    """The batch multi-output GP of T ch. 6 as a :class:`~shields.learning.ResidualPredictor`.

    One :class:`BatchAffineGP` member per (region, output); ``predict(x, p)`` evaluates the members of
    the region ``region(x, p)`` (the known layout) for every output at once.

    Args:
        region: ``(x, p) -> r`` in ``range(n_regions)``, the switching signal (T eq. 3.4), known.
        n_regions: ``R``.
        n_outputs: ``O``, the safety model's rows (CLF and CBF rows, in its order).
        input_dim: ``m``.
        features: indices into ``[x; p]`` the kernel sees.
        max_points: data kept per (region, output).
    """

    def __init__(
        self,
        region: RegionFn,
        n_regions: int,
        n_outputs: int,
        input_dim: int,
        features: Sequence[int],
        *,
        max_points: int = 200,
    ) -> None:
        if not callable(region):
            raise TypeError(f"region must be a callable (x, p) -> int, got {region!r}")
        for name, v in (("n_regions", n_regions), ("n_outputs", n_outputs)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        self.region, self.R, self.O = region, n_regions, n_outputs
        self.features = tuple(int(i) for i in features)
        if not self.features:
            raise ValueError("features must name at least one entry of [x; p]")
        self.gp = BatchAffineGP(input_dim, len(self.features), max_points=max_points)
        self.fitted = False
        #: held-out calibration of the last fit with ``holdout`` (None otherwise)
        self.calibration: Calibration | None = None

    def regions_of(self, states: np.ndarray, params: np.ndarray) -> np.ndarray:
        """``region(x_j, p_j)`` for every row, checked to lie in ``range(n_regions)``."""
        q = np.array([int(self.region(x, p)) for x, p in zip(states, params, strict=True)], dtype=int)
        if q.size and (q.min() < 0 or q.max() >= self.R):
            raise ValueError(f"region(x, p) must be in range({self.R}), got values {np.unique(q)}")
        return q

    def fit(
        self, dataset: ResidualDataset, *, holdout: float | None = None, seed: int = 0, delta: float = 0.01
    ) -> None:
        """Fit every (region, output) GP to the rows of ``dataset`` in that region, as one batch.

        ``holdout``, ``seed``, ``delta``: as :meth:`AffineGP.fit <shields.learning.AffineGP.fit>`
        (held-out coverage per row, all regions together, in :attr:`calibration`).
        """
        self.calibration = fit_with_holdout(self, self._fit, dataset, holdout, seed, delta)

    def _fit(self, dataset: ResidualDataset) -> None:
        if dataset.targets.shape[1] != self.O:
            raise ValueError(f"dataset has {dataset.targets.shape[1]} outputs, the predictor {self.O}")
        q = self.regions_of(dataset.states, dataset.params)
        feats = np.c_[dataset.states, dataset.params][:, self.features]
        Z, U, y = [], [], []
        for r in range(self.R):
            for o in range(self.O):
                sel = (q == r) & dataset.valid[:, o]
                Z.append(feats[sel])
                U.append(dataset.inputs[sel])
                y.append(dataset.targets[sel, o])
        self.gp.fit(Z, U, y)
        self.fitted = True

    def predict(self, x: np.ndarray, params: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Mean ``(O, m+1)`` and covariance factors ``(O, m+1, m+1)`` of the active region's residuals."""
        k = self.gp.m + 1
        if not self.fitted:
            return np.zeros((self.O, k)), np.zeros((self.O, k, k))
        p = np.zeros(0) if params is None else np.asarray(params, dtype=float).reshape(-1)
        return self.predict_region(x, p, int(self.region(x, p)))

    def predict_region(
        self, x: np.ndarray, params: np.ndarray | None, r: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`predict`, for the residual models of region ``r`` (whatever ``region(x, p)`` says)."""
        k = self.gp.m + 1
        if not self.fitted:
            return np.zeros((self.O, k)), np.zeros((self.O, k, k))
        if not 0 <= r < self.R:
            raise ValueError(f"region must be in range({self.R}), got {r}")
        p = np.zeros(0) if params is None else np.asarray(params, dtype=float).reshape(-1)
        z = np.r_[np.asarray(x, dtype=float).reshape(-1), p][list(self.features)]
        return self.gp.predict_many(range(r * self.O, (r + 1) * self.O), z)
