"""Derived sampled-data bounds of the MSTTR barriers over one zero-order hold (closed form, per state).

The shield holds its input ``u = [J, ω1, ω2]`` for ``Ts = 0.2 s`` (T §4.6). For a barrier ``h`` of
relative degree ``r``, Taylor's theorem with the Lagrange remainder along the held input gives, for
``0 ≤ t ≤ Ts``,

    h(x(t)) ≥ Σ_{i<r} tⁱ/i! L_fⁱh(x₀) + tʳ/r! (L_fʳh(x₀) + L_g L_fʳ⁻¹h(x₀) u) − tʳ⁺¹/(r+1)! · M(x₀),

where ``M(x₀) ≥ sup |h⁽ʳ⁺¹⁾|`` over every trajectory of one hold from ``x₀`` with ``u`` anywhere in
the box. The shield enforces this bound ``≥ 0`` at the plant's sub-step times (a ``form="sampled"``
barrier of :class:`shields.Barrier`). This module gives ``M`` in closed form: a bound of the reachable
set of one hold (a box of the speeds, accelerations, steering angles and their rates), then bounds of the
derivatives of the body positions and the hitch angle on it, then of the barrier.

**Reachable set of one hold** (model T eq. 4.41, ``u`` held in ``|J| ≤ 2.5, |ω1| ≤ 1.5, |ω2| ≤ 0.5``):
``v(t) = v₀ + a₀t + Jt²/2``, ``a(t) = a₀ + Jt``, ``δ(t) = δ₀ + ωt`` exactly, so for ``t ≤ Ts``

    |v| ≤ V̄ = |v₀| + |a₀|Ts + J̄Ts²/2,   |a| ≤ Ā = |a₀| + J̄Ts,   |δ_i| ≤ δ̄_i = min(|δ_i,0| + Ω̄_i Ts, δ_stop).

(The cap ``δ_stop`` assumes that the steering stops are not met inside the hold, which the steering
rows guarantee: ``δ₀ + ω t ≤ δ_stop`` for ``t ≤ 1/α = 0.25 s``.) With ``T_i = tan δ̄_i``,
``S_i = 1 + T_i²``, ``σ_i = √S_i`` (``|tan δ cos ψ + sin ψ| ≤ σ``, ``|cos ψ − tan δ sin ψ| ≤ σ``):

* tractor heading, ``θ̇ = v tan δ1 / l1``: ``Θ1 = V̄T1/l1``, ``Θ2 = (ĀT1 + V̄S1Ω̄1)/l1``,
  ``Θ3 = (J̄T1 + 2ĀS1Ω̄1 + 2V̄S1T1Ω̄1²)/l1``;
* ``ν = (tan δ2 cos ψ + sin ψ)/l2`` (so ``φ̇ = vν`` for the trailer heading ``φ = θ − ψ`` and
  ``ψ̇ = v(tan δ1/l1 − ν)``): ``N0 = σ2/l2``, ``N1 = (S2Ω̄2 + σ2Ψ1)/l2``,
  ``N2 = (2S2T2Ω̄2² + 2S2Ω̄2Ψ1 + σ2(Ψ1² + Ψ2))/l2``;
* hitch angle: ``W0 = T1/l1 + N0``, ``W1 = S1Ω̄1/l1 + N1``, ``W2 = 2S1T1Ω̄1²/l1 + N2`` bound
  ``w = ψ̇/v`` and its derivatives, ``Ψ1 = V̄W0``, ``Ψ2 = ĀW0 + V̄W1``, ``Ψ3 = J̄W0 + 2ĀW1 + V̄W2``
  (Leibniz on ``ψ̇ = v w``); the trailer heading likewise ``Φ1 = V̄N0``, ``Φ2 = ĀN0 + V̄N1``,
  ``Φ3 = J̄N0 + 2ĀN1 + V̄N2``;
* a unit vector ``e(θ)`` has ``|e⁽ᵏ⁾| ≤ B_k(Θ1, …, Θk)``, the complete Bell polynomial
  (``Θ1``, ``Θ2 + Θ1²``, ``Θ3 + 3Θ1Θ2 + Θ1³``);
* tractor point, ``ṗ1 = v e(θ)``: ``|p1⁽ᵏ⁾| ≤ Σ_i C(k−1, i) V_{k−1−i} E_i`` with ``V = (V̄, Ā, J̄, 0)``;
  trailer point ``p2 = p1 − l2 e(φ)`` (T eq. 4.42): differentiating, ``ṗ2 = v e(θ) − l2 φ̇ n(φ)
  = v cos ψ [e(φ) − tan δ2 n(φ)]``, i.e. ``p2`` moves as a unicycle with speed
  ``v2 = v g``, ``g = cos ψ / cos δ2``, and heading ``β = φ − δ2``; with ``|g| ≤ σ2``,
  ``|ġ| ≤ G1 = σ2(Ψ1 + T2Ω̄2)``, ``|g̈| ≤ G2 = σ2(Ψ1² + 2T2Ω̄2Ψ1 + Ψ2 + (T2² + S2)Ω̄2²)`` (so
  ``V2 = (V̄σ2, Āσ2 + V̄G1, J̄σ2 + 2ĀG1 + V̄G2)``) and ``|β̇| ≤ Φ1 + Ω̄2``, ``|β̈| ≤ Φ2``,
  ``|β⃛| ≤ Φ3``: ``|p2⁽ᵏ⁾| ≤ Σ_i C(k−1, i) V2_{k−1−i} B_i(β)``.

**Obstacle barriers.** The sampled rows use the squared distance ``s = ‖q‖² − d²`` (``q = p − po``),
whose safe set is the distance barrier's: ``s^{(k)} = Σ_i C(k, i) q⁽ⁱ⁾·q⁽ᵏ⁻ⁱ⁾`` has no ``1/‖q‖``
factor (the distance form's derivatives do, and near the trailer's 3 m circle they blow up), so

    |s⁽ᵏ⁾| ≤ 2 (‖q₀‖ + P1 Ts) P_k + Σ_{0<i<k} C(k, i) P_i P_{k−i},   P_k ≥ |p⁽ᵏ⁾|.

The tractor barrier has relative degree 3 (``k = 4`` above), the trailer's 2 (``k = 3``).

**Hitch barriers** ``0.784 ∓ ψ``: relative degree 2, ``M = Ψ3``. **Speed barriers** ``v``,
``V_MAX − v``: relative degree 2 with ``v⃛ = J̇ = 0`` under the hold, so ``M = 0`` (the bound is exact).

Every function here takes the state ``x = [x1, y1, v, a, θ, ψ, δ1, δ2]`` (SI units, rad) and a math
namespace (``shields.symbolic`` for the rows, :data:`NUMPY_BOUNDS` for numbers) and returns an
expression; inputs and hold are physical (``|J| ≤ 2.5 m/s³``, ...), whatever the action scaling.
"""

