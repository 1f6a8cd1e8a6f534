"""The CBF shield with the field-test mitigations of :mod:`shields.mitigations` (Q §IV)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from shields import info_keys as K
from shields.core import InvalidStateError
from shields.mitigations import Mitigations
from shields.typing import ArrayLike
from shields.wrappers.single import CBFShield

__all__ = ["MitigatedCBFShield"]


class MitigatedCBFShield(CBFShield):
    """CBF shield with estimate-uncertainty margin, disturbance observer, delay compensation and
    innovation gating (:mod:`shields.mitigations`: assumptions and guarantees). All options off gives
    exactly :class:`~shields.wrappers.CBFShield` (plus diagnostics).

    The options act through the shield core's row hook: :class:`~shields.mitigations.Mitigations`
    chooses the state the rows are built at, shifts and tightens them, then :meth:`adjust_constraints`
    (the subclass hook of :class:`CBFShield`) runs as usual. ``shield_solve_time_s`` covers the rows,
    the margins and the QP (not the delay prediction). An invalid state estimate (``on_invalid_state``)
    is never fed to the gate, the observer or the delay buffer; with ``"fallback"`` such a step carries
    the core ``shield_*`` keys only (status ``invalid_input``), not the mitigation diagnostics.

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
        **kwargs: passed to :class:`CBFShield` (solver, weights, margin, …); unknown keys raise.

    Example:
        >>> import gymnasium as gym, numpy as np, safe_envs
        >>> from shields import MitigatedCBFShield
        >>> env = MitigatedCBFShield(gym.make("safe_envs/QuadrotorVIO-v1"), disturbance_observer=True)
        >>> _, info = env.reset(seed=0)
        >>> _, _, _, _, info = env.step(info["nominal_action"])
        >>> info["shield_status"], info["shield_dhat"].shape
        ('optimal', (2,))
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
        options = {
            "uncertainty_margin": uncertainty_margin,
            "beta": beta,
            "cov": cov,
            "cov_key": cov_key,
            "error_bound": error_bound,
            "disturbance_observer": disturbance_observer,
            "dob_tau_s": dob_tau_s,
            "dob_bound": dob_bound,
            "delay_s": delay_s,
            "innovation_gate": innovation_gate,
            "gate_meas_std": gate_meas_std,
            "gate_process_std": gate_process_std,
            "gate_threshold": gate_threshold,
            "gate_blend_tau_s": gate_blend_tau_s,
        }
        recorded = {k: v for k, v in kwargs.items() if k != "safety_model"}
        gym.utils.RecordConstructorArgs.__init__(self, **options, dt=dt, **recorded)
        super().__init__(env, **kwargs)
        self.mitigations = Mitigations(
            self.core,
            **options,
            dt=dt if dt is not None else getattr(env.unwrapped, "dt", None),
            free_solver=kwargs.get("solver", "daqp"),
        )
        self.core.adjust_rows = self._mitigated_rows
        self._request = np.zeros(self.core.safety_model.input_dim)

    def _mitigated_rows(
        self, A: np.ndarray, b: np.ndarray, x: np.ndarray, p: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        cov = self.mitigations.covariance(self.last_info) if self.mitigations.uncertainty_margin else None
        return self.mitigations.adjust_rows(A, b, x, p, self._request, cov, self.adjust_constraints)

    def predict(self, x: np.ndarray, p: np.ndarray | None, inputs: list[np.ndarray]) -> np.ndarray:
        """Integrate the nominal model from ``x`` over ``inputs`` (one per control period, RK4)."""
        return self.mitigations.predict(x, p, inputs)

    def uncertainty_margins(self, x: np.ndarray, p: np.ndarray | None, u: np.ndarray) -> np.ndarray:
        """Margin (a) for every row at ``(x, u)`` with the covariance of the last info."""
        return self.mitigations.uncertainty_margins(x, p, u, self.mitigations.covariance(self.last_info))

    def filter_action(self, action: ArrayLike) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter ``action`` at the mitigated state; ``(u_safe, shield info with diagnostics)``."""
        u_req = self.core.validate_action(action)
        try:
            x_est, p = self.current_state()
        except InvalidStateError as exc:  # no mitigation state is updated from invalid data
            return self.core.on_invalid(u_req, self._info, exc)
        x = self.mitigations.shield_state(x_est, p)
        self._request = u_req
        u, info = self.core.filter_action(u_req, x, p, self._info)
        if info[K.SHIELD_STATUS] == "invalid_input":  # rows that cannot be solved: as for an invalid state
            return u, info
        info |= self.mitigations.diagnostics(u_req, x)
        return u, info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        state = self._valid_state(info)
        self.mitigations.reset(None if state is None else np.asarray(state[0], dtype=float))
        return obs, info

    def step(self, action: ArrayLike):
        obs, reward, terminated, truncated, info = super().step(action)
        state = self._valid_state(info)
        if state is not None:  # an invalid estimate must not enter the gate, observer or delay buffer
            self.mitigations.observe(state[0], state[1], np.asarray(info[K.SHIELD_APPLIED], float))
        return obs, reward, terminated, truncated, info

    def _valid_state(self, info: dict) -> tuple[np.ndarray, Any] | None:
        try:
            return self.core.read_state(info)
        except InvalidStateError:
            return None
