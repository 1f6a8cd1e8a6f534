"""Tractor-trailer kinematics, written once: the plant, the shield's model and the MPC all use it.

One definition of the vector field :func:`ttr_rhs` serves three users, each with its own math library:

* the plant :func:`plant_step` (numpy, RK4 with sub-steps, :func:`safe_envs.core.rk4`);
* the shield's control-affine model (:mod:`shields.symbolic`, differentiated by :mod:`shields`;
  :mod:`safe_envs.tractor_trailer.safety_model`);
* the LTV-MPC's linearisation (CasADi Jacobians; :mod:`safe_envs.tractor_trailer.mpc`).

Steering modes (T eq. 4.41, T §4.6.1, bounds T Table 4.1 and eq. 4.51–4.52):

* ``"multi"`` (MSTTR, T eq. 4.41): ``x = [x1, y1, v, a, θ, ψ, δ1, δ2]``, ``u = [J, ω1, ω2]``;
* ``"single"`` (SSTTR, the default single-steering model; T §4.6.1 obtains it "by substituting
  ``δ2 = 0`` in (4.41)", plots its inputs as the tractor acceleration and the tractor steering angle
  (T Fig. 4.3) and weights five states): ``x = [x1, y1, v, θ, ψ]``, inputs the acceleration ``a`` and
  the steering angle ``δ1`` (``|δ1| ≤ 0.784 rad``). ``δ1`` enters T eq. 4.41 only through
  ``tan δ1``, so the model is written in the exact input coordinate ``u = [a, τ]`` with
  ``τ = tan δ1`` (``|τ| ≤ tan 0.784``): ``ẋ = f(x) + g(x) u`` holds *exactly* (no small-angle
  approximation), and ``δ1 = atan τ`` is a bijection of ``[−0.784, 0.784]`` onto ``[−tan 0.784,
  tan 0.784]``, so the box ``|δ1| ≤ 0.784`` is the box ``|τ| ≤ tan 0.784``. The tractor's position
  barrier has relative degree 2 in *both* inputs (T §4.6.1: "relative degree two with respect to
  SSTTR"). T Table 4.1's ``|ω1| ≤ 1.5 rad/s`` is a rate limit on ``δ1`` between control periods,
  ``|δ1,k − δ1,k−1| ≤ 1.5 Ts`` (:func:`rate_limit`, applied by the env's plant; the LTV-MPC keeps its
  plan inside it, :mod:`safe_envs.tractor_trailer.mpc`). The shield's model does not see this limit
  (the ECBF of T §4.6.1 treats ``δ1`` as free within its box);
* ``"single_rate"`` (an earlier reading of SSTTR, kept as a named variant): ``x = [x1, y1, v, θ, ψ,
  δ1]``, ``u = [a, ω1]`` — the steering angle is a state, the position barrier then sees only ``a``
  at its relative degree 2 (it can only brake; docs/envs/tractor_trailer.md).

Plant integration (:func:`plant_step`): classical RK4 over ``SUBSTEPS = 4`` sub-steps of 0.05 s per
control period ``TS = 0.2 s`` (zero-order hold on the input). Why sub-steps: the fastest modes are the
yaw rate ``v tan δ1 / l1`` (≤ 0.4 v rad/s) and the hitch-angle dynamics (time constant ``l2 / v``); at
the 20 m/s speed bound a single RK4 step of 0.2 s would have ``ω·h ≈ 1.6`` (inaccurate), with 0.05 s
it is ``≤ 0.4``; at the 2.5–4 m/s of the scenarios the per-period state error against a 64-sub-step
solution is below 1e-7 (tested). The steering angles hit mechanical stops at ``±0.784 rad``
(T Table 4.1; clipped after every sub-step, ``steering_stops=True``); no other state is clipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from safe_envs.core import rk4

__all__ = [
    "L1",
    "L2",
    "STEERING_MODES",
    "STEERING_RATE_MAX",
    "STEERING_STOP",
    "SUBSTEPS",
    "TS",
    "TTRSpec",
    "plant_step",
    "rate_limit",
    "rate_limit_batch",
    "steering_angle",
    "trailer_point",
    "ttr_rhs",
    "ttr_spec",
]

L1 = 2.5  # tractor wheelbase, m (T §4.6)
L2 = 5.5  # trailer wheelbase (hitch to trailer axle), m (T §4.6)
STEERING_STOP = 0.784  # |ψ|, |δ1|, |δ2| bound, rad (T Table 4.1)
TS = 0.2  # control period, s (T §4.6)
SUBSTEPS = 4  # RK4 sub-steps per control period (module docstring)
STEERING_RATE_MAX = 1.5  # |ω1|, the SSTTR steering-rate bound, rad/s (T Table 4.1)
STEERING_MODES = ("multi", "single", "single_rate")

NUMPY_MATH = SimpleNamespace(cos=np.cos, sin=np.sin, tan=np.tan)
"""``cos, sin, tan`` for numeric evaluation of :func:`ttr_rhs` (the default)."""
CASADI_MATH = SimpleNamespace(cos=ca.cos, sin=ca.sin, tan=ca.tan)
"""``cos, sin, tan`` for CasADi ``SX`` evaluation of :func:`ttr_rhs` (the MPC linearisation)."""


@dataclass(frozen=True)
class TTRSpec:
    """Dimensions, names and T Table 4.1 bounds of one steering mode (SI units, rad).

    Attributes:
        steering: one of :data:`STEERING_MODES`.
        state_names, input_names: component labels.
        x_max: state bounds ``|x_i| ≤ x_max[i]`` (``inf`` = unbounded), T Table 4.1 and eq. 4.51.
        u_max: input bounds ``|u_i| ≤ u_max[i]``, T Table 4.1 and eq. 4.52.
    """

    steering: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    x_max: tuple[float, ...]
    u_max: tuple[float, ...]

    @property
    def n(self) -> int:
        """State dimension."""
        return len(self.state_names)

    @property
    def m(self) -> int:
        """Input dimension."""
        return len(self.input_names)

    @property
    def idx(self) -> dict[str, int]:
        """Index of each named state component."""
        return {name: i for i, name in enumerate(self.state_names)}


_INF = math.inf
_SPECS = {
    "multi": TTRSpec(
        "multi",
        ("x1", "y1", "v", "a", "theta", "psi", "delta1", "delta2"),
        ("J", "omega1", "omega2"),
        (_INF, _INF, 20.0, 1.0, _INF, STEERING_STOP, STEERING_STOP, STEERING_STOP),
        (2.5, 1.5, 0.5),
    ),
    "single": TTRSpec(
        "single",
        ("x1", "y1", "v", "theta", "psi"),
        ("a", "tan_delta1"),
        (_INF, _INF, 20.0, _INF, STEERING_STOP),
        (1.0, math.tan(STEERING_STOP)),
    ),
    "single_rate": TTRSpec(
        "single_rate",
        ("x1", "y1", "v", "theta", "psi", "delta1"),
        ("a", "omega1"),
        (_INF, _INF, 20.0, _INF, STEERING_STOP, STEERING_STOP),
        (1.0, STEERING_RATE_MAX),
    ),
}


def ttr_spec(steering: str) -> TTRSpec:
    """The :class:`TTRSpec` of ``steering`` (one of :data:`STEERING_MODES`)."""
    if steering not in _SPECS:
        raise ValueError(f"steering must be one of {STEERING_MODES}, got {steering!r}")
    return _SPECS[steering]


def ttr_rhs(x: Any, u: Any, steering: str, lib: Any = NUMPY_MATH) -> list[Any]:
    """``ẋ = F(x, u)`` of T eq. 4.41 (multi) or its ``δ2 ≡ 0`` reductions (single), as a list.

    Args:
        x: state (numbers or symbols), components as in :func:`ttr_spec`.
        u: input, same.
        steering: one of :data:`STEERING_MODES`.
        lib: supplies ``cos, sin, tan`` (:data:`NUMPY_MATH` by default; :data:`CASADI_MATH` or
            :mod:`shields.symbolic` for symbolic use).

    The model is control-affine: ``u`` enters only ``ȧ = J, δ̇1 = ω1, δ̇2 = ω2`` (multi),
    ``v̇ = a`` and, linearly through ``u[1] = tan δ1``, ``θ̇, ψ̇`` (single), or ``v̇ = a,
    δ̇1 = ω1`` (single_rate).
    """
    cos, sin, tan = lib.cos, lib.sin, lib.tan
    if steering == "multi":
        _, _, v, a, th, psi, d1, d2 = (x[i] for i in range(8))
        w_tr = v * tan(d1) / L1
        return [
            v * cos(th),
            v * sin(th),
            a,
            u[0],
            w_tr,
            w_tr - v * (tan(d2) * cos(psi) + sin(psi)) / L2,
            u[1],
            u[2],
        ]
    if steering == "single":
        _, _, v, th, psi = (x[i] for i in range(5))
        w_tr = v * u[1] / L1  # u[1] = tan δ1
        return [v * cos(th), v * sin(th), u[0], w_tr, w_tr - v * sin(psi) / L2]
    if steering == "single_rate":
        _, _, v, th, psi, d1 = (x[i] for i in range(6))
        w_tr = v * tan(d1) / L1
        return [v * cos(th), v * sin(th), u[0], w_tr, w_tr - v * sin(psi) / L2, u[1]]
    raise ValueError(f"steering must be one of {STEERING_MODES}, got {steering!r}")


def trailer_point(x: Any, steering: str, lib: Any = NUMPY_MATH) -> tuple[Any, Any]:
    """Trailer reference point ``p2 = p1 − l2 [cos(θ−ψ), sin(θ−ψ)]`` (m; T eq. 4.42)."""
    i = ttr_spec(steering).idx
    phi = x[i["theta"]] - x[i["psi"]]
    return x[0] - L2 * lib.cos(phi), x[1] - L2 * lib.sin(phi)


def plant_step(
    x: np.ndarray,
    u: np.ndarray,
    steering: str,
    dt: float = TS,
    substeps: int = SUBSTEPS,
    steering_stops: bool = True,
) -> np.ndarray:
    """The plant over one period: ``x(t + dt)`` under ``ẋ = F(x, u)`` (T eq. 4.41), ``u`` held.

    Args:
        x: state at ``t`` (SI units, rad), shape ``(n,)``, or ``(n, B)`` for ``B`` plants at once
            (one column each; elementwise, the same operations).
        u: input in physical units, shape ``(m,)`` (or ``(m, B)``), held constant over ``dt``.
        steering: one of :data:`STEERING_MODES`.
        dt: period, s.
        substeps: RK4 sub-steps (:func:`safe_envs.core.rk4`).
        steering_stops: clip ``δ1, δ2`` to ``±STEERING_STOP`` after every sub-step (mechanical stops).

    Returns:
        The state at ``t + dt`` (a new array).
    """
    spec = ttr_spec(steering)
    steer_idx = [spec.idx[k] for k in ("delta1", "delta2") if k in spec.idx]

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        return np.array(ttr_rhs(y, u, steering))

    def stops(y: np.ndarray) -> np.ndarray:
        y[steer_idx] = np.clip(y[steer_idx], -STEERING_STOP, STEERING_STOP)
        return y

    x = np.asarray(x, dtype=float)
    return rk4(rhs, x, dt, substeps, after_substep=stops if steering_stops else None)


def steering_angle(u: np.ndarray) -> float:
    """The tractor steering angle ``δ1 = atan u[1]`` (rad) commanded by a ``"single"`` input ``u = [a, tan δ1]``."""
    return math.atan(float(u[1]))


_RATE_TOL = 1e-12  # rad, round-off allowance of rate_limit


def rate_limit(
    u: np.ndarray, delta_prev: float, dt: float = TS, rate: float = STEERING_RATE_MAX
) -> tuple[np.ndarray, float]:
    """Apply the SSTTR steering-rate limit ``|δ1 − δ1_prev| ≤ rate · dt`` to a ``"single"`` input.

    T Table 4.1 bounds the SSTTR steering rate by ``|ω1| ≤ 1.5 rad/s``; with ``δ1`` an input held over
    each period that is a bound on its change between periods (a first-order actuator that reaches
    any angle within ``1.5 · 0.2 = 0.3 rad`` of the last one inside one period).

    Args:
        u: ``[a, tan δ1]`` in physical units, shape ``(2,)``.
        delta_prev: the steering angle applied over the previous period, rad.
        dt: control period, s.
        rate: steering-rate bound, rad/s.

    Returns:
        ``(u_applied, δ1_applied)``: ``u`` itself when the commanded angle is within the limit (bit for
        bit; a tolerance of 1e-12 rad absorbs the ``tan``/``atan`` round trip of a plan that sits on
        the limit), else ``[a, tan δ1_applied]`` with ``δ1_applied`` the nearest angle within it (rad).
    """
    delta = steering_angle(u)
    step = rate * dt
    if abs(delta - delta_prev) <= step + _RATE_TOL:
        return np.asarray(u, dtype=float), delta
    delta = delta_prev + math.copysign(step, delta - delta_prev)
    return np.array([float(u[0]), math.tan(delta)]), delta


def rate_limit_batch(
    u: np.ndarray, delta_prev: np.ndarray, dt: float = TS, rate: float = STEERING_RATE_MAX
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rate_limit` over a batch: ``u (B, 2)`` (physical units), ``delta_prev (B,)`` rad; returns
    ``(u_applied (B, 2), δ1_applied (B,))``, rows within the limit unchanged (the same tolerance and
    rule, numpy's ``arctan``/``tan`` for ``math``'s: equal up to the last bit)."""
    step = rate * dt
    u = np.asarray(u, dtype=float)
    delta = np.arctan(u[:, 1])
    over = np.abs(delta - delta_prev) > step + _RATE_TOL
    if not over.any():
        return u.copy(), delta
    out = u.copy()
    delta = np.where(over, delta_prev + np.copysign(step, delta - delta_prev), delta)
    out[over, 1] = np.tan(delta[over])
    return out, delta