from __future__ import annotations

from math import comb
from types import SimpleNamespace
from typing import Any

import numpy as np

from safe_envs.tractor_trailer.kinematics import L1, L2, STEERING_STOP, SUBSTEPS, TS, ttr_spec

__all__ = [
    "HOLD",
    "NUMPY_BOUNDS",
    "SAMPLE_TIMES",
    "hitch_remainder",
    "hold_reach",
    "obstacle_remainder",
    "point_derivative_bounds",
]

HOLD = TS  # the zero-order hold, s
SAMPLE_TIMES = tuple(HOLD * (j + 1) / SUBSTEPS for j in range(SUBSTEPS))  # the plant's sub-step ends, s
_JMAX, _W1MAX, _W2MAX = ttr_spec("multi").u_max

NUMPY_BOUNDS = SimpleNamespace(fabs=np.abs, fmin=np.minimum, fmax=np.maximum, tan=np.tan, sqrt=np.sqrt)
"""``fabs, fmin, fmax, tan, sqrt`` of numpy (numeric evaluation of the bounds)."""


def _bell(d: list[Any]) -> list[Any]:
    """Complete Bell polynomial majorants ``[1, B1, B2, B3]`` of a unit vector's derivatives from the
    angle's derivative bounds ``d = [D1, D2, D3]``."""
    d1, d2, d3 = d
    return [1.0, d1, d2 + d1 * d1, d3 + 3 * d1 * d2 + d1 * d1 * d1]


