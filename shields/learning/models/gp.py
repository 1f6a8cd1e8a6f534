"""GP residual model with the affine dot-product kernel (Castañeda et al. 2021; T ch. 5).

Each barrier's residual ``Δ(x, u) = φ0(x) + φ(x)ᵀu = [φ0, φ]·ū`` gets one GP with the kernel::

    k((x, u), (x', u')) = Σ_c ū_c k_c(x, x') ū'_c,        ū = [1; u],  c = 0 … m

i.e. independent GPs for the components ``φ0, φ_1 … φ_m`` observed only through their ``ū``-weighted
sum. ``k_c`` is an ARD squared exponential ``s_c² exp(−½ Σ_d (x_d − x'_d)²/ℓ_{cd}²)`` or a constant
``s_c²`` (``φ`` of a mass mismatch is constant in ``x``). With training data ``(x_j, ū_j, z_j)`` and
``K = Σ_c (ū_c ū_cᵀ) ∘ K_c + σ_n² I``, the posterior of the coefficient vector at ``x`` is
``mean(x) = B(x)ᵀ K⁻¹ z`` and ``Σ(x) = diag(s²) − B(x)ᵀ K⁻¹ B(x)`` with ``B(x)_{jc} = k_c(x_j, x) ū_{j,c}``,
so for every ``u`` at once the residual's mean is ``mean(x)·ū`` and its variance ``ūᵀ Σ(x) ū``
(:class:`AffineGP.predict` returns ``L(x)`` with ``L Lᵀ = Σ(x)``).

**Fitting** (between episodes): hyperparameters ``log s_c², log ℓ_{cd}, log σ_n²`` by maximising the
marginal likelihood with scipy's L-BFGS-B and the analytic gradient
``½ tr((K⁻¹ − ααᵀ) ∂K)``: with ``n ≤ 300`` points the gradient costs one ``n³`` inverse, a few
milliseconds in numpy, whereas torch autograd adds its import (about a second) and tensor conversions
for no gain at this size. Targets are scaled by their standard deviation (zero prior mean).

**Data cap and selection rule**: at most ``max_points`` points per barrier, chosen by farthest-point
sampling over the standardised GP inputs ``[features, u]`` starting at the point with the smallest
barrier value (nearest to the boundary); it covers the visited region evenly and always keeps the
boundary, where the constraint acts.

**Per-step prediction** uses cached factors: ``L_K⁻¹`` (explicit inverse of the Cholesky factor of ``K``)
and ``α = K⁻¹ z`` (the covariance is ``diag(s²) − VᵀV`` with ``V = L_K⁻¹ B``, positive semidefinite
by construction; rounding is repaired by clipping), all barriers batched in one set of numpy calls (the training sets are padded to one
length with zero-weight points, which changes nothing). BLAS should run on one thread in the per-step
path: for these sizes a thread pool only adds wake-up latency. :class:`~shields.learning.GPCBFShield`
pins it at construction (:func:`~shields.learning.pin_blas_threads`, threadpoolctl, process-wide);
without threadpoolctl set ``OMP_NUM_THREADS=1`` before numpy starts.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize

from shields.learning.calibration import Calibration, fit_with_holdout
from shields.learning.dataset import ResidualDataset
from shields.typing import ArrayLike

__all__ = ["AffineGP", "farthest_point_subset"]

KERNELS = ("rbf", "constant")
JITTER = 1e-8
"""Jitter added to the kernel matrix's diagonal before its Cholesky factorisation (numerical stability)."""


def farthest_point_subset(Z: np.ndarray, k: int, start: int) -> np.ndarray:
    """Indices of ``k`` rows of ``Z`` chosen by farthest-point sampling (Euclidean), from ``start``."""
    n = Z.shape[0]
    if n <= k:
        return np.arange(n)
    chosen = [start]
    d = np.sum((Z - Z[start]) ** 2, axis=1)
    for _ in range(k - 1):
        j = int(np.argmax(d))
        chosen.append(j)
        d = np.minimum(d, np.sum((Z - Z[j]) ** 2, axis=1))
    return np.array(sorted(chosen))


