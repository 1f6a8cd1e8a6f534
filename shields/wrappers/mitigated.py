"""The CBF shield with the field-test mitigations of :mod:`shields.mitigations` (Q §IV)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import gymnasium as gym
import numpy as np

from shields import info_keys as K
from shields.core import InvalidStateError
from shields.mitigations import (
    FLAT_KEYWORDS,
    Mitigation,
    Mitigations,
    checked_mitigations,
    from_flat_keywords,
)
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
        mitigations: the mitigation objects of :mod:`shields.mitigations`, at most one of each kind:
            :class:`~shields.mitigations.UncertaintyMargin` (a), :class:`~shields.mitigations.DisturbanceObserver`
            (b), :class:`~shields.mitigations.DelayCompensation` (c), :class:`~shields.mitigations.InnovationGate`
            (d) (their fields and checks are documented there); ``None``/empty: none.
        dt: control period, s; ``None`` reads ``env.unwrapped.dt``. Needed by (b)–(d).
        options: the shield options (:class:`~shields.options.ShieldOptions`), as for :class:`CBFShield`.
        **kwargs: the shield options as flat keywords (``solver``, ``weights``, ``margin``, …) and
            ``safety_model``, passed to :class:`CBFShield`; the former flat mitigation keywords
            (``uncertainty_margin``, ``beta``, ``dob_tau_s``, ``delay_s``, ``gate_meas_std``, …:
            :data:`~shields.mitigations.FLAT_KEYWORDS`) still work with a ``DeprecationWarning`` naming
            the object that replaces them; unknown keys raise ``TypeError``.

    Example:
        >>> import gymnasium as gym, numpy as np, safe_envs
        >>> from shields import MitigatedCBFShield
        >>> from shields.mitigations import DisturbanceObserver
        >>> env = MitigatedCBFShield(gym.make("safe_envs/QuadrotorVIO-v2"), [DisturbanceObserver()])
        >>> _, info = env.reset(seed=0)
        >>> _, _, _, _, info = env.step(info["nominal_action"])
        >>> info["shield_status"], info["shield_dhat"].shape
        ('optimal', (2,))
    """

    def __init__(
        self,
        env: gym.Env,
        mitigations: Iterable[Mitigation] | Mitigation | None = None,
        *,
        dt: float | None = None,
        **kwargs: Any,
    ) -> None:
        flat = {k: kwargs.pop(k) for k in list(kwargs) if k in FLAT_KEYWORDS}
        items = [*checked_mitigations(mitigations), *from_flat_keywords(flat, type(self).__name__)]
        recorded = {k: v for k, v in kwargs.items() if k != "safety_model"}
        gym.utils.RecordConstructorArgs.__init__(self, mitigations=list(items), dt=dt, **recorded)
        super().__init__(env, **kwargs)
        solver = self.core.options.solver
        self.mitigations = Mitigations(
            self.core,
            items,
            dt=dt if dt is not None else getattr(env.unwrapped, "dt", None),
            free_solver=solver if isinstance(solver, str) and solver != "auto" else "daqp",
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
