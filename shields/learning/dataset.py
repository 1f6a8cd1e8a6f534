"""The residual data set and the predictor protocol every learned residual model follows.

The learned shields (T ch. 5–6) correct the nominal condition of each barrier's highest-order CBF
condition ``ψ_r = Σ_i c_i h⁽ⁱ⁾`` (``c_i`` the coefficients of ``∏ (s + k_j)``, ``c_r = 1``; T eq. 4.34,
4.40) by a residual that is affine in the input (only ``h⁽ʳ⁾`` depends on ``u``)::

    Δ(x, u) = ψ_r(x, u) − ψ̂_r(x, u) = φ0(x) + φ(x)ᵀ u = [φ0(x), φ(x)ᵀ] ū,    ū = [1; u]

A :class:`ResidualPredictor` returns, for every barrier at once, the posterior mean of the coefficient
vector ``[φ0, φ]`` and a factor ``L`` of its covariance (``σ(ū) = ‖Lᵀ ū‖``), which is all the cone of
:mod:`shields.learning.cone` needs. :class:`ResidualDataset` is what :meth:`ResidualPredictor.fit` reads:
logged states, inputs, parameters and residual targets, never the simulator's true model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["ResidualDataset", "ResidualPredictor"]


@dataclass(frozen=True)
class ResidualDataset:
    """Logged transitions with one residual target per output (barrier) and step.

    Attributes:
        states: state estimates ``x_j`` at the start of each step, shape ``(N, n)``.
        params: safety parameters ``p_j`` of the safety model at those steps, shape ``(N, n_p)``
            (``n_p = 0`` for a model without parameters).
        inputs: applied inputs ``u_j`` (held over the step), shape ``(N, m)``, in the safety model's
            input units (the env's action units).
        targets: residual targets ``z_j`` of each output, shape ``(N, n_outputs)``, in the units of the
            highest-order condition (e.g. m/s for a relative-degree-1 barrier in m).
        valid: which targets are usable, shape ``(N, n_outputs)`` (an episode's last steps have no
            successor for a finite difference).
        h: barrier values at ``x_j``, shape ``(N, n_outputs)`` (used by data selection rules).
        episode: episode index of each row, shape ``(N,)``.
        output_names: one name per output (the barrier names, in the safety model's order).
        dt: hold period of the inputs, s.
        meta: free-form annotations (e.g. the target method); not compared, not concatenated.
    """

    states: np.ndarray
    params: np.ndarray
    inputs: np.ndarray
    targets: np.ndarray
    valid: np.ndarray
    h: np.ndarray
    episode: np.ndarray
    output_names: tuple[str, ...]
    dt: float
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        n = self.states.shape[0]
        for name in ("params", "inputs", "targets", "valid", "h", "episode"):
            arr = getattr(self, name)
            if arr.shape[0] != n:
                raise ValueError(f"{name} must have {n} rows (one per state), got shape {arr.shape}")
        if self.targets.shape != self.valid.shape or self.targets.shape != self.h.shape:
            raise ValueError(
                f"targets, valid and h must have the same shape, got {self.targets.shape}, "
                f"{self.valid.shape}, {self.h.shape}"
            )
        if self.targets.shape[1] != len(self.output_names):
            raise ValueError(
                f"targets has {self.targets.shape[1]} outputs but output_names has "
                f"{len(self.output_names)}: {self.output_names!r}"
            )

    def __len__(self) -> int:
        return int(self.states.shape[0])

    @property
    def n_episodes(self) -> int:
        """Number of distinct episodes in the data set."""
        return int(np.unique(self.episode).size)

    def concatenate(self, other: ResidualDataset) -> ResidualDataset:
        """This data set followed by ``other`` (same outputs and ``dt``); episode ids of ``other``
        are shifted past this set's so they stay distinct."""
        if other.output_names != self.output_names:
            raise ValueError(f"output names differ: {self.output_names!r} vs {other.output_names!r}")
        shift = int(self.episode.max()) + 1 if len(self) else 0
        return ResidualDataset(
            np.concatenate([self.states, other.states]),
            np.concatenate([self.params, other.params]),
            np.concatenate([self.inputs, other.inputs]),
            np.concatenate([self.targets, other.targets]),
            np.concatenate([self.valid, other.valid]),
            np.concatenate([self.h, other.h]),
            np.concatenate([self.episode, other.episode + shift]),
            self.output_names,
            self.dt,
        )


@runtime_checkable
class ResidualPredictor(Protocol):
    """A model of the input-affine residual of every barrier's highest-order condition.

    ``predict(x, params)`` returns ``(mean, L)`` with ``mean`` of shape ``(n_barriers, m + 1)`` (the
    posterior mean of ``[φ0, φ]``, so the mean residual is ``mean @ ū``) and ``L`` of shape
    ``(n_barriers, m + 1, r)`` with ``σ_i(ū) = ‖L_iᵀ ū‖`` the posterior standard deviation of barrier
    ``i``'s residual at ``(x, u)``. ``fit(dataset)`` (re)fits the model between episodes. Predictions
    must be cheap (they run every control step) and must not modify the arrays they return after
    returning them (the shield may keep them for the step).
    """

    def predict(self, x: np.ndarray, params: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean ``(n_barriers, m + 1)`` and covariance factor ``(n_barriers, m + 1, r)``."""
        ...

    def fit(self, dataset: ResidualDataset) -> None:
        """Fit (hyperparameters and posterior) to ``dataset``."""
        ...