class AffineGP:
    """One affine-kernel GP per barrier; implements :class:`~shields.learning.ResidualPredictor`.

    Args:
        n_outputs: number of barriers (outputs).
        input_dim: ``m``, the number of inputs.
        features: ``(x, p) -> (d,)`` array, the GP's input (default: ``x`` and ``p`` concatenated). Choose
            the coordinates the residual depends on (e.g. drop an ever-growing position).
        kernels: ``"rbf"`` or ``"constant"`` per component ``[φ0, φ_1 … φ_m]`` (one string: all).
        max_points: data cap per barrier (selection rule in the module docstring).
        noise_bounds: bounds of the noise variance in units of the targets' variance. The floor (1e-4:
            a noise std of 1 % of the targets') stands for the targets' own error (finite-difference
            bias, estimate noise) and keeps ``K`` well conditioned.
        fit_hyperparameters: ``False`` keeps the current hyperparameters (the posterior is refitted).
        maxiter: L-BFGS-B iterations.
    """

    def __init__(
        self,
        n_outputs: int,
        input_dim: int,
        *,
        features: Callable[[np.ndarray, np.ndarray | None], np.ndarray] | None = None,
        kernels: str | Sequence[str] = "rbf",
        max_points: int = 200,
        noise_bounds: tuple[float, float] = (1e-4, 1.0),
        fit_hyperparameters: bool = True,
        maxiter: int = 100,
    ) -> None:
        self.n_outputs, self.m = int(n_outputs), int(input_dim)
        kern = [kernels] * (self.m + 1) if isinstance(kernels, str) else list(kernels)
        if len(kern) != self.m + 1 or any(k not in KERNELS for k in kern):
            raise ValueError(f"kernels must be one of {KERNELS} or {self.m + 1} of them, got {kernels!r}")
        if max_points < 1:
            raise ValueError(f"max_points must be >= 1, got {max_points!r}")
        self.kernels = tuple(kern)
        self.features = features
        self.max_points = int(max_points)
        self.noise_bounds = (float(noise_bounds[0]), float(noise_bounds[1]))
        self.fit_hyperparameters = bool(fit_hyperparameters)
        self.maxiter = int(maxiter)
        self.theta: list[np.ndarray | None] = [None] * self.n_outputs
        self.fitted = False
        #: held-out calibration of the last fit with ``holdout`` (None otherwise)
        self.calibration: Calibration | None = None

    # ----------------------------------------------------------------- features
    def _feat(self, x: np.ndarray, p: np.ndarray | None) -> np.ndarray:
        if self.features is not None:
            return np.asarray(self.features(x, p), dtype=float).reshape(-1)
        return np.concatenate(
            [np.asarray(x, float).reshape(-1), np.zeros(0) if p is None else np.asarray(p, float).reshape(-1)]
        )

    # ----------------------------------------------------------------- hyperparameters
    def _unpack(self, theta: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray, float]:
        c = self.m + 1
        s2 = np.exp(theta[:c])
        ell = np.full((c, d), np.inf)
        k = c
        for i, kind in enumerate(self.kernels):
            if kind == "rbf":
                ell[i] = np.exp(theta[k : k + d])
                k += d
        return s2, ell, float(np.exp(theta[k]))

    @staticmethod
    def _sqdist(X: np.ndarray) -> np.ndarray:
        return (X[:, None, :] - X[None, :, :]) ** 2  # (n, n, d)

    def _nll(
        self, theta: np.ndarray, D2: np.ndarray, Ub: np.ndarray, y: np.ndarray
    ) -> tuple[float, np.ndarray]:
        n, _, d = D2.shape
        s2, ell, noise = self._unpack(theta, d)
        comps, grads_ell = [], []
        K = noise * np.eye(n)
        for c, kind in enumerate(self.kernels):
            UU = np.outer(Ub[:, c], Ub[:, c])
            if kind == "rbf":
                E = np.exp(-0.5 * np.einsum("ijd,d->ij", D2, 1.0 / ell[c] ** 2))
            else:
                E = np.ones((n, n))
            Kc = s2[c] * UU * E
            comps.append(Kc)
            K += Kc
            if kind == "rbf":
                grads_ell.append((c, Kc, ell[c]))
        try:
            Lc = np.linalg.cholesky(K + JITTER * np.eye(n))
        except np.linalg.LinAlgError:
            return 1e25, np.zeros_like(theta)
        alpha = sla.cho_solve((Lc, True), y)
        nll = 0.5 * float(y @ alpha) + float(np.log(np.diag(Lc)).sum()) + 0.5 * n * math.log(2 * math.pi)
        Kinv = sla.cho_solve((Lc, True), np.eye(n))
        Q = Kinv - np.outer(alpha, alpha)
        g = [0.5 * float(np.sum(Q * Kc)) for Kc in comps]
        for _, Kc, ell_c in grads_ell:
            for dd in range(d):
                g.append(0.5 * float(np.sum(Q * Kc * D2[:, :, dd])) / ell_c[dd] ** 2)
        g.append(0.5 * noise * float(np.trace(Q)))
        return nll, np.array(g)

    def _theta0(self, d: int) -> np.ndarray:
        parts = [np.full(self.m + 1, math.log(0.5))]
        parts += [np.zeros(d) for k in self.kernels if k == "rbf"]
        parts.append(np.array([math.log(1e-2)]))
        return np.concatenate(parts)

    def _bounds(self, d: int) -> list[tuple[float, float]]:
        b = [(math.log(1e-6), math.log(1e3))] * (self.m + 1)
        b += [(math.log(5e-2), math.log(1e3))] * (d * sum(k == "rbf" for k in self.kernels))
        b.append((math.log(self.noise_bounds[0]), math.log(self.noise_bounds[1])))
        return b

    # ----------------------------------------------------------------- fit
    def fit(
        self, dataset: ResidualDataset, *, holdout: float | None = None, seed: int = 0, delta: float = 0.01
    ) -> None:
        """Select at most ``max_points`` points per barrier, fit hyperparameters (L-BFGS-B on the
        marginal likelihood, warm-started from the previous fit) and cache the posterior factors.

        ``holdout`` (a fraction in (0, 1)): fit on the rest of a seeded split
        (:func:`~shields.learning.calibration.split_holdout`, whole episodes where there are several)
        and measure the held-out coverage of ``Δ ≥ μ − βσ`` and the split-conformal ``β`` at risk
        ``delta``: stored as :attr:`calibration` (:class:`~shields.learning.calibration.Calibration`)
        and logged on the ``shields.learning`` logger. Without it :attr:`calibration` is ``None``.
        """
        self.calibration = fit_with_holdout(self, self._fit, dataset, holdout, seed, delta)

    def _fit(self, dataset: ResidualDataset) -> None:
        if dataset.targets.shape[1] != self.n_outputs:
            raise ValueError(f"dataset has {dataset.targets.shape[1]} outputs, the GP {self.n_outputs}")
        if dataset.inputs.shape[1] != self.m:
            raise ValueError(f"dataset has {dataset.inputs.shape[1]} inputs, the GP {self.m}")
        F = np.array(
            [
                self._feat(x, p if p.size else None)
                for x, p in zip(dataset.states, dataset.params, strict=True)
            ]
        )
        ok_any = dataset.valid.any(axis=1)
        if not ok_any.any():
            raise ValueError("dataset has no valid target")
        self.f_mean = F[ok_any].mean(axis=0)
        self.f_std = np.maximum(F[ok_any].std(axis=0), 1e-9)
        Fs = (F - self.f_mean) / self.f_std
        U = dataset.inputs
        u_std = np.maximum(U[ok_any].std(axis=0), 1e-9)
        sets = []
        for i in range(self.n_outputs):
            idx = np.flatnonzero(dataset.valid[:, i] & np.isfinite(dataset.targets[:, i]))
            if idx.size == 0:
                raise ValueError(f"output {dataset.output_names[i]!r} has no valid target")
            Z = np.hstack([Fs[idx], U[idx] / u_std])
            start = int(np.argmin(dataset.h[idx, i]))
            sel = idx[farthest_point_subset(Z, self.max_points, start)]
            sets.append(sel)
        d = Fs.shape[1]
        n_max = max(len(s) for s in sets)
        c = self.m + 1
        nb = self.n_outputs
        self._Xs = np.zeros((nb, c, n_max, d))
        self._Ub = np.zeros((nb, c, n_max))
        self._Linv = np.zeros((nb, n_max, n_max))
        self._alpha = np.zeros((nb, n_max))
        self._s2 = np.zeros((nb, c))
        self._inv_ell2 = np.zeros((nb, c, d))
        self._Xsq = np.zeros((nb, c, n_max))
        self._yscale = np.ones(nb)
        self.n_points = [len(s) for s in sets]
        for i, sel in enumerate(sets):
            X, y = Fs[sel], dataset.targets[sel, i]
            Ub = np.hstack([np.ones((len(sel), 1)), U[sel]])
            ys = max(float(np.std(y)), 1e-9)
            yn = y / ys
            D2 = self._sqdist(X)
            prev = self.theta[i]
            theta = prev if prev is not None else self._theta0(d)
            if self.fit_hyperparameters:
                res = minimize(
                    self._nll, theta, args=(D2, Ub, yn), jac=True, method="L-BFGS-B",
                    bounds=self._bounds(d), options={"maxiter": self.maxiter},
                )  # fmt: skip
                theta = res.x
            self.theta[i] = theta
            s2, ell, noise = self._unpack(theta, d)
            n = len(sel)
            K = noise * np.eye(n)
            for cc, kind in enumerate(self.kernels):
                E = np.exp(-0.5 * np.einsum("ijd,d->ij", D2, 1.0 / ell[cc] ** 2)) if kind == "rbf" else 1.0
                K += s2[cc] * np.outer(Ub[:, cc], Ub[:, cc]) * E
            Lc = np.linalg.cholesky(K + JITTER * np.eye(n))
            Linv = sla.solve_triangular(Lc, np.eye(n), lower=True)
            self._Linv[i, :n, :n] = Linv
            self._Linv[i, n:, n:] = np.eye(n_max - n)
            self._alpha[i, :n] = Linv.T @ (Linv @ yn)
            inv_ell2 = np.where(np.isfinite(ell), 1.0 / ell**2, 0.0)
            self._inv_ell2[i] = inv_ell2
            self._Xs[i, :, :n] = X[None] * inv_ell2[:, None, :]
            self._Xsq[i, :, :n] = np.einsum("nd,cd->cn", X**2, inv_ell2)
            self._Ub[i, :, :n] = Ub.T
            self._s2[i] = s2
            self._yscale[i] = ys
        # per-step constants: s_c² ū_c folded into one weight; the prior diagonal; scaled alpha
        self._W = self._s2[:, :, None] * self._Ub
        self._alpha_s = self._alpha * self._yscale[:, None]
        self._prior = np.einsum("bc,cd->bcd", self._s2, np.eye(c))
        self._y2 = (self._yscale**2)[:, None, None]
        self._eye = np.eye(c) * 1e-12
        self.fitted = True

    # ----------------------------------------------------------------- predict
    def predict(self, x: np.ndarray, params: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean ``(n_outputs, m + 1)`` and covariance factor ``L (n_outputs, m + 1, m + 1)``.

        Before any :meth:`fit` the prior: zero mean and no uncertainty (``L = 0``), i.e. the nominal
        model; call :meth:`prior` for the prior covariance instead.
        """
        c = self.m + 1
        if not self.fitted:
            return np.zeros((self.n_outputs, c)), np.zeros((self.n_outputs, c, c))
        f = (self._feat(x, params) - self.f_mean) / self.f_std
        # ‖(f − x_j)/ℓ‖² = f·f/ℓ² − 2 (x_j/ℓ²)·f + x_j·x_j/ℓ²  (the last term cached)
        sq = (self._inv_ell2 @ (f * f))[:, :, None] - 2.0 * (self._Xs @ f) + self._Xsq
        Bt = self._W * np.exp(-0.5 * sq)  # (nb, c, n): k_c(x_j, x) ū_jc
        mean = np.einsum("bcn,bn->bc", Bt, self._alpha_s)
        V = self._Linv @ Bt.transpose(0, 2, 1)  # (nb, n, c): L_K⁻¹ B, so B K⁻¹ Bᵀ = VᵀV (PSD)
        cov = (self._prior - V.transpose(0, 2, 1) @ V) * self._y2
        if c == 2:  # one input: a closed-form factor of the covariance, repaired to be PSD
            a, b, d = np.maximum(cov[:, 0, 0], 0.0), cov[:, 1, 0], np.maximum(cov[:, 1, 1], 0.0)
            b = np.clip(b, -np.sqrt(a * d), np.sqrt(a * d))
            l00 = np.sqrt(a)
            l10 = np.divide(b, l00, out=np.zeros_like(b), where=l00 > 0)
            L = np.zeros_like(cov)
            L[:, 0, 0], L[:, 1, 0], L[:, 1, 1] = l00, l10, np.sqrt(np.maximum(d - l10 * l10, 0.0))
            return mean, L
        try:
            L = np.linalg.cholesky(cov + self._eye)
        except np.linalg.LinAlgError:
            w, Q = np.linalg.eigh(0.5 * (cov + cov.transpose(0, 2, 1)))  # negative eigenvalues: rounding
            L = Q * np.sqrt(np.maximum(w, 0.0))[:, None, :]
        return mean, L

    def residual_batch(
        self, states: np.ndarray, params: np.ndarray | None, inputs: np.ndarray, chunk: int = 256
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`residual` at many points at once: ``states (N, n)``, ``params (N, p)`` or ``None``,
        ``inputs (N, m)`` → mean and standard deviation ``(N, n_outputs)`` each (same formulas as
        :meth:`predict`, vectorised over the points in chunks of ``chunk``; for calibration)."""
        X = np.asarray(states, dtype=float)
        U = np.asarray(inputs, dtype=float).reshape(len(X), self.m)
        N, nb = len(X), self.n_outputs
        if not self.fitted:
            return np.zeros((N, nb)), np.zeros((N, nb))
        F = np.array(
            [
                self._feat(x, None if params is None or not np.size(params[j]) else params[j])
                for j, x in enumerate(X)
            ]
        ).reshape(N, -1)
        Fs = (F - self.f_mean) / self.f_std
        Ub = np.hstack([np.ones((N, 1)), U])
        mu, sd = np.empty((N, nb)), np.empty((N, nb))
        for s in range(0, N, chunk):
            f, ub = Fs[s : s + chunk], Ub[s : s + chunk]  # (k, d), (k, c)
            # ‖(f − x_j)/ℓ‖² as in predict, laid out (nb, c, n, k) so the products are matmuls
            sq = (self._inv_ell2 @ (f * f).T)[:, :, None, :] - 2.0 * (self._Xs @ f.T) + self._Xsq[..., None]
            w = np.einsum("bcnk,kc->bnk", self._W[..., None] * np.exp(-0.5 * sq), ub)  # B ū: (nb, n, k)
            v = self._Linv @ w  # L_K⁻¹ B ū
            prior = (ub * ub) @ self._s2.T  # ūᵀ diag(s²) ū: (k, nb)
            var = (prior - np.einsum("bnk,bnk->kb", v, v)) * self._yscale**2
            mu[s : s + chunk] = np.einsum("bn,bnk->kb", self._alpha_s, w)
            sd[s : s + chunk] = np.sqrt(np.maximum(var, 0.0))
        return mu, sd

    def prior(self) -> np.ndarray:
        """Prior covariance of ``[φ0, φ]`` per output, ``(n_outputs, m + 1, m + 1)`` (after a fit)."""
        return np.einsum("bc,cd->bcd", self._s2 * (self._yscale**2)[:, None], np.eye(self.m + 1))

    def residual(
        self, x: np.ndarray, params: np.ndarray | None, u: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation of each output's residual at ``(x, u)``, ``(n_outputs,)`` each."""
        mean, L = self.predict(x, params)
        ub = np.concatenate([[1.0], np.asarray(u, dtype=float).reshape(-1)])
        return mean @ ub, np.linalg.norm(np.einsum("bcr,c->br", L, ub), axis=1)
