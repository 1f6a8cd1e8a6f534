"""Backup policies: what a shield applies while the state estimate is invalid (``on_invalid_state="fallback"``).

Each env declares one as its ``backup_policy`` attribute (found by :func:`shields.core.get_backup_policy`,
the way a shield finds ``safety_model``). A backup policy is a picklable callable
``(x, p, u_last, k) -> action``: ``(x, p)`` is the last *valid* state estimate and parameters the shield
read (``None`` before the first), ``u_last`` the action the shield applied at that state and ``k ≥ 1``
the control periods since ``x`` was read. It never sees the invalid data. Where it must know how far
the plant has moved since ``x`` (braking to rest), it predicts that open loop on its model: one period
under ``u_last``, then ``k − 1`` under its own actions, so the answer depends on ``(x, u_last, k)``
only.

Whether each backup keeps its env's safe set invariant, and under which assumptions, is stated by
the env that declares it (and in ``docs/envs/*.md``): proven for the ACC family (the braking and
stopping barriers are built around full braking), measured elsewhere.
"""

from __future__ import annotations

import numpy as np

from safe_envs.typing import ArrayLike, FloatArray

__all__ = ["BrakeToRest", "ConstantBackup", "CounterForce", "JerkBrakeToRest"]


class ConstantBackup:
    """The same action every period (e.g. the ACC's full brake, ``action_space.low``).

    Args:
        action: the action, env action units, shape ``(m,)``.
    """

    def __init__(self, action: ArrayLike) -> None:
        self.action = np.array(action, dtype=float).reshape(-1)

    def __call__(self, x: FloatArray, p: FloatArray | None, u_last: np.ndarray, k: int) -> np.ndarray:
        return self.action.copy()

    def __repr__(self) -> str:
        return f"ConstantBackup({self.action.tolist()})"


class BrakeToRest:
    """Brake to rest along each listed speed, the other inputs held (or zeroed).

    Speeds are the state components ``speed_index``; input ``accel_index[j]`` accelerates speed ``j`` at
    ``accel_per_unit[j]`` (m/s² per action unit; the model's input gain). From the last valid state
    the speed is predicted open loop under the backup's own decelerations (``v_k = v − Σ a_i dt``); each
    period's action is the deceleration that brings the predicted speed to 0 over one period, limited
    to ``max_units`` action units (so it never reverses). Inputs in ``hold`` keep ``u_last``'s entry
    (the tractor's steering), all others are 0.

    Args:
        speed_index, accel_index: state and input components, paired.
        accel_per_unit: acceleration per action unit of each listed input, m/s².
        max_units: the largest braking action magnitude, action units.
        dt: control period, s.
        m: number of inputs.
        hold: inputs kept at their last applied value.
    """

    def __init__(
        self,
        speed_index: tuple[int, ...],
        accel_index: tuple[int, ...],
        accel_per_unit: tuple[float, ...],
        max_units: tuple[float, ...],
        dt: float,
        m: int,
        hold: tuple[int, ...] = (),
    ) -> None:
        self.speed_index, self.accel_index = tuple(speed_index), tuple(accel_index)
        self.gain = np.array(accel_per_unit, dtype=float)
        self.max_units = np.array(max_units, dtype=float)
        self.dt, self.m, self.hold = float(dt), int(m), tuple(hold)

    def __call__(self, x: FloatArray, p: FloatArray | None, u_last: np.ndarray, k: int) -> np.ndarray:
        u = np.zeros(self.m)
        for i in self.hold:
            u[i] = u_last[i]
        if x is None:  # no valid state yet: full braking would reverse a car at rest; hold still
            return u
        v = np.asarray(x, dtype=float)[list(self.speed_index)].copy()
        amax = self.max_units * self.gain  # m/s²
        v = v + np.asarray(u_last, dtype=float)[list(self.accel_index)] * self.gain * self.dt
        a = np.clip(-v / self.dt, -amax, amax)
        for _ in range(k - 1):  # the open-loop prediction of the speed under this backup's own actions
            v = v + a * self.dt
            a = np.clip(-v / self.dt, -amax, amax)
        u[list(self.accel_index)] = a / self.gain
        return u

    def __repr__(self) -> str:
        return f"BrakeToRest(speeds={self.speed_index}, inputs={self.accel_index}, hold={self.hold})"