def hold_reach(x: Any, lib: Any, hold: float = HOLD) -> dict[str, Any]:
    """Bounds over one hold from ``x`` for every input of the box (module docstring): the speed ``V̄``
    (m/s), acceleration ``Ā`` (m/s²), derivative bounds of the tractor heading ``Θ1..3``, the hitch
    angle ``Ψ1..3`` and the trailer heading ``Φ1..3`` (rad/sᵏ)."""
    v, a, d1, d2 = x[2], x[3], x[6], x[7]
    V = lib.fabs(v) + lib.fabs(a) * hold + _JMAX * hold * hold / 2
    A = lib.fabs(a) + _JMAX * hold
    db1 = lib.fmin(lib.fabs(d1) + _W1MAX * hold, STEERING_STOP)
    db2 = lib.fmin(lib.fabs(d2) + _W2MAX * hold, STEERING_STOP)
    T1, T2 = lib.tan(db1), lib.tan(db2)
    S1, S2 = 1 + T1 * T1, 1 + T2 * T2
    sg2 = lib.sqrt(S2)
    th = [
        V * T1 / L1,
        (A * T1 + V * S1 * _W1MAX) / L1,
        (_JMAX * T1 + 2 * A * S1 * _W1MAX + 2 * V * S1 * T1 * _W1MAX**2) / L1,
    ]
    n0 = sg2 / L2
    w0 = T1 / L1 + n0
    psi1 = V * w0
    n1 = (S2 * _W2MAX + sg2 * psi1) / L2
    w1 = S1 * _W1MAX / L1 + n1
    psi2 = A * w0 + V * w1
    n2 = (2 * S2 * T2 * _W2MAX**2 + 2 * S2 * _W2MAX * psi1 + sg2 * (psi1 * psi1 + psi2)) / L2
    w2 = 2 * S1 * T1 * _W1MAX**2 / L1 + n2
    psi3 = _JMAX * w0 + 2 * A * w1 + V * w2
    phi = [V * n0, A * n0 + V * n1, _JMAX * n0 + 2 * A * n1 + V * n2]
    # trailer point as a unicycle: speed v2 = v cos ψ / cos δ2 = v g, heading β = φ − δ2
    g1 = sg2 * psi1 + sg2 * T2 * _W2MAX
    g2 = sg2 * (psi1 * psi1 + 2 * T2 * _W2MAX * psi1 + psi2 + (T2 * T2 + S2) * _W2MAX**2)
    v2 = [V * sg2, A * sg2 + V * g1, _JMAX * sg2 + 2 * A * g1 + V * g2]
    beta = [phi[0] + _W2MAX, phi[1], phi[2]]
    return {"V": V, "A": A, "theta": th, "psi": [psi1, psi2, psi3], "phi": phi, "v2": v2, "beta": beta}


def point_derivative_bounds(x: Any, body: str, lib: Any, hold: float = HOLD) -> list[Any]:
    """``[P1, P2, P3, P4]``, bounds of ``|p⁽ᵏ⁾|`` (m/sᵏ) of the tractor point ``p1`` (``body="tractor"``)
    or the trailer point ``p2`` (``"trailer"``) over one hold from ``x`` (module docstring)."""
    r = hold_reach(x, lib, hold)
    vd = [r["V"], r["A"], _JMAX, 0.0]
    e = _bell(r["theta"])
    p1 = [sum(comb(k - 1, i) * vd[k - 1 - i] * e[i] for i in range(k)) for k in range(1, 5)]
    if body == "tractor":
        return p1
    eb = _bell(r["beta"])
    v2 = r["v2"]
    return [sum(comb(k - 1, i) * v2[k - 1 - i] * eb[i] for i in range(k)) for k in range(1, 4)] + [np.inf]


def obstacle_remainder(x: Any, q_norm: Any, body: str, lib: Any, hold: float = HOLD) -> Any:
    """``M ≥ |s⁽ʳ⁺¹⁾|`` of the squared-distance barrier ``s = ‖q‖² − d²`` over one hold (m²/sʳ⁺¹): tractor
    ``r = 3``, trailer ``r = 2``; ``q_norm = ‖q₀‖`` (m) at ``x``."""
    P = point_derivative_bounds(x, body, lib, hold)
    k = 4 if body == "tractor" else 3
    far = q_norm + P[0] * hold
    return 2 * far * P[k - 1] + sum(comb(k, i) * P[i - 1] * P[k - i - 1] for i in range(1, k))


def hitch_remainder(x: Any, lib: Any, hold: float = HOLD) -> Any:
    """``M = Ψ3 ≥ |ψ⃛|`` over one hold (rad/s³): the hitch barriers ``0.784 ∓ ψ`` have relative degree 2."""
    return hold_reach(x, lib, hold)["psi"][2]
