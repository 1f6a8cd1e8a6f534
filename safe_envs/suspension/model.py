"""Quarter-car model: constants, the linear model, the comfort LQR and the HOCBF travel safety model.

The thesis T validates its GP-based high-order CBFs on an active suspension (T ch. 5, named in the
abstract and the contributions of T §1.2; the extraction has no model equations). The constants are
the standard active-suspension example values; the force bound and the travel limit are *proposed*
(docs/envs/suspension.md). The travel barriers have relative degree 2 (T Def. 3.8, eq. 3.33) and are
enforced as high-order CBFs with linear class-K functions, i.e. ECBFs (T Def. 3.10, eq. 3.34). That
model ignores the force bound (``travel_barrier="hocbf"``); the env's default shield is the backup set
of :mod:`safe_envs.suspension.travel`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import scipy.linalg as sla

from safe_envs.core import ParamsMixin, check_positive
from shields import Barrier, ControlAffineModel, SafetyModel

__all__ = [
    "SuspensionParams",
    "comfort_lqr_gain",
    "linear_matrices",
    "nominal_force",
    "quarter_car_rhs",
    "ride_reward",
    "sprung_acceleration",
    "suspension_safety_model",
    "tyre_load_ratio",
]


@dataclass(frozen=True)
class SuspensionParams(ParamsMixin):
    """Quarter-car constants (SI units); every field must be a finite positive number.

    Attributes:
        m_s: sprung mass, kg.
        m_u: unsprung mass, kg.
        b_s: suspension damper, N s/m.
        k_s: suspension spring, N/m.
        k_t: tyre stiffness, N/m.
        u_max: actuator force bound ``|u| ≤ u_max``, N (*proposed*).
        z_max: suspension travel limit ``|z_s − z_u| ≤ z_max``, m (*proposed*).
        g: gravitational acceleration, m/s².
    """

    m_s: float = 300.0
    m_u: float = 60.0
    b_s: float = 1000.0
    k_s: float = 16000.0
    k_t: float = 190000.0
    u_max: float = 2500.0
    z_max: float = 0.08
    g: float = 9.81

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, check_positive(f.name, getattr(self, f.name)))


def linear_matrices(P: SuspensionParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear model ``ẋ = A x + B u + E ż_r`` in deflection coordinates ``[z_s − z_u, ż_s, z_u − z_r, ż_u]``."""
    A = np.array(
        [
            [0.0, 1.0, 0.0, -1.0],
            [-P.k_s / P.m_s, -P.b_s / P.m_s, 0.0, P.b_s / P.m_s],
            [0.0, 0.0, 0.0, 1.0],
            [P.k_s / P.m_u, P.b_s / P.m_u, -P.k_t / P.m_u, -P.b_s / P.m_u],
        ]
    )
    B = np.array([[0.0], [1.0 / P.m_s], [0.0], [-1.0 / P.m_u]])
    E = np.array([[0.0], [0.0], [-1.0], [0.0]])
    return A, B, E


def _strut_force(x: Any, params: SuspensionParams, damper_scale: float) -> Any:
    """Spring and damper force ``k_s x1 + b_s (x2 − x4)`` (N) between the masses (damper ``× damper_scale``)."""
    P = params
    return P.k_s * x[0] + P.b_s * damper_scale * (x[1] - x[3])


def quarter_car_rhs(
    x: np.ndarray, force: Any, zr_dot: Any, params: SuspensionParams, m_s: Any, damper_scale: float = 1.0
) -> np.ndarray:
    """``ẋ`` of the quarter car (T ch. 5; equations in :class:`~safe_envs.suspension.ActiveSuspensionEnv`).

    Args:
        x: state ``[z_s − z_u, ż_s, z_u − z_r, ż_u]`` (m, m/s, m, m/s), ``(4,)`` or ``(4, N)`` for ``N``
            cars (one column each).
        force: actuator force, N (a float or ``(N,)``), held over the period.
        zr_dot: road velocity under the wheel, m/s (a float or ``(N,)``).
        params: the constants; the plant's sprung mass ``m_s`` (kg, a float or ``(N,)``) and damper
            scale replace the nominal ones (load and damper mismatch).

    Returns:
        ``ẋ`` in the shape of ``x``; a column equals the single-state call on that column exactly.
    """
    P = params
    fs = _strut_force(x, P, damper_scale)
    return np.array([x[1] - x[3], (force - fs) / m_s, x[3] - zr_dot, (fs - P.k_t * x[2] - force) / P.m_u])


def sprung_acceleration(
    x: np.ndarray, force: Any, params: SuspensionParams, m_s: Any, damper_scale: float = 1.0
) -> Any:
    """``a_s = ẋ2`` (m/s²) of :func:`quarter_car_rhs` at ``x`` (``(4,)``: a float; ``(4, N)``: ``(N,)``)."""
    a = (force - _strut_force(x, params, damper_scale)) / m_s
    return float(a) if np.ndim(a) == 0 else a


