"""Compiled kernels of the batched ACC step (numba, the ``fast`` extra): the env's fused plant step and
the benchmark's fused reference of a whole shielded step.

* :class:`ACCPlantKernel` — what :meth:`ACCVectorEnv.fused_step <safe_envs.acc.vector.ACCVectorEnv.fused_step>`
  runs: one RK4 period of the ACC plant (:func:`~safe_envs.acc.plant.plant_derivatives` under
  :func:`shields.integrate.rk4`: ``ṗ = v``, ``v̇ = (F − s_f F_r(v))/(s_m m)``, ``ż = v_L − v``,
  ``v̇_L = a_L``, ``F_r = f0 + f1 v + f2 v²``; Ames et al. 2014), the speed clips at 0, the lead's
  applied acceleration (:func:`~safe_envs.acc.plant.lead_acceleration`) and the tracking reward
  (:func:`~safe_envs.acc.env.tracking_reward`), for the whole batch in one call, in place. The
  barriers, the info and everything that draws random numbers stay with the env's hooks.
* :func:`reference_step` — the benchmark's *fused compiled reference*: one kernel doing, sub-env by
  sub-env, all the arithmetic of one shielded ``ACC-v2`` step (constant lead, barriers ``headway``
  ``h₁ = z − T_h v`` and ``braking`` ``h₂ = h₁ − (v_L − v)²/(2 c_d g)``, rate ``α``, sampled-data
  margin ``μ``): the CBF rows ``−L_g h_i u ≤ L_f h_i + α h_i`` (T eq. 3.32 and 3.44), the scalar-input
  QP in closed form (rows scaled to unit norm, the request saturated to the request box
  :func:`shields.backends.base.request_box`, then ``u = clip(u_req, lo, hi)`` on the interval box ∩
  half-lines, cast to the action dtype float32 as the shield does), the env's clip, the plant RK4,
  the barriers on the true state and the reward. It is what :class:`~shields.VectorCBFShield` on
  :class:`~safe_envs.acc.vector.ACCVectorEnv` computes for ``ACC-v2``'s defaults, without validation,
  info or Python (``tests/safe_envs/test_acc_fused.py`` checks it against the library to 1e-9). An
  infeasible interval (none occurs from the defended set: the QP is feasible there, ``docs/envs/acc.md``)
  takes the least-violation point of the rows in the box, the limit of the shield's slack relaxation
  (:meth:`shields.qp.QPFilter.relax`) as its slack penalty grows: the two agree to ``O(1/slack_penalty)``
  only, and the kernel counts such sub-envs.

Without numba (``pip install 'safe-envs[fast]'``) :data:`HAVE_NUMBA` is ``False``,
:meth:`ACCPlantKernel.for_env` returns ``None`` (the env runs its NumPy hooks) and
:func:`reference_step` raises ``ImportError``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

try:  # the optional compiler (extra "fast")
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without the extra
    numba = None  # type: ignore[assignment]
    HAVE_NUMBA = False

__all__ = ["HAVE_NUMBA", "ACCPlantKernel", "ReferenceConstants", "reference_step"]

_REQUEST_MARGIN = 1024.0  # shields.backends.base.REQUEST_MARGIN (a finite box fixes its request box)
_FEAS_TOL = 1e-9  # shields.batch.solve_batch's feasibility tolerance of the closed forms


def _jit(fn: Any) -> Any:
    """``numba.njit`` (no fastmath: IEEE arithmetic, the NumPy path's operations), or ``fn`` without numba."""
    if not HAVE_NUMBA:
        return fn
    return numba.njit(cache=True, nogil=True)(fn)


def _row_step_py(p, v, z, w, F, al, m, f0, f1, f2, fs, h):  # pragma: no cover - compiled
    """One RK4 period of one plant row (:func:`shields.integrate.rk4` of
    :func:`~safe_envs.acc.plant.plant_rhs`, operation for operation), the clips at 0 and the lead's
    applied acceleration: returns ``(p, v, z, v_L, a_L)``."""
    half = 0.5 * h
    a1 = (F - fs * (f0 + f1 * v + f2 * v * v)) / m
    a1 = 0.0 if (v <= 0.0 and a1 < 0.0) else a1
    d1 = 0.0 if (w <= 0.0 and al < 0.0) else al
    v2, w2 = v + half * a1, w + half * d1
    a2 = (F - fs * (f0 + f1 * v2 + f2 * v2 * v2)) / m
    a2 = 0.0 if (v2 <= 0.0 and a2 < 0.0) else a2
    d2 = 0.0 if (w2 <= 0.0 and al < 0.0) else al
    v3, w3 = v + half * a2, w + half * d2
    a3 = (F - fs * (f0 + f1 * v3 + f2 * v3 * v3)) / m
    a3 = 0.0 if (v3 <= 0.0 and a3 < 0.0) else a3
    d3 = 0.0 if (w3 <= 0.0 and al < 0.0) else al
    v4, w4 = v + h * a3, w + h * d3
    a4 = (F - fs * (f0 + f1 * v4 + f2 * v4 * v4)) / m
    a4 = 0.0 if (v4 <= 0.0 and a4 < 0.0) else a4
    d4 = 0.0 if (w4 <= 0.0 and al < 0.0) else al
    k = h / 6.0
    pn = p + k * (v + 2 * v2 + 2 * v3 + v4)
    vn = max(v + k * (a1 + 2 * a2 + 2 * a3 + a4), 0.0)
    zn = z + k * ((w - v) + 2 * (w2 - v2) + 2 * (w3 - v3) + (w4 - v4))
    wn = max(w + k * (d1 + 2 * d2 + 2 * d3 + d4), 0.0)
    return pn, vn, zn, wn, (0.0 if (wn <= 0.0 and al < 0.0) else al)


_row_step = _jit(_row_step_py)


def _reward_row_py(v, z, F, vd, umax, th, follow):  # pragma: no cover - compiled
    """:func:`~safe_envs.acc.env.tracking_reward` of one row after the step (speed ``v``, gap ``z``, force
    ``F``): ``follow`` (1.0) the default ``reward="follow"``, else ``reward="source"``; the same operations."""
    frac = F / umax
    e = (v - vd) / vd
    if follow == 0.0:
        return 1.0 - e**2 - 0.01 * frac**2
    s = min(1.0, e**2)
    g = min(1.0, max(0.0, z / max(v, 1.0) - th) / th)
    return (1.0 - s) * (1.0 - g) - 0.01 * frac**2


_reward_row = _jit(_reward_row_py)


def _plant_kernel(x, v_lead, a_cmd, action, c, a_lead_out, reward_out, h_out):  # pragma: no cover
    """One RK4 period for every row, in place; ``c``: :attr:`ACCPlantKernel.constants`; the commanded
    lead acceleration of row ``i`` is ``a_cmd[i]`` (not read with the constant lead: 0); ``h_out``
    written when ``c[11]`` (barriers)."""
    m, f0, f1, f2, fs, h, vd, scale, umax = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8]
    th, den, bars, still, follow = c[9], c[10], c[11] != 0.0, c[12] != 0.0, c[13]
    for i in range(x.shape[0]):
        F = action[i] * scale
        al = 0.0 if still else a_cmd[i]  # the constant lead commands 0
        p, v, z, w, a = _row_step(x[i, 0], x[i, 1], x[i, 2], v_lead[i], F, al, m, f0, f1, f2, fs, h)
        x[i, 0], x[i, 1], x[i, 2], v_lead[i], a_lead_out[i] = p, v, z, w, a
        reward_out[i] = _reward_row(v, z, F, vd, umax, th, follow)
        if bars:  # the constant lead's barriers on the true state: headway, braking (acc_safety_model)
            g = z - th * v
            d = w - v
            h_out[i, 0] = g
            h_out[i, 1] = g - d * d / den


