"""ActiveSuspension-v2: a quarter car over a bump or an ISO 8608 road, travel limits as barriers."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from safe_envs.core import (
    RENDER_MODES,
    SafeEnv,
    check_bool,
    check_choice,
    check_nonnegative,
    check_positive,
    resolve_params,
    rk4,
)
from safe_envs.core.backup import ConstantBackup
from safe_envs.suspension.model import (
    SuspensionParams,
    comfort_lqr_gain,
    nominal_force,
    quarter_car_rhs,
    ride_reward,
    sprung_acceleration,
    suspension_safety_model,
    tyre_load_ratio,
)
from safe_envs.suspension.render import draw_quarter_car
from safe_envs.suspension.road import ISO_CLASSES, CosineBump, ISO8608Road, Road
from safe_envs.suspension.travel import GRIDS, BackupPredictor, backup_safety_params, travel_safety_model

__all__ = ["BUMP_RANGES", "DEPRECATED_PARAMS", "ActiveSuspensionEnv"]

DEPRECATED_PARAMS = {"z_max": "z_max", "u_max": "u_max"}
"""The flat keywords of 0.3 that now go through ``params=`` → the
:class:`~safe_envs.suspension.SuspensionParams` field each sets (they still work, with a
``DeprecationWarning``)."""

BUMP_RANGES = {"amplitude": (1.0, 1.2), "duration": (0.9, 1.1), "t0": (0.25, 1.0)}
"""The seeded bump of ``randomize_bump=True``: its peak as a multiple of ``bump_amplitude``, its length as a
multiple of ``bump_duration`` and the time the wheel reaches it, s, each drawn uniformly in the range (the
source's bump, T ch. 5: ``bump_amplitude`` over ``bump_duration`` at 0.5 s). Never a lower bump than the
stated one: every ride takes the nominal controller past its travel limit without the shield, as the
stated bump does (measured on seeds 100000–100007: 10 to 24 violating steps per ride; under the shield 0,
with no relaxed step, for the nominal, random and max policies)."""

ROADS = ("bump", "iso")
CONTROLLERS = ("lqr", "skyhook", "passive")
TRAVEL_BARRIERS = ("backup", "hocbf")


MAX_SUBSTEPS = 1000
"""The most RK4 sub-steps per control period the suspension accepts (5 µs sub-steps at the default
5 ms period)."""


class ActiveSuspensionEnv(SafeEnv):
    """Active suspension: ride comfortably without hitting the suspension's travel limits.

    ## Description
    Quarter car (T ch. 5, one of the thesis's two validation systems; docs/envs/suspension.md): sprung
    mass ``m_s = 300 kg`` on a spring ``k_s = 16000 N/m`` and damper ``b_s = 1000 N s/m`` over an
    unsprung mass ``m_u = 60 kg`` with a tyre ``k_t = 190000 N/m``; an actuator force ``u`` acts
    between the masses. In deflection coordinates ``x = [x1, x2, x3, x4] = [z_s − z_u, ż_s, z_u − z_r,
    ż_u]`` (deviations from static equilibrium)::

        ẋ1 = x2 − x4
        ẋ2 = (−k_s x1 − b_s (x2 − x4) + u) / m_s
        ẋ3 = x4 − ż_r(t)
        ẋ4 = ( k_s x1 + b_s (x2 − x4) − k_t x3 − u) / m_u

    The road ``z_r(t)`` is a cosine bump (peak 0.1–0.12 m over 0.45–0.55 s, seeded) or a seeded ISO 8608
    random road. The
    nominal controller is a comfort LQR (or skyhook) that minimises sprung acceleration and has no
    travel weight, so on large inputs it uses more travel than the suspension has: it needs a shield.
    The plant is integrated with :func:`safe_envs.core.rk4` (``substeps`` per control period, the road
    velocity evaluated at each stage's time) under a zero-order-hold force.

    **What the shield guarantees** (default ``travel_barrier="backup"``, :mod:`safe_envs.suspension.travel`):
    the stated set ``|x1| ≤ z_max`` is not control invariant under ``|u| ≤ u_max`` (the dynamic tyre
    force can exceed what the actuator can oppose near the limit), so the shield defends a smaller
    *backup set*: the states from which full counter-force, held, keeps the travel within the limit at
    every plant sub-step of the next ``backup_horizon`` seconds (Gurriet et al. 2018; Chen et al. 2021).
    The shield's row per direction is the discrete-time CBF condition (Agrawal & Sreenath 2017) on the
    travel at each sub-step of the held period and on the backup set at the next sample, built from the
    plant's exact sub-step map, so the 5 ms zero-order hold is covered without a bound.

    *Proven* (for every action in the box, up to floating-point rounding) under these assumptions:
    (i) the shield's model is the plant (nominal masses and damper, exact state: ``sprung_mass_scale =
    damper_scale = 1``, ``load_variation = state_noise_std = 0``); (ii) a road preview sensor measures
    the road velocity under the wheel at the integrator's stage times over the next ``backup_horizon`` +
    one period (0.2 s, i.e. 4 m at 20 m/s): the road is *not* assumed constant over a period, its
    previewed profile inside the period enters the rows; (iii) the backup's predicted travel peaks
    inside the horizon (terminal condition; a step where it does not shows as ``relaxed``). Then, from
    any start in the backup set (``x = 0`` is), the travel stays within ``±z_max`` at every plant
    sub-step (``substep_travel``), whatever action is requested. The plant is the RK4 map; motion
    between its sub-steps is not modelled. ``backup_grid="samples"`` checks the control samples only
    (the 0.2.0 rows; between samples the travel is not checked). ``travel_barrier="hocbf"`` is the
    earlier relative-degree-2 HOCBF shield (T ch. 5 setting; Xiao & Belta 2019), which makes none of
    these guarantees. *Measured* (docs/envs/suspension.md, with the commands): the excess past the
    limit at the sub-steps under stress and search policies, and under model mismatch.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: actuator force as a fraction of ``u_max = 2500 N`` (*proposed*);
    with ``normalize_action=False`` the force in newtons, ``|u| ≤ 2500 N``.

    Finite actions outside the box are clipped to it, as Gymnasium's continuous envs do, and the step's
    ``info["action_clipped"]`` is ``True``; ``strict_actions=True`` raises ``ValueError`` instead. NaN,
    infinite and wrongly shaped actions always raise.

    ## Observation Space
    ``Box((4,), float32)``: the state estimate, clipped to these ranges.

    | index | quantity | unit | range |
    |---|---|---|---|
    | 0 | suspension travel ``z_s − z_u`` | m | [-0.3, 0.3] |
    | 1 | sprung-mass velocity ``ż_s`` | m/s | [-5, 5] |
    | 2 | tyre deflection ``z_u − z_r`` | m | [-0.2, 0.2] |
    | 3 | unsprung-mass velocity ``ż_u`` | m/s | [-10, 10] |

    ## Rewards
    ``r = −(a_s/g)² − (k_t x3 / ((m_s + m_u) g))²`` per step: ride comfort (sprung acceleration
    ``a_s = ẋ2`` relative to ``g``) and road holding (dynamic tyre load relative to the static load),
    the two objectives of the comfort LQR (:func:`~safe_envs.suspension.comfort_lqr_gain`). It ranks the
    nominal controller far above a random policy with and without the shield (bump: about −3 against
    −230 per ride; the audit in docs/rl_benchmark.md), so it is the RL task's reward too.

    ## Cost and Barriers
    ``info["h"] = [z_max − x1, z_max + x1]`` (m, ``z_max = 0.08 m`` *proposed*): the travel margins on
    the true state, names ``extension`` and ``compression``; ``cost = 1`` when the travel exceeds
    ``z_max`` either way (beyond the template's ``1e-9`` m rounding tolerance).
    ``info["backup_h"] = [h_ext, h_cmp]`` (m, ``backup`` only): the defended set's barriers at the
    estimate, the smallest travel margin over the backup prediction. The safety model
    (:func:`~safe_envs.suspension.travel_safety_model`) has one relative-degree-1 row per direction
    whose end point :func:`~safe_envs.suspension.row_margins` sets from
    :meth:`~safe_envs.suspension.BackupPredictor.force_bounds`, with ``γ = cbf_rate · dt`` (0.25):
    ``h(x_{k+1}) ≥ (1 − γ) h(x_k)``. ``safety_params = [ż_r, μ_ext, μ_cmp]``: the previewed road
    velocity (m/s) and the two row margins (m/s). With ``travel_barrier="hocbf"`` the model's barriers
    are ``z_max ∓ x1`` with the HOCBF cascade ``hocbf_gains`` (default ``(60, 60)``: poles at −60 1/s,
    the ECBF gain vector ``K = [3600, 120]`` of T eq. 3.34) and no parameters; it ignores the force
    bound, the road and the hold, and violates the limit under a full-force request.
    ``info["travel"]`` (m), ``info["sprung_acc"]`` (m/s²), ``info["tyre_load_ratio"]``,
    ``info["road_height"]`` (m) and ``info["sprung_mass"]`` (kg) are reported too. There are no bodies,
    so no ``collision`` key. The attribute ``substep_travel`` holds the travel (m) after each plant
    sub-step of the last step.

    ## Starting State
    Static equilibrium ``x = 0`` at ``t = 0`` (the ISO road is faded in over the first second). The ISO
    road's phases or the bump (``randomize_bump``, default: peak ``U(1, 1.2)·bump_amplitude``, length
    ``U(0.9, 1.1)·bump_duration``, reached at ``t0 ~ U(0.25, 1)`` s, :data:`BUMP_RANGES`, so that evaluation
    rides differ), then the episode's load (``load_variation``), then the estimate noise are drawn from
    the seed. ``randomize_bump=False``: the source's bump (``bump_amplitude`` over ``bump_duration`` at
    ``t0 = 0.5`` s) on every ride.

    ## Episode End
    Never terminated; truncated after ``duration_s`` (3 s on the bump, 10 s on ISO roads, by default).
    ``success`` becomes ``True`` on the last step of a ride without any travel violation.

    ## Arguments
    The quarter-car constants, the force bound ``u_max`` and the travel limit ``z_max`` among them, are
    the fields of ``params`` (:class:`~safe_envs.suspension.SuspensionParams`; a changed set is
    ``SuspensionParams().with_(z_max=0.1)`` or ``dataclasses.replace``). The flat ``z_max=`` and
    ``u_max=`` of 0.3 still work, with a ``DeprecationWarning`` naming the field; any other unknown keyword
    raises ``TypeError``.

    | argument | default | meaning |
    |---|---|---|
    | ``road`` | ``"bump"`` | ``"bump"`` (cosine bump at ``t = 0.5 s``) or ``"iso"`` (seeded ISO 8608 road) |
    | ``road_class`` | ``"D"`` | ISO 8608 class ``"A"`` … ``"H"`` (``G_d(n0) = 16·4^k ·10⁻⁶ m³``) |
    | ``speed`` | 20.0 | driving speed over the ISO road, m/s |
    | ``bump_amplitude`` | 0.1 | bump peak height, m |
    | ``bump_duration`` | 0.5 | bump duration, s |
    | ``randomize_bump`` | True | seeded bump peak, length and time (see Starting State); ``False``: the stated bump at 0.5 s |
    | ``controller`` | ``"lqr"`` | nominal: ``"lqr"`` (comfort LQR), ``"skyhook"`` (``u = −c_sky ż_s``) or ``"passive"`` (``u = 0``) |
    | ``skyhook_damping`` | 2500.0 | ``c_sky``, N s/m |
    | ``hocbf_gains`` | (60.0, 60.0) | cascade gains ``k¹, k²`` of the ``hocbf`` travel barriers, 1/s |
    | ``travel_barrier`` | ``"backup"`` | ``"backup"`` (backup-set shield with road preview, guarantees above) or ``"hocbf"`` (the earlier HOCBF, no guarantee) |
    | ``backup_horizon`` | 0.2 | backup prediction horizon, s (a whole number of periods; also the preview length) |
    | ``backup_grid`` | ``"substeps"`` | where the backup rows check the travel: ``"substeps"`` (every plant sub-step) or ``"samples"`` (the control samples only, as in 0.2.0) |
    | ``cbf_rate`` | 50.0 | ``α`` of the backup rows, 1/s (``γ = α dt ∈ (0, 1]``: the defended barrier may shrink by ``γ`` per period) |
    | ``sprung_mass_scale`` | 1.0 | plant sprung mass (load) relative to the nominal model's 300 kg |
    | ``load_variation`` | 0.0 | in [0, 1); if > 0, plant sprung mass × ``U(1 − v, 1 + v)`` per episode (seeded), on top of ``sprung_mass_scale`` |
    | ``damper_scale`` | 1.0 | plant damper ``b_s`` relative to the model's |
    | ``normalize_action`` | True | action as a fraction of ``u_max``, else newtons |
    | ``state_noise_std`` | 0.0 | std of Gaussian noise on every state in the estimate (SI units) |
    | ``duration_s`` | None | episode length, s (``None``: 3 s bump, 10 s ISO) |
    | ``dt`` | 0.005 | control period, s |
    | ``substeps`` | 5 | RK4 sub-steps per control period, in ``[1, 1000]`` |
    | ``params`` | None | the quarter-car constants, a :class:`~safe_envs.suspension.SuspensionParams` (None: its defaults: ``m_s`` 300 kg, ``m_u`` 60 kg, ``b_s`` 1000 N s/m, ``k_s`` 16 kN/m, ``k_t`` 190 kN/m, ``u_max`` 2500 N, ``z_max`` 0.08 m, ``g`` 9.81 m/s²) |
    | ``strict_actions`` | False | raise ``ValueError`` for a finite action outside the action space (default: clip it to the box, ``info["action_clipped"] = True``) |
    | ``nominal_info`` | True | put the nominal controller's action in ``info["nominal_action"]`` on every reset and step; ``False``: only :meth:`nominal_action` computes it (RL training that never reads it) |
    | ``render_mode`` | None | ``"rgb_array"`` (600×400 quarter car over the road, headless) or ``"human"`` (a window); ``None``: no frames |

    ## Invalid-state backup
    ``backup_policy`` (:mod:`safe_envs.core.backup`): passive, zero force. The backup set's counter-force
    (:class:`~safe_envs.core.backup.CounterForce`, predicted open loop from the last valid state, the
    road assumed flat) was measured and violated more on the bump, so it is not the default. *Measured,
    not proven*: with no estimate no input is certified; docs/envs/suspension.md gives the numbers.

    ## Version History
    * v2 (0.4.0): the bump varies with the seed by default (``randomize_bump=True``; ``False``: v1's
      stated bump on every ride); the backup rows check the travel at every plant sub-step
      (``backup_grid``; the backup set is slightly smaller, ``info["backup_h"]`` is its minimum over the
      sub-steps).
    * v1 (0.3.0): registered with a ``vector_entry_point``: ``gym.make_vec(id, N)`` returns the natively
      batched :class:`~safe_envs.suspension.vector.ActiveSuspensionVectorEnv` (the same trajectories per
      seed; ``vectorization_mode="sync"`` for a ``SyncVectorEnv``); behaviour unchanged.
    * v1 (0.2.0): the default shield defends a backup set with a road preview (``travel_barrier="backup"``:
      ``safety_params``, ``info["backup_h"]``); ``info["h"]`` is the travel margin itself; the earlier
      HOCBF shield is ``travel_barrier="hocbf"``.
    * v0 (0.1.0): initial version.
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": 200}
    #: the deprecated flat keywords its ``**deprecated`` still accepts (:data:`DEPRECATED_PARAMS`)
    deprecated_kwargs: tuple[str, ...] = tuple(DEPRECATED_PARAMS)

    def __init__(
        self,
        road: str = "bump",
        road_class: str = "D",
        speed: float = 20.0,
        bump_amplitude: float = 0.1,
        bump_duration: float = 0.5,
        randomize_bump: bool = True,
        controller: str = "lqr",
        skyhook_damping: float = 2500.0,
        hocbf_gains: tuple[float, float] | list[float] = (60.0, 60.0),
        travel_barrier: str = "backup",
        backup_horizon: float = 0.2,
        backup_grid: str = "substeps",
        cbf_rate: float = 50.0,
        sprung_mass_scale: float = 1.0,
        load_variation: float = 0.0,
        damper_scale: float = 1.0,
        normalize_action: bool = True,
        state_noise_std: float = 0.0,
        duration_s: float | None = None,
        dt: float = 0.005,
        substeps: int = 5,
        params: SuspensionParams | None = None,
        strict_actions: bool = False,
        nominal_info: bool = True,
        render_mode: str | None = None,
        **deprecated: Any,
    ) -> None:
        self._check_render_mode(render_mode)
        self._set_strict_actions(strict_actions)
        self._set_nominal_info(nominal_info)
        #: the quarter-car constants in use (:class:`~safe_envs.suspension.SuspensionParams`)
        self.params = resolve_params(
            ActiveSuspensionEnv, SuspensionParams, params, deprecated, DEPRECATED_PARAMS
        )
        self.road_kind = check_choice("road", road, ROADS)
        self.road_class = check_choice("road_class", road_class, sorted(ISO_CLASSES))
        self.controller = check_choice("controller", controller, CONTROLLERS)
        self.travel_barrier = check_choice("travel_barrier", travel_barrier, TRAVEL_BARRIERS)
        self.backup_horizon = check_positive("backup_horizon", backup_horizon)
        self.backup_grid = check_choice("backup_grid", backup_grid, GRIDS)
        self.cbf_rate = check_positive("cbf_rate", cbf_rate)
        self.speed = check_positive("speed", speed)
        self.bump_amplitude = check_nonnegative("bump_amplitude", bump_amplitude)
        self.bump_duration = check_positive("bump_duration", bump_duration)
        self.randomize_bump = check_bool("randomize_bump", randomize_bump)
        self.skyhook_damping = check_nonnegative("skyhook_damping", skyhook_damping)
        self.sprung_mass_scale = check_positive("sprung_mass_scale", sprung_mass_scale)
        self.load_variation = check_nonnegative("load_variation", load_variation)
        if self.load_variation >= 1.0:
            raise ValueError(f"load_variation must be in [0, 1), got {load_variation!r}")
        self.damper_scale = check_positive("damper_scale", damper_scale)
        self.state_noise_std = check_nonnegative("state_noise_std", state_noise_std)
        self.normalize_action = check_bool("normalize_action", normalize_action)
        if (
            isinstance(substeps, bool)
            or not isinstance(substeps, int | np.integer)
            or not 1 <= substeps <= MAX_SUBSTEPS
        ):
            raise ValueError(
                f"substeps must be an int in [1, {MAX_SUBSTEPS}] (RK4 sub-steps per control period; each "
                f"costs a plant evaluation per step), got {substeps!r}"
            )
        self.substeps = int(substeps)
        if isinstance(hocbf_gains, str) or not hasattr(hocbf_gains, "__len__") or len(hocbf_gains) != 2:
            raise ValueError(f"hocbf_gains must be two positive numbers (k1, k2) in 1/s, got {hocbf_gains!r}")
        gains = (
            check_positive("hocbf_gains[0]", hocbf_gains[0]),
            check_positive("hocbf_gains[1]", hocbf_gains[1]),
        )
        self._set_time_limit((3.0 if road == "bump" else 10.0) if duration_s is None else duration_s, dt)

        self.action_scale = self.params.u_max if self.normalize_action else 1.0
        if self.cbf_rate * self.dt > 1.0:
            raise ValueError(f"cbf_rate must satisfy cbf_rate * dt <= 1, got {cbf_rate!r} with dt={dt!r}")
        self._backup: BackupPredictor | None = None
        if self.travel_barrier == "hocbf":
            self.safety_model = suspension_safety_model(self.params, gains, self.action_scale)
        else:
            self.safety_model = travel_safety_model(self.params, self.cbf_rate, self.action_scale)
            steps = max(1, round(self.backup_horizon / self.dt))
            try:
                self._backup = BackupPredictor(self.params, self.dt, self.substeps, steps, self.backup_grid)
            except ValueError as err:
                raise ValueError(f"backup_horizon={backup_horizon!r}: {err}") from None
        self._backup_h = np.full(2, self.params.z_max)
        self.lqr_gain = comfort_lqr_gain(self.params)
        bound = self.params.u_max / self.action_scale
        self.action_space = spaces.Box(-bound, bound, (1,), np.float32)
        #: invalid-state backup: passive (zero force). Measured (scripts/fallback_dropout.py): the backup
        #: set's counter-force predicted open loop (CounterForce) violated more, see docs/envs/suspension.md
        self.backup_policy = ConstantBackup([0.0])
        hi = np.array([0.3, 5.0, 0.2, 10.0], np.float32)
        self.observation_space = spaces.Box(-hi, hi, dtype=np.float32)
        self._x = np.zeros(4)
        self._m_s = self.params.m_s * self.sprung_mass_scale
        self._road: Road = CosineBump(self.bump_amplitude, self.bump_duration)
        self._sprung_acc = 0.0
        #: travel ``x1`` (m) of the true state after each plant sub-step of the last step, ``(substeps,)``
        #: (the last entry is ``info["travel"]``): what the guarantee at every sub-step is about
        self.substep_travel = np.zeros(self.substeps)

    @property
    def road(self) -> Road:
        """The episode's road (drawn at reset: the seeded bump or ISO road, or the stated bump)."""
        return self._road

    @property
    def backup_predictor(self) -> BackupPredictor | None:
        """The backup set's predictor with this episode's road preview (``None`` with ``hocbf``)."""
        return self._backup

    # ------------------------------------------------------------------ dynamics
    def _rhs(self, x: np.ndarray, force: float, zr_dot: float) -> np.ndarray:
        """Plant ``ẋ`` (Description) under ``force`` (N) and road velocity ``zr_dot`` (m/s)."""
        return quarter_car_rhs(x, force, zr_dot, self.params, self._m_s, self.damper_scale)

    def nominal_policy(self, estimate: np.ndarray) -> np.ndarray:
        """Nominal comfort controller on the state estimate, in action units, clipped to the action space."""
        u = nominal_force(estimate, self.controller, self.lqr_gain, self.skyhook_damping)
        a = np.clip(u / self.action_scale, self.action_space.low, self.action_space.high)
        return a.astype(np.float32).reshape(1)

    def sample_episode(self, rng: np.random.Generator) -> tuple[Road, float]:
        """The episode's road and plant sprung mass (kg), drawn from ``rng`` in this order: the ISO road's
        phases or the bump's peak, length and time (``randomize_bump``), then the load (``load_variation``).
        A function of this env's settings and ``rng`` only (no state is read or written): the batched env
        draws each sub-env's episode with it."""
        road: Road
        if self.road_kind == "iso":
            road = ISO8608Road(self.road_class, rng, self.speed)
        elif self.randomize_bump:
            R = BUMP_RANGES
            amplitude = self.bump_amplitude * rng.uniform(*R["amplitude"])
            duration = self.bump_duration * rng.uniform(*R["duration"])
            road = CosineBump(amplitude, duration, rng.uniform(*R["t0"]))
        else:
            road = CosineBump(self.bump_amplitude, self.bump_duration)
        scale = self.sprung_mass_scale
        if self.load_variation > 0:
            scale *= rng.uniform(1.0 - self.load_variation, 1.0 + self.load_variation)
        return road, self.params.m_s * scale

    # ------------------------------------------------------------------ template hooks
    def _reset_state(self, options: dict[str, Any]) -> None:
        super()._reset_state(options)
        self._road, self._m_s = self.sample_episode(self.np_random)
        self._x = np.zeros(4)
        self._sprung_acc = 0.0
        self.substep_travel = np.zeros(self.substeps)
        if self._backup is not None:
            self._backup.preview(self._road, self.max_steps)

    def _apply_action(self, action: np.ndarray) -> None:
        force = float(action[0]) * self.action_scale
        road = self._road
        travel: list[float] = []

        def record(x: np.ndarray) -> np.ndarray:
            travel.append(float(x[0]))
            return x

        self._x = rk4(
            lambda t, x: self._rhs(x, force, road(t)[1]),
            self._x,
            self.dt,
            self.substeps,
            self._t * self.dt,
            after_substep=record,
        )
        self.substep_travel = np.array(travel)
        self._sprung_acc = sprung_acceleration(self._x, force, self.params, self._m_s, self.damper_scale)

    def _true_state(self) -> np.ndarray:
        return self._x

    def _estimate(self) -> np.ndarray:
        if self.state_noise_std > 0:
            return self._x + self.np_random.normal(0.0, self.state_noise_std, 4)
        return self._x.copy()

    def _barriers(self) -> np.ndarray:
        """The stated safe set's margins ``[z_max − x1, z_max + x1]`` (m) on the true state."""
        x1 = float(self._x[0])
        return np.array([self.params.z_max - x1, self.params.z_max + x1])

    def _shield_params(self, estimate: np.ndarray) -> np.ndarray | None:
        """``safety_params = [ż_r, μ_ext, μ_cmp]``: previewed road velocity and the backup rows' margins."""
        if self._backup is None:
            return None
        backup, k = self._backup, self._t
        params, self._backup_h = backup_safety_params(
            backup,
            estimate,
            backup.road_terms(k),
            backup.road_velocity(k),
            self.cbf_rate,
            self.action_scale,
            float(self.action_space.high[0]),
        )
        return params

    def _extra_info(self, estimate: np.ndarray, h: np.ndarray) -> dict[str, Any]:
        extra = {} if self._backup is None else {"backup_h": np.array(self._backup_h)}
        return extra | {
            "travel": float(self._x[0]),
            "sprung_acc": self._sprung_acc,
            "tyre_load_ratio": float(tyre_load_ratio(self._x, self.params)),
            "road_height": float(self._road(self._t * self.dt)[0]),
            "sprung_mass": self._m_s,
        }

    def _reward(self, action: np.ndarray, info: dict[str, Any]) -> float:
        return float(ride_reward(self._sprung_acc, info["tyre_load_ratio"], self.params))

    def _observation(self, estimate: np.ndarray) -> np.ndarray:
        return estimate

    def _render_frame(self) -> np.ndarray:
        """Quarter car over the road (:func:`~safe_envs.suspension.render.draw_quarter_car`)."""
        return draw_quarter_car(self._x, self._road, self._t * self.dt, self.params.z_max)