def tyre_load_ratio(x: np.ndarray, params: SuspensionParams) -> Any:
    """Dynamic tyre load relative to the static load, ``k_t x3 / ((m_s + m_u) g)``, at ``x`` (``(4,)`` or
    ``(4, N)``)."""
    P = params
    return P.k_t * x[2] / ((P.m_s + P.m_u) * P.g)


def ride_reward(sprung_acc: Any, tyre_ratio: Any, params: SuspensionParams) -> Any:
    """``−(a_s/g)² − r_t²``: ride comfort (sprung acceleration ``a_s``, m/s²) and road holding (the
    dynamic tyre load ratio ``r_t``, :func:`tyre_load_ratio`); floats or arrays element by element."""
    return -((sprung_acc / params.g) ** 2) - tyre_ratio**2


def nominal_force(estimate: np.ndarray, controller: str, lqr_gain: np.ndarray, skyhook_damping: float) -> Any:
    """Force (N) of the nominal comfort controller at ``estimate`` (``(4,)``: a float; ``(4, N)``:
    ``(N,)``): ``"lqr"`` ``u = −K x`` (:func:`comfort_lqr_gain`), ``"skyhook"`` ``u = −c_sky ż_s``,
    ``"passive"`` ``u = 0``."""
    x = np.asarray(estimate, dtype=float)
    if controller == "passive":
        u = np.zeros(x.shape[1:])
    elif controller == "skyhook":
        u = -skyhook_damping * x[1]
    else:
        u = -(lqr_gain @ x)
    return float(u) if np.ndim(u) == 0 else u


@lru_cache(maxsize=16)
def comfort_lqr_gain(
    params: SuspensionParams = SuspensionParams(),
    w_travel: float = 0.0,
    w_tyre: float = 1e3,
    w_force: float = 1e-6,
) -> np.ndarray:
    """Comfort LQR gain ``K`` (``u = −K x``, N) for ``J = ∫ a_s² + w_travel x1² + w_tyre x3² + w_force u²``.

    ``a_s = C x + D u`` is the sprung acceleration (m/s²), so the cost has a state-input cross term. The
    default weights (no travel weight) make a comfort controller that ignores the travel limit — the
    reason it needs a shield. Cached per argument set; do not modify the returned array.
    """
    A, B, _ = linear_matrices(params)
    C, D = A[1:2, :], B[1:2, :]
    Q = C.T @ C + np.diag([w_travel, 0.0, w_tyre, 0.0])
    R = D.T @ D + w_force
    N = C.T @ D
    X = sla.solve_continuous_are(A, B, Q, R, s=N)
    return np.linalg.solve(R, B.T @ X + N.T).reshape(4)


@lru_cache(maxsize=16)
def suspension_safety_model(
    params: SuspensionParams = SuspensionParams(),
    gains: tuple[float, float] = (60.0, 60.0),
    action_scale: float | None = None,
) -> SafetyModel:
    """Nominal quarter-car HOCBF safety model with two travel barriers (``travel_barrier="hocbf"``).

    State ``x = [z_s − z_u, ż_s, z_u − z_r, ż_u]`` (m, m/s, m, m/s); input the env's action, force
    ``= action_scale · action`` N (``action_scale = u_max`` for normalised actions, 1 for newtons). The
    road velocity ``ż_r`` is an unknown disturbance: the model sets it to 0 (``ẋ3 = ẋ_u``). It enters
    only ``ẋ3``, i.e. the third derivative of the travel barriers, so the relative-degree-2 condition
    itself is exact for the true state and only the tyre deflection it predicts drifts.

    Barriers (relative degree 2, T Def. 3.8; HOCBF cascade ``gains = (k¹, k²)``, poles ``−k¹, −k²`` in
    1/s, i.e. the ECBF gain vector ``[k¹k², k¹ + k²]`` of T eq. 3.34):
    ``extension = z_max − (z_s − z_u)`` and ``compression = z_max + (z_s − z_u)`` (m). Cached: one
    compiled function per distinct argument set.
    """
    P = params
    scale = P.u_max if action_scale is None else float(action_scale)
    bound = P.u_max / scale

    def f(x, p):
        fs = P.k_s * x[0] + P.b_s * (x[1] - x[3])
        return [x[1] - x[3], -fs / P.m_s, x[3], (fs - P.k_t * x[2]) / P.m_u]

    def g(x, p):
        return [[0.0], [scale / P.m_s], [0.0], [-scale / P.m_u]]

    model = ControlAffineModel(
        "quarter_car",
        4,
        1,
        f=f,
        g=g,
        u_low=[-bound],
        u_high=[bound],
        state_names=("travel", "vs", "tyre", "vu"),
        input_names=("u",),
    )
    k = [float(v) for v in gains]
    barriers = [
        Barrier("extension", lambda x, p: P.z_max - x[0], k, "hocbf", relative_degree=2, units="m"),
        Barrier("compression", lambda x, p: P.z_max + x[0], k, "hocbf", relative_degree=2, units="m"),
    ]
    return SafetyModel(model, barriers, name="suspension")