class JerkBrakeToRest:
    """Brake to rest when the input is the jerk (MSTTR: ``u = [J, ω1, ω2]``, ``v̇ = a``, ``ȧ = J``).

    From the last valid ``(v, a)`` the backup predicts its own open loop (exact for a held jerk:
    ``v += a dt + J dt²/2``, ``a += J dt``). Each period it steers ``a`` towards the deceleration
    ``a* = −min(0.99 a_max, ½ √(2 J_max v⁺))`` (from which the jerk-limited ramp back to ``a = 0`` ends before
    ``v = 0``) with ``J = (a* − a)/dt`` clipped to ``±J_max``, and never lets the predicted speed go
    below 0 within the period; the steering-rate inputs are 0, which holds the steering angles.

    Args:
        speed_index, accel_state_index: the state components ``v`` and ``a``.
        jerk_index: the jerk input; ``jerk_per_unit``: m/s³ per action unit; ``max_units``: its bound.
        accel_max: the acceleration bound ``|a| ≤ a_max`` of the model's box, m/s².
        dt: control period, s; m: number of inputs.
    """

    def __init__(
        self,
        speed_index: int,
        accel_state_index: int,
        jerk_index: int,
        jerk_per_unit: float,
        max_units: float,
        accel_max: float,
        dt: float,
        m: int,
    ) -> None:
        self.iv, self.ia, self.ij = int(speed_index), int(accel_state_index), int(jerk_index)
        self.gain, self.max_units, self.dt, self.m = float(jerk_per_unit), float(max_units), float(dt), int(m)
        self.accel_max = float(accel_max)

    def _jerk(self, v: float, a: float) -> float:
        dt, jmax = self.dt, self.max_units * self.gain
        target = -min(0.99 * self.accel_max, 0.5 * (2.0 * jmax * max(v, 0.0)) ** 0.5)
        j = min(max((target - a) / dt, -jmax), jmax)
        if v + a * dt + 0.5 * j * dt * dt < 0.0:  # would pass through rest within the period
            j = min(max(-2.0 * (v + a * dt) / (dt * dt), -jmax), jmax)
        return j

    def __call__(self, x: FloatArray, p: FloatArray | None, u_last: np.ndarray, k: int) -> np.ndarray:
        u = np.zeros(self.m)
        if x is None:
            return u
        v, a, dt = float(x[self.iv]), float(x[self.ia]), self.dt
        j = float(u_last[self.ij]) * self.gain  # the period after x ran under the applied jerk
        for _ in range(k):  # the periods already held since x, then this period's jerk
            v, a = v + a * dt + 0.5 * j * dt * dt, a + j * dt
            j = self._jerk(v, a)
        u[self.ij] = j / self.gain
        return u

    def __repr__(self) -> str:
        return f"JerkBrakeToRest(v=x[{self.iv}], a=x[{self.ia}], J=u[{self.ij}])"


class CounterForce:
    """The suspension's backup: the backup set's counter-force against the side the travel heads for.

    The side is that of the carrier ``c = x1 + τ ẋ1`` (``ẋ1 = x[1] − x[3]``, ``τ`` = ``carrier_time``):
    ``c > 0`` (extension) gets the backup input ``u_b = −u_max``, ``c < 0`` ``+u_max``
    (:mod:`safe_envs.suspension.travel`), blended linearly over ``|c| ≤ band`` so the force does not
    chatter at ``c = 0``. Under held full force the travel swings to the other side within tens of
    milliseconds, so the side is re-chosen every period from the state predicted open loop from the
    last valid one: the linear quarter car ``ẋ = A x + B F`` (``A``, ``B`` of the model, passed in),
    with this backup's own forces, the road held flat (nothing is known of it after the dropout).

    Args:
        A, B: the linear model in deflection coordinates (``(4, 4)``, ``(4, 1)``, force in N).
        max_units: the force bound in action units; action_scale: N per action unit.
        carrier_time: ``τ``, s; dt: control period, s; band: the blend width, m.
        horizon_steps: periods after which the backup turns passive (zero force): the backup set
            certifies the counter-force over its horizon ``T`` only; ``None``: never.
    """

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        max_units: float,
        action_scale: float,
        carrier_time: float,
        dt: float,
        band: float = 0.005,
        horizon_steps: int | None = None,
    ) -> None:
        self.max_units, self.scale, self.tau, self.band = (
            float(max_units),
            float(action_scale),
            float(carrier_time),
            float(band),
        )
        n, h = 8, float(dt) / 8
        Ah = np.asarray(A, dtype=float) * h  # one RK4 step of a linear system: the 4th-order Taylor map
        T = np.eye(4) + Ah + Ah @ Ah / 2 + Ah @ Ah @ Ah / 6 + Ah @ Ah @ Ah @ Ah / 24
        S = (np.eye(4) + Ah / 2 + Ah @ Ah / 6 + Ah @ Ah @ Ah / 24) @ (np.asarray(B, dtype=float) * h)
        M, N = np.eye(4), np.zeros((4, 1))
        for _ in range(n):
            M, N = T @ M, T @ N + S
        self.M, self.N = M, N[:, 0]
        self.horizon_steps = horizon_steps

    def _force(self, x: np.ndarray) -> float:
        c = float(x[0]) + self.tau * (float(x[1]) - float(x[3]))
        return -self.max_units * float(np.clip(c / self.band, -1.0, 1.0))

    def __call__(self, x: FloatArray, p: FloatArray | None, u_last: np.ndarray, k: int) -> np.ndarray:
        if x is None or (self.horizon_steps is not None and k > self.horizon_steps):
            return np.zeros(1)  # before any valid state, or past the backup set's horizon: passive
        z = np.asarray(x, dtype=float)[:4].copy()
        u = float(u_last[0])  # the period after x ran under the applied force
        for _ in range(k):  # then k − 1 periods under this backup's own forces
            z = self.M @ z + self.N * (u * self.scale)
            u = self._force(z)
        return np.array([u])

    def __repr__(self) -> str:
        return f"CounterForce(±{self.max_units}, tau={self.tau}, band={self.band})"