_plant = _jit(_plant_kernel)


@dataclass(frozen=True)
class ACCPlantKernel:
    """The compiled plant step of :class:`~safe_envs.acc.vector.ACCVectorEnv` (module docstring).

    Attributes: the plant's constants (SI units): ``mass`` (kg, times ``mass_scale``), ``f0`` (N), ``f1``
    (N s/m), ``f2`` (N s²/m², each times ``friction_scale``: passed as ``friction_scale``), ``dt`` (s),
    ``vd`` (m/s, the reward's desired speed), ``action_scale`` (N per action unit), ``u_max`` (N),
    ``time_headway`` ``T_h`` (s), ``brake_denominator`` ``2 c_d g`` (m/s²), ``barriers`` (1.0: the
    kernel also evaluates the reported barriers ``headway`` ``z − T_h v`` and ``braking`` ``z − T_h v −
    (v_L − v)²/(2 c_d g)`` of the constant lead, :func:`~safe_envs.acc.acc_safety_model`; 0.0: the env's
    native call does), ``constant_lead`` (1.0: the lead commands no acceleration, the commanded
    accelerations are not read) and ``follow_reward`` (1.0: ``reward="follow"``, 0.0: ``"source"``,
    :func:`~safe_envs.acc.env.tracking_reward`).
    """

    mass: float
    f0: float
    f1: float
    f2: float
    friction_scale: float
    dt: float
    vd: float
    action_scale: float
    u_max: float
    time_headway: float = 0.0
    brake_denominator: float = 1.0
    barriers: float = 0.0
    constant_lead: float = 0.0
    follow_reward: float = 1.0
    _consts: np.ndarray = field(init=False, repr=False, compare=False)

    @classmethod
    def for_env(cls, env: Any) -> ACCPlantKernel | None:
        """The kernel of a single :class:`~safe_envs.acc.env.ACCEnv`'s plant (its public ``params``,
        ``dt``, ``mass_scale``, ``friction_scale``, ``action_scale``), or ``None`` without numba; it
        evaluates the barriers when the env reports the constant lead's ``("headway", "braking")``."""
        if not HAVE_NUMBA:
            return None
        P = env.params
        bars = not env.lead_model and tuple(env.true_model.barrier_names) == ("headway", "braking")
        return cls(
            float(P.mass * env.mass_scale),
            float(P.f0),
            float(P.f1),
            float(P.f2),
            float(env.friction_scale),
            float(env.dt),
            float(P.vd),
            float(env.action_scale),
            float(P.u_max),
            float(P.T_h),
            float(2 * P.c_d * P.g),  # the expression of acc_safety_model's braking barrier
            1.0 if bars else 0.0,
            1.0 if env.lead_profile == "constant" else 0.0,
            1.0 if env.reward == "follow" else 0.0,
        )

    @property
    def constants(self) -> np.ndarray:
        """The constants in the kernel's order (the fields'), float64."""
        return np.array([getattr(self, f.name) for f in fields(self) if f.init], dtype=np.float64)

    def step(
        self,
        x: np.ndarray,
        v_lead: np.ndarray,
        a_cmd: np.ndarray,
        action: np.ndarray,
        a_lead_out: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Advance every row by one period in place: ``x (N, 3)`` ``[p, v, z]``, ``v_lead (N,)`` (C-ordered
        float64), under the actions ``action (N,)`` (force ``action · action_scale``, N) and the commanded
        lead accelerations ``a_cmd (N,)`` (m/s²); writes the applied lead accelerations to
        ``a_lead_out``. Returns the rewards ``(N,)`` (:func:`~safe_envs.acc.env.tracking_reward` of the new
        speed) and the barriers ``(N, 2)`` after the step (``None`` unless :attr:`barriers`)."""
        n = x.shape[0]
        reward = np.empty(n)
        h = np.empty((n, 2) if self.barriers else (0, 2))
        _plant(x, v_lead, a_cmd, action, self._consts, a_lead_out, reward, h)
        return reward, (h if self.barriers else None)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_consts", self.constants)


@dataclass(frozen=True)
class ReferenceConstants:
    """What :func:`reference_step` needs of ``ACC-v2``'s defaults (SI units; :meth:`from_env`)."""

    plant: ACCPlantKernel
    model_mass: float
    time_headway: float
    brake_decel: float
    margin: float
    rates: tuple[float, float]
    u_low: float
    u_high: float

    @classmethod
    def from_env(cls, env: Any) -> ReferenceConstants:
        """The constants of a single :class:`~safe_envs.acc.env.ACCEnv` with the constant lead and the
        barriers ``("headway", "braking")`` (``ValueError`` otherwise: the reference computes those)."""
        model = env.safety_model
        if env.lead_model or tuple(model.barrier_names) != ("headway", "braking"):
            raise ValueError(
                "the fused reference computes ACC-v2's constant-lead barriers ('headway', 'braking'), got "
                f"lead_model={env.lead_model!r}, barriers={tuple(model.barrier_names)!r}"
            )
        plant = ACCPlantKernel.for_env(env)
        if plant is None:
            raise ImportError("the fused reference needs numba: pip install 'safe-envs[fast]'")
        P = env.params
        rates = tuple(float(b.gains[0]) for b in model.barriers)
        box = env.action_space
        return cls(
            plant,
            float(P.mass),
            float(P.T_h),
            float(P.c_d * P.g),
            float(env.sampled_data_mu),
            (rates[0], rates[1]),
            float(max(box.low[0], model.u_low[0])),
            float(min(box.high[0], model.u_high[0])),
        )

    @property
    def vector(self) -> np.ndarray:
        """The constants in the kernel's order, float64."""
        rest = (self.model_mass, self.time_headway, self.brake_decel, self.margin, *self.rates)
        return np.concatenate(
            [self.plant.constants[:9], [*rest, self.u_low, self.u_high, self.plant.follow_reward]]
        )


def _reference_kernel(x, v_lead, a_cmd, u_req, c, u_out, h_out, reward_out):  # pragma: no cover - compiled
    """A whole shielded step per row, in place; returns the count of infeasible rows (module docstring)."""
    mp, f0, f1, f2, fs, h, vd, scale, umax = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8]
    mm, th, bd, mu, al1, al2, lo_box, hi_box = c[9], c[10], c[11], c[12], c[13], c[14], c[15], c[16]
    follow = c[17]
    s_req = _REQUEST_MARGIN * max(1.0, max(abs(lo_box), abs(hi_box)))
    infeasible = 0
    for i in range(x.shape[0]):
        p, v, z, w = x[i, 0], x[i, 1], x[i, 2], v_lead[i]
        # --- CBF rows a_j u <= b_j of the model (f, g of acc_safety_model; L_f h, L_g h by hand)
        fv = -(f0 + f1 * v + f2 * v * v) / mm
        gv = scale / mm
        zdot = w - v - mu
        h1 = z - th * v
        d = w - v
        h2 = h1 - d * d / (2.0 * bd)
        dh2 = -th + d / bd  # ∂h₂/∂v
        a1, b1 = -(-th * gv), -th * fv + zdot + al1 * h1
        a2, b2 = -(dh2 * gv), dh2 * fv + zdot + al2 * h2
        # --- the scalar QP: unit rows, the request box, the interval
        lo, hi = lo_box, hi_box
        ok = True
        for a, b in ((a1, b1), (a2, b2)):
            n = abs(a)
            if n < 1e-12:  # a vanished row: 0 <= b
                if b < -1e-9:
                    ok = False
                continue
            an, bn = a / n, b / n
            r = bn / an
            if an > 0:
                hi = min(hi, r)
            else:
                lo = max(lo, r)
        r = min(max(u_req[i], lo_box - s_req), hi_box + s_req)
        if lo <= hi + _FEAS_TOL and ok:
            u = min(max(r, lo), max(hi, lo))
        else:  # least violation in the box (the relaxation's limit), counted
            infeasible += 1
            u = lo_box if a1 > 0 and a2 > 0 else hi_box if a1 < 0 and a2 < 0 else min(max(r, lo_box), hi_box)
        u = np.float32(u)  # the shield's answer in the action dtype
        u = min(max(float(u), lo_box), hi_box)  # the env's clip to the action space
        u_out[i] = u
        F = u * scale
        # --- the plant: one RK4 period (as _plant_kernel)
        p, vn, z, w, _ = _row_step(p, v, z, w, F, a_cmd[i], mp, f0, f1, f2, fs, h)
        x[i, 0], x[i, 1], x[i, 2], v_lead[i] = p, vn, z, w
        # --- barriers on the true state, reward
        g1 = z - th * vn
        d = w - vn
        h_out[i, 0], h_out[i, 1] = g1, g1 - d * d / (2.0 * bd)
        reward_out[i] = _reward_row(vn, z, F, vd, umax, th, follow)
    return infeasible


_reference = _jit(_reference_kernel)


def reference_step(
    consts: ReferenceConstants | np.ndarray,
    x: np.ndarray,
    v_lead: np.ndarray,
    a_cmd: np.ndarray,
    u_req: np.ndarray,
    out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """One fused shielded ``ACC-v2`` step for ``N`` sub-envs (module docstring), in place on ``x (N, 3)``
    and ``v_lead (N,)`` (C-ordered float64); ``a_cmd (N,)`` the lead's commanded accelerations (m/s²),
    ``u_req (N,)`` the requested actions (action units). Returns ``(u (N,), h (N, 2), reward (N,),
    infeasible)``: the applied actions, the true barriers after the step (m), the rewards and how many
    rows had an infeasible interval. ``out``: preallocated ``(u, h, reward)`` to write into."""
    if not HAVE_NUMBA:
        raise ImportError("the fused reference needs numba: pip install 'safe-envs[fast]'")
    c = consts.vector if isinstance(consts, ReferenceConstants) else consts
    n = x.shape[0]
    u, h, r = out if out is not None else (np.empty(n), np.empty((n, 2)), np.empty(n))
    bad = _reference(x, v_lead, a_cmd, u_req, c, u, h, r)
    return u, h, r, int(bad)
