"""Matrix-variate GP on the dynamics residual and the barrier cones it induces (Dhiman et al. 2021).

The alternative of T ch. 5 to learning the barrier condition's residual directly: learn the model
error of the *dynamics*. With the nominal model ``ẋ = f̂(x) + ĝ(x) u`` the residual is, in the same
control-affine form,

    ẋ − f̂(x) − ĝ(x) u = F(x) ū,      F(x) = [Δf(x), Δg(x)] ∈ R^{n×(1+m)},  ū = [1; u],

and ``vec F`` gets the matrix-variate GP prior of Dhiman et al. 2021 ("Control barriers in Bayesian
learning of system dynamics", IEEE TAC), ``cov(F(x) ū, F(x') ū') = (ūᵀ B ū') A κ(x, x')`` with
``A`` (``n × n``, output correlation) and ``B`` (``(1+m) × (1+m)``, input correlation) positive
semi-definite and ``κ`` a squared-exponential kernel. With observations ``y_j = F(x_j) ū_j + ε_j``,
``ε_j ~ N(0, σ² I_n)``, the Gram matrix of all ``N n`` observations is the Kronecker product
``K_b ⊗ A + σ² I`` with ``(K_b)_ij = ū_iᵀ B ū_j κ(x_i, x_j)``; the eigen-decompositions of ``K_b``
and ``A`` give its inverse and determinant in ``O(N³ + n³)`` (:class:`MatrixVariateGP`).

**Induced cone.** For a barrier of relative degree ``r`` the HOCBF condition is
``ψ = L_f^r h + L_g L_f^{r−1} h u + K·ξ`` (T eq. 4.37–4.40). A dynamics residual ``d = F(x) ū`` changes
its ``u``-dependent term ``h⁽ʳ⁾ = ∇(L_f^{r−1} h)·ẋ`` by ``w(x)ᵀ F(x) ū``, ``w = ∇_x L_f^{r−1} h``, so
the model takes

    Δψ(x, u) ≈ w(x)ᵀ F(x) ū ~ N(w ᵀ M(x) ū, ūᵀ Σ_w(x) ū)

which is affine in ``ū`` in the mean and quadratic in the variance: the same cone
``‖β L_wᵀ ū‖ ≤ aᵀ ū`` as the affine dot-product GP (Castañeda et al. 2021). For ``r = 1`` this is
exact. For ``r > 1`` it is a linearisation through the engine's Lie derivatives: it neglects what
the residual does to the lower derivatives ``h⁽ʲ⁾ = L_f^j h``, ``j < r`` (their own error
``∇(L_f^{j−1} h)·d``) and the residual's own time derivative; it is exact when
``∇(L_f^{j} h)ᵀ d = 0`` for ``j < r − 1`` (e.g. a residual only in the acceleration of a chain of
integrators, such as an ACC gap barrier ``z − z_min`` with a mass or friction error).

**What the bound covers.** If the residual were a sample of this GP (the prior is right) and the
hyperparameters were the true ones, ``P(Δψ ≥ μ − β σ) ≥ Φ(β)`` at each (state, input) separately;
the bound does not cover a wrong prior (e.g. the non-affine force saturation of a plant), hyperparameters
fitted on the same data, the finite-difference error of the targets, the ``r > 1`` linearisation
above, or the union over time steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.optimize import minimize

from shields.learning.calibration import Calibration, fit_with_holdout
from shields.learning.dataset import ResidualDataset
from shields.safety_model import SafetyModel

__all__ = ["MVGPHyperparameters", "MVGPPredictor", "MatrixVariateGP", "dynamics_targets", "lie_gradients"]

_LOG2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class MVGPHyperparameters:
    """Hyperparameters of the matrix-variate GP.

    Attributes:
        lengthscales: SE lengthscales of ``κ``, one per feature, in the features' units.
        A: output covariance ``(n, n)`` (units of the residual squared, e.g. (m/s²)²).
        B: input covariance ``(1+m, 1+m)`` (per squared input unit), ``ū = [1; u]``.
        noise: observation noise variance ``σ²`` (residual units squared).
    """

    lengthscales: np.ndarray
    A: np.ndarray
    B: np.ndarray
    noise: float


def _tril(vec: np.ndarray, k: int) -> np.ndarray:
    """Lower-triangular ``k × k`` factor from ``k(k+1)/2`` entries, diagonal stored as logs."""
    L = np.zeros((k, k))
    L[np.tril_indices(k)] = vec
    d = np.arange(k)
    L[d, d] = np.exp(L[d, d])
    return L


def _untril(M: np.ndarray) -> np.ndarray:
    L = np.linalg.cholesky(M)
    d = np.arange(M.shape[0])
    L[d, d] = np.log(L[d, d])
    return L[np.tril_indices(M.shape[0])]


def _se(X1: np.ndarray, X2: np.ndarray, ell: np.ndarray) -> np.ndarray:
    """Unit-variance squared-exponential kernel matrix ``κ(X1, X2)``."""
    d = (X1[:, None, :] - X2[None, :, :]) / ell
    return np.exp(-0.5 * np.einsum("ijk,ijk->ij", d, d))


class MatrixVariateGP:
    """GP on ``vec[Δf, Δg]`` with covariance ``(ūᵀ B ū′) A κ(x, x′)`` (Dhiman et al. 2021).

    Args:
        state_dim: ``n``, the residual's dimension (that of ``ẋ``).
        input_dim: ``m``.
        features: indices of the state the kernel ``κ`` sees (default: all).
        max_points: the data set kept for prediction (a deterministic even-stride subsample above).
        fit_points: the subsample the marginal likelihood is maximised on.
        noise_floor: lower bound of ``σ²`` relative to the targets' variance.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> X = rng.uniform(-1, 1, (40, 2)); U = rng.uniform(-1, 1, (40, 1))
        >>> Y = np.c_[np.zeros(40), 0.5 * U[:, 0] + 0.1 * X[:, 1]]  # a gain and a drift error in ẋ_1
        >>> gp = MatrixVariateGP(2, 1).fit(X, U, Y)
        >>> M = gp.mean(np.array([0.0, 0.5]))  # [Δf, Δg] at x
        >>> bool(abs(M[1, 1] - 0.5) < 0.05 and abs(M[1, 0] - 0.05) < 0.05 and abs(M[0]).max() < 0.05)
        True
    """

    def __init__(
        self,
        state_dim: int,
        input_dim: int,
        *,
        features: Sequence[int] | None = None,
        max_points: int = 300,
        fit_points: int = 120,
        noise_floor: float = 1e-6,
    ) -> None:
        for name, v in (("state_dim", state_dim), ("input_dim", input_dim)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        for name, v in (("max_points", max_points), ("fit_points", fit_points)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 2:
                raise ValueError(f"{name} must be an int >= 2, got {v!r}")
        if not (noise_floor > 0):
            raise ValueError(f"noise_floor must be > 0, got {noise_floor!r}")
        self.n, self.m = state_dim, input_dim
        feats = tuple(range(state_dim)) if features is None else tuple(int(i) for i in features)
        if not feats or any(not 0 <= i < state_dim for i in feats):
            raise ValueError(f"features must be indices in [0, {state_dim}), got {features!r}")
        self.features = feats
        self.max_points, self.fit_points, self.noise_floor = max_points, fit_points, float(noise_floor)
        self.hyperparameters: MVGPHyperparameters | None = None

    # ------------------------------------------------------------------ data and likelihood
    def _check_data(self, X, U, Y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        X, U, Y = (np.asarray(a, dtype=float) for a in (X, U, Y))
        U = U.reshape(len(U), -1)
        if X.ndim != 2 or X.shape[1] != self.n or U.shape != (len(X), self.m) or Y.shape != X.shape:
            raise ValueError(
                f"X, U, Y must have shapes (N, {self.n}), (N, {self.m}), (N, {self.n}); got "
                f"{X.shape}, {U.shape}, {Y.shape}"
            )
        if len(X) < 2 or not (np.isfinite(X).all() and np.isfinite(U).all() and np.isfinite(Y).all()):
            raise ValueError(f"X, U, Y must hold >= 2 finite rows, got {len(X)} rows")
        return X, U, Y

    def _unpack(self, theta: np.ndarray) -> MVGPHyperparameters:
        d, n, k = len(self.features), self.n, self.m + 1
        i = 0
        ell = np.exp(theta[i : i + d]) * self._scale
        i += d
        La = _tril(theta[i : i + n * (n + 1) // 2], n)
        i += n * (n + 1) // 2
        Lb = _tril(theta[i : i + k * (k + 1) // 2], k)
        i += k * (k + 1) // 2
        noise = float(np.exp(theta[i])) + self.noise_floor * self._yvar
        return MVGPHyperparameters(ell, La @ La.T, Lb @ Lb.T, noise)

    @staticmethod
    def _gram(hp: MVGPHyperparameters, Z: np.ndarray, Ub: np.ndarray) -> np.ndarray:
        return (Ub @ hp.B @ Ub.T) * _se(Z, Z, hp.lengthscales)

    def _nll(self, hp: MVGPHyperparameters, Z: np.ndarray, Ub: np.ndarray, Y: np.ndarray) -> float:
        lam, Q = np.linalg.eigh(self._gram(hp, Z, Ub))
        dA, P = np.linalg.eigh(hp.A)
        S = np.maximum(lam, 0.0)[:, None] * np.maximum(dA, 0.0)[None, :] + hp.noise
        Yt = Q.T @ Y @ P
        return 0.5 * float(np.sum(Yt * Yt / S) + np.sum(np.log(S)) + S.size * _LOG2PI)

    def fit(self, X, U, Y, *, optimize: bool = True, maxiter: int = 200) -> MatrixVariateGP:
        """Fit to states ``X (N, n)``, inputs ``U (N, m)`` and residual targets ``Y (N, n)``.

        ``optimize=True`` maximises the marginal likelihood (L-BFGS-B, scipy) over log-lengthscales,
        the Cholesky factors of ``A`` and ``B`` and ``log σ²`` on ``fit_points`` points, starting from
        the last hyperparameters (or a data-scaled guess); ``A`` and ``B`` share a scale, fixed by a
        penalty that is zero wherever ``tr A = tr B`` (it does not change the likelihood's optimum).
        Then the factors for prediction are cached on ``max_points`` points.
        """
        X, U, Y = self._check_data(X, U, Y)
        Z = X[:, self.features]
        self._scale = np.maximum(Z.std(axis=0), 1e-6)
        self._yvar = max(float(Y.var(axis=0).max()), 1e-12)
        Ub = np.c_[np.ones(len(U)), U]
        if self.hyperparameters is None or not optimize:
            hp0 = self.hyperparameters or MVGPHyperparameters(
                self._scale.copy(),
                np.diag(Y.var(axis=0) + 1e-3 * self._yvar),
                np.diag(1.0 / np.maximum((Ub**2).mean(axis=0), 1e-6)),
                0.01 * self._yvar,
            )
        else:
            hp0 = self.hyperparameters
        if optimize:
            sel = _stride(len(Z), self.fit_points)
            Zf, Uf, Yf = Z[sel], Ub[sel], Y[sel]
            theta0 = np.concatenate(
                [
                    np.log(hp0.lengthscales / self._scale),
                    _untril(hp0.A + 1e-12 * np.eye(self.n)),
                    _untril(hp0.B + 1e-12 * np.eye(self.m + 1)),
                    [np.log(max(hp0.noise - self.noise_floor * self._yvar, 1e-12 * self._yvar))],
                ]
            )

            def loss(theta: np.ndarray) -> float:
                hp = self._unpack(np.clip(theta, -30.0, 30.0))
                gauge = np.log(np.trace(hp.A)) - np.log(np.trace(hp.B))
                return self._nll(hp, Zf, Uf, Yf) + 1e-2 * gauge**2

            res = minimize(loss, theta0, method="L-BFGS-B", options={"maxiter": maxiter})
            hp0 = self._unpack(np.clip(res.x, -30.0, 30.0))
        self.hyperparameters = hp0
        keep = _stride(len(Z), self.max_points)
        self._cache(Z[keep], Ub[keep], Y[keep])
        return self

    def _cache(self, Z: np.ndarray, Ub: np.ndarray, Y: np.ndarray) -> None:
        hp = self.hyperparameters
        assert hp is not None
        lam, Q = np.linalg.eigh(self._gram(hp, Z, Ub))
        dA, P = np.linalg.eigh(hp.A)
        S = np.maximum(lam, 0.0)[:, None] * np.maximum(dA, 0.0)[None, :] + hp.noise  # (N, n)
        self._Z, self._Ub, self._Q, self._S = Z, Ub, Q, S
        self._AP = hp.A @ P  # (n, n)
        alpha = Q @ ((Q.T @ Y @ P) / S) @ P.T  # (K_b ⊗ A + σ²I)⁻¹ y, as an (N, n) matrix
        self._alphaT = alpha.T
        self._UB = Ub @ hp.B  # (N, 1+m)
        self._nll_value = self._nll(hp, Z, Ub, Y)

    @property
    def n_points(self) -> int:
        """Number of data points the cached posterior conditions on."""
        return len(self._Z) if self.hyperparameters is not None and hasattr(self, "_Z") else 0

    def log_marginal_likelihood(self) -> float:
        """``log p(Y | X, U)`` of the cached data under the current hyperparameters."""
        self._require_fit()
        return -self._nll_value

    def _require_fit(self) -> MVGPHyperparameters:
        if self.hyperparameters is None or not hasattr(self, "_Z"):
            raise RuntimeError("MatrixVariateGP: call fit() before predicting")
        return self.hyperparameters

    # ------------------------------------------------------------------ prediction
    def _kstar(self, x: np.ndarray) -> np.ndarray:
        hp = self._require_fit()
        z = np.asarray(x, dtype=float).reshape(-1)
        if z.shape != (self.n,):
            raise ValueError(f"x must have shape ({self.n},), got {np.shape(x)}")
        return _se(z[None, self.features], self._Z, hp.lengthscales)[0]

    def mean(self, x: np.ndarray) -> np.ndarray:
        """Posterior mean ``M(x) = E[F(x)] = [Δf(x), Δg(x)]``, shape ``(n, 1+m)``."""
        hp = self._require_fit()
        return hp.A @ (self._alphaT * self._kstar(x)) @ self._UB

    def projected(self, x: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior of ``wᵀ F(x) ū`` for each row ``w`` of ``W (k, n)``, as a function of ``ū``.

        Returns ``(mu, Sigma)``: ``mu (k, 1+m)`` with ``E[wᵀ F ū] = mu ū`` and ``Sigma (k, 1+m, 1+m)``
        with ``Var[wᵀ F ū] = ūᵀ Sigma ū`` (exact for the posterior of this GP, symmetric PSD).
        """
        hp = self._require_fit()
        W = np.atleast_2d(np.asarray(W, dtype=float))
        if W.shape[1] != self.n:
            raise ValueError(f"W must have shape (k, {self.n}), got {W.shape}")
        ks = self._kstar(x)
        mu = W @ hp.A @ (self._alphaT * ks) @ self._UB
        G = (self._UB * ks[:, None]).T @ self._Q  # C Q, C = B Ūᵀ diag(κ*)
        wAP = W @ self._AP  # (k, n)
        r = (wAP**2) @ (1.0 / self._S).T  # (k, N): Σ_a (wᵀAP)_a² / S_ia
        prior = np.einsum("ka,ab,kb->k", W, hp.A, W)[:, None, None] * hp.B[None]  # κ(x, x) = 1
        Sigma = prior - np.einsum("in,kn,jn->kij", G, r, G)
        Sigma = 0.5 * (Sigma + np.swapaxes(Sigma, 1, 2))
        return mu, Sigma

    def covariance(self, x: np.ndarray) -> np.ndarray:
        """Full posterior covariance of ``vec F(x)`` (column-major, size ``n(1+m)``), dense (tests)."""
        hp = self._require_fit()
        ks = self._kstar(x)
        C = (self._UB * ks[:, None]).T
        G, H = C @ self._Q, self._AP
        GH = np.kron(G, H)  # ((1+m) n, N n), index (column k, output a) × (point i, eigen a')
        return np.kron(hp.B, hp.A) - (GH / self._S.reshape(-1)) @ GH.T


def _stride(N: int, k: int) -> np.ndarray:
    """Deterministic even-stride subsample of ``min(N, k)`` indices of ``range(N)``."""
    if N <= k:
        return np.arange(N)
    return np.unique(np.linspace(0, N - 1, k).round().astype(int))


def dynamics_targets(
    safety_model: SafetyModel,
    X: np.ndarray,
    U: np.ndarray,
    X_next: np.ndarray,
    P: np.ndarray | None,
    dt: float,
) -> np.ndarray:
    """Residual targets ``(x_{k+1} − x_k)/dt − f̂(x_k) − ĝ(x_k) u_k`` of logged transitions, ``(N, n)``.

    ``X, X_next (N, n)`` consecutive logged states (the recorded trajectory, never the simulator's
    model), ``U (N, m)`` the applied inputs held over ``dt`` (s), ``P (N, p)`` the model parameters.
    The forward difference is the mean of ``ẋ`` over the period, so the learned residual also carries
    the sampled-data error of holding ``u`` (to first order in ``dt``).
    """
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    X, U, X_next = (np.asarray(a, dtype=float) for a in (X, U, X_next))
    U = U.reshape(len(X), -1)
    out = (X_next - X) / dt
    for k in range(len(X)):
        f, g = safety_model.dynamics(X[k], None if P is None else P[k])
        out[k] -= f + g @ U[k]
    return out


def lie_gradients(safety_model: SafetyModel) -> ca.Function:
    """CasADi function ``(x, p) ↦ W (n_barriers × n)``, row ``i`` = ``∇_x L_f^{r_i − 1} h_i`` (nominal).

    The direction through which a dynamics residual enters barrier ``i``'s condition (see the module
    docstring). Needs the symbolic expressions, so not available on an unpickled model.
    """
    symbolic = safety_model.lie_expressions()
    if symbolic is None:
        raise ValueError(
            f"safety model {safety_model.name!r} carries no symbolic expressions (unpickled?); "
            "build the matrix-variate GP's predictor from the original model"
        )
    x, p, lie = symbolic
    rows = [ca.jacobian(lie_i[r - 1], x) for lie_i, r in zip(lie, safety_model.relative_degrees, strict=True)]
    return ca.Function(f"{safety_model.name}_lie_grad", [x, p], [ca.densify(ca.vertcat(*rows))])


class MVGPPredictor:
    """The matrix-variate GP as a :class:`~shields.learning.ResidualPredictor` of a safety model's rows.

    ``predict(x, p)`` gives, for every barrier ``i``, the posterior of ``w_iᵀ F(x) ū`` with
    ``w_i = ∇_x L_f^{r_i−1} h_i`` (:func:`lie_gradients`; exact for relative degree 1, the linearisation
    of the module docstring for ``r_i > 1``): mean ``(n_barriers, m+1)`` and factors
    ``(n_barriers, m+1, m+1)``. ``fit(dataset)`` rebuilds the *dynamics* residual targets from the
    dataset's consecutive rows of one episode (``(x_{j+1} − x_j)/dt − f̂ − ĝ u_j``; it assumes the rows
    of an episode are its successive steps, as a recorder writes them) and fits the GP on them.

    Args:
        safety_model: the nominal model (with its symbolic expressions: not an unpickled copy).
        features, max_points, fit_points: as :class:`MatrixVariateGP`.
    """

    def __init__(
        self,
        safety_model: SafetyModel,
        *,
        features: Sequence[int] | None = None,
        max_points: int = 300,
        fit_points: int = 120,
    ) -> None:
        if not isinstance(safety_model, SafetyModel):
            raise TypeError(f"safety_model must be a SafetyModel, got {type(safety_model).__name__}")
        self.safety_model = safety_model
        self._grad = lie_gradients(safety_model)
        self.gp = MatrixVariateGP(
            safety_model.state_dim,
            safety_model.input_dim,
            features=features,
            max_points=max_points,
            fit_points=fit_points,
        )
        self.fitted = False
        #: held-out calibration of the last fit with ``holdout`` (None otherwise)
        self.calibration: Calibration | None = None

    def fit_transitions(self, X, U, X_next, P, dt: float) -> None:
        """Fit on logged transitions directly (see :func:`dynamics_targets`)."""
        Y = dynamics_targets(self.safety_model, X, U, X_next, P, dt)
        self.gp.fit(X, U, Y)
        self.fitted = True

    def fit(
        self, dataset: ResidualDataset, *, holdout: float | None = None, seed: int = 0, delta: float = 0.01
    ) -> None:
        """Fit on the successive rows of each episode of ``dataset`` (see the class docstring).

        ``holdout``, ``seed``, ``delta``: as :meth:`AffineGP.fit <shields.learning.AffineGP.fit>` (the
        coverage is that of the barrier-condition residual targets of ``dataset``, the quantity the
        cone bounds; whole episodes or blocks are held out, so the fitted transitions stay successive).
        """
        self.calibration = fit_with_holdout(self, self._fit, dataset, holdout, seed, delta)

    def _fit(self, dataset: ResidualDataset) -> None:
        ep = dataset.episode
        nxt = np.flatnonzero((ep[:-1] == ep[1:]) & dataset.valid[:-1].any(axis=1))
        if nxt.size < 2:
            raise ValueError(f"dataset has {nxt.size} consecutive transitions; the GP needs >= 2")
        P = dataset.params[nxt] if self.safety_model.param_dim else None
        self.fit_transitions(dataset.states[nxt], dataset.inputs[nxt], dataset.states[nxt + 1], P, dataset.dt)

    def predict(self, x: np.ndarray, params: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Mean ``(n_barriers, m+1)`` and covariance factors ``(n_barriers, m+1, m+1)`` at ``(x, p)``."""
        sm = self.safety_model
        k = sm.input_dim + 1
        if not self.fitted:
            return np.zeros((sm.n_barriers, k)), np.zeros((sm.n_barriers, k, k))
        p = np.zeros(sm.param_dim) if params is None else np.asarray(params, dtype=float).reshape(-1)
        W = np.asarray(self._grad(np.asarray(x, dtype=float), p[: sm.param_dim])).reshape(sm.n_barriers, -1)
        mu, Sigma = self.gp.projected(x, W)
        lam, Q = np.linalg.eigh(Sigma)
        return mu, Q * np.sqrt(np.maximum(lam, 0.0))[:, None, :]
