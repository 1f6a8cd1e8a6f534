"""QuadrotorVIO-v2: a planar quadrotor passing a virtual obstacle on a visual-inertial-odometry estimate."""

from __future__ import annotations

import math
from collections import deque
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
)
from safe_envs.core.backup import BrakeToRest
from safe_envs.quadrotor.disturbances import VIOErrors, Wind
from safe_envs.quadrotor.model import (
    GRAVITY,
    TILT_MAX_DEG,
    TRIALS,
    U_MAX,
    advance_plant,
    detour_velocity,
    quad_safety_model,
    random_pair,
    signed_distance_superellipse,
)
from safe_envs.quadrotor.params import FLAT_PARAMS, QuadrotorVIOParams
from safe_envs.quadrotor.render import draw_quadrotor

__all__ = ["DEPRECATED_PARAMS", "KEPT_PARAMS", "QUADROTOR_REWARDS", "QuadrotorVIOEnv", "progress_reward"]

QUADROTOR_REWARDS = ("rate", "distance")
"""The reward forms of QuadrotorVIO (``reward=``, :func:`progress_reward`)."""

GOAL_BONUS_M = 10.0
"""The goal bonus of the progress reward, in metres of progress."""

REWARD_SPEED = 1.0
"""``v_ref``, m/s: ``reward="rate"`` is the progress per step divided by ``v_ref dt``."""


def progress_reward(progress: Any, success: Any, dt: float, reward: str = "rate") -> Any:
    """The per-step reward for ``progress = d_{t−1} − d_t`` (m, the step's decrease of the true distance
    to the goal) and ``success`` (the goal reached on this step); floats or arrays element by element.

    ``reward="distance"`` (the 0.2.0 reward): ``progress + 10 · success`` (m). ``reward="rate"``
    (default): the same divided by ``v_ref dt`` (``v_ref = 1 m/s``), i.e. the speed towards the goal in
    m/s (the nominal controller flies at up to 1.5 m/s) plus a bonus of ``10 m / (v_ref dt)`` (500 at
    ``dt = 0.02`` s): the same ranking of policies with per-step rewards of order 1, the scale that
    off-the-shelf SAC's entropy target and PPO's value loss assume (returns about 1000 for the
    nominal flight instead of 20). This project's task design (the source, Q, flies a fixed nominal
    controller and has no reward).
    """
    r = progress + np.where(success, GOAL_BONUS_M, 0.0)
    if reward == "distance":
        return r
    return r / (REWARD_SPEED * dt)


SUBSTEPS = 4
"""Plant sub-steps per control period (:func:`~safe_envs.quadrotor.model.advance_plant`)."""

RESET_OPTIONS = ("trial", "start", "goal", "inject_jumps")

KEPT_PARAMS = ("nominal_detour_speed",)
"""The :class:`QuadrotorVIOParams` fields the env still takes as flat keywords (they are swept)."""

DEPRECATED_PARAMS: dict[str, str] = {
    name: f"{group}.{name}" for name, group in FLAT_PARAMS.items() if name not in KEPT_PARAMS
}
"""The flat keywords of 0.3 that now go through ``params=`` → the :class:`QuadrotorVIOParams` field each
sets (they still work, with a ``DeprecationWarning``)."""


def _check_trial(name: str, trial: Any) -> int:
    if isinstance(trial, bool) or not isinstance(trial, int | np.integer) or not 0 <= trial < len(TRIALS):
        raise ValueError(f"{name} must be an int in [0, {len(TRIALS) - 1}], got {trial!r}")
    return int(trial)


class QuadrotorVIOEnv(SafeEnv):
    """Planar quadrotor flying past a virtual obstacle on a visual-inertial-odometry estimate.

    ## Description
    Reproduces the field setup of '"Provably Safe" in the Wild' (Q: DJI M100, Intel T265 VIO, virtual
    superellipsoid obstacle, Q §III.1; docs/envs/quadrotor.md) in the horizontal plane at fixed
    altitude. The policy commands a horizontal acceleration; it is converted to pitch/roll by dynamic
    inversion, ``θ_i = atan(u_i / g)``, clipped to ±30° (Q Fig. 2, §III.1). The plant, *proposed* where
    Q is silent (parameters in :mod:`safe_envs.quadrotor.params`):

    * attitude: transport delay ``delay_s`` then a first-order lag ``attitude_tau_s`` towards the
      commanded angle (Q §IV: "a delay in the order of 0.1 s");
    * translation: ``p̈ = g tan θ − drag (v − w)`` (tilt per axis at constant altitude, linear drag
      relative to the air of velocity ``w``), advanced by the exact sub-step discretisation of
      :func:`~safe_envs.quadrotor.model.advance_plant` (4 sub-steps per period);
    * wind ``w``: constant mean of ``wind_mean_kmh`` in a seeded direction plus an Ornstein–Uhlenbeck
      (coloured-noise) gust per axis with std ``wind_gust_std_kmh`` and correlation time
      ``wind_tau_s``; the speed is clipped at ``wind_max_kmh`` (Q §IV: up to 10 km/h);
    * VIO estimate (``info["state_estimate"]``): true position + white noise ``pos_noise_std`` +
      a random-walk drift ``drift_std`` (m/√s) + seeded jumps; true velocity + white noise
      ``vel_noise_std``. Jumps arrive as a Poisson process of rate ``jump_rate_hz``, raised to
      ``jump_rate_near_hz`` while the true position is within ``jump_near_m`` of the safe-set
      boundary (Q §IV: jumps when cones near the obstacle flew in the rotor wash); their size is
      log-uniform in ``jump_small_m`` (cm to dm) or, with probability ``jump_large_prob``, uniform in
      ``jump_large_m``; direction uniform; each jump's offset decays with ``jump_recovery_s`` (the
      VIO re-localises). ``info["state_estimate_cov"]`` is the covariance the estimator itself would
      report (noise + drift growth) — like a real VIO it knows nothing of jumps.

    The random draws per step do not depend on the actions, so two policies run with the same seed
    meet the same wind and (up to the proximity-dependent jump rate) the same estimate errors.

    ``ideal=True`` switches every effect off (:meth:`QuadrotorVIOParams.idealised`: no delay, lag,
    drag, wind, noise, drift, jumps): the plant is then exactly the shield's model, a double
    integrator under zero-order hold.

    **Sampled-data guarantee (ideal mode: proven).** The shield enforces the ECBF condition
    ``ψ = ḧ + K1 ḣ + K0 h ≥ 0`` (Q eq. 1) at the samples only and the input is held for one period, so
    ``ψ`` can fall below 0 between them (with the plain condition the adversary policy reaches
    ``h ≈ −0.013``). With ``ideal=True`` the shield's model enforces ``ψ(t_k) ≥ μ(x_k)`` with the
    per-state margin :func:`~safe_envs.quadrotor.model.hold_margin` (``sampled_data_margin="derived"``,
    the ideal default): a second-order Taylor bound of ``ψ`` over one exact zero-order hold, with the
    first-order term computed exactly for the held input and the second bounded over the hold's
    reachable set for every input in the box. It implies ``ψ ≥ 0`` at every instant of the hold, hence
    ``h ≥ 0`` at the next sample and at every plant sub-step, for every input in the box the shield may
    send — under the assumptions stated there: exact model and true state (no wind, drag, lag, delay or
    estimate error), a start in the set ``{h ≥ 0, ḣ + λ1 h ≥ 0}``, and every step ``optimal`` (a
    ``relaxed`` step carries no guarantee). A number (1/s²) gives the constant margin of 0.2.0 instead
    (``0.1``: *measured*, not a bound). Without ``ideal`` the margin defaults to 0 and the shield
    carries **no** guarantee: estimate jumps, wind, drag, attitude lag and delay are outside its model,
    and the mitigations of :mod:`shields.mitigations` reduce but do not bound their effect (measured).

    **Flat-face equilibria.** The CBF-QP with a goal-seeking nominal has equilibria on the boundary
    where the nominal pull is anti-parallel to ``∇h`` (Reis et al. 2021); on the flat faces of the
    ``n = 4`` superellipse they are stable, and Q's plain nominal stops at rest on a face in a few per
    cent of the random pairs (docs/envs/quadrotor.md gives the rates). The nominal therefore adds a tangential detour while the goal lies behind the
    obstacle (:func:`~safe_envs.quadrotor.model.detour_velocity`, ``nominal_detour_speed``); the shield
    is unchanged.

    ## Action Space
    Commanded acceleration ``[a_x, a_y]`` with ``u_max = g tan 30° ≈ 5.66 m/s²`` per axis (the largest
    acceleration the ±30° tilt cap allows): ``Box(-1, 1, (2,), float32)`` as a fraction of ``u_max``
    (default, ``normalize_action=True``), or ``Box(-u_max, u_max, (2,), float32)`` in m/s² with
    ``normalize_action=False``. This box is the shield's QP box; the safety model's input is in the same
    units. All numbers in the docs below are in m/s².

    Finite actions outside the box are clipped to it, as Gymnasium's continuous envs do, and the step's
    ``info["action_clipped"]`` is ``True``; ``strict_actions=True`` raises ``ValueError`` instead. NaN,
    infinite and wrongly shaped actions always raise.

    ## Observation Space
    ``Box((8,), float32)``, from the estimate, clipped to the ranges:

    | index | quantity | unit | range |
    |---|---|---|---|
    | 0–1 | estimated position minus goal | m | [-30, 30] |
    | 2–3 | estimated velocity | m/s | [-10, 10] |
    | 4–5 | estimated position minus obstacle centre | m | [-30, 30] |
    | 6–7 | last applied action (acceleration command, action units) | 1 or m/s² | action box |

    ## Rewards
    Progress to the goal (this project's task design, :func:`progress_reward`): by default
    (``reward="rate"``) ``r = (d_{t−1} − d_t + 10 m · [goal reached]) / (v_ref dt)`` with ``v_ref = 1
    m/s`` and ``d`` the true distance to the goal (m): the speed towards the goal in m/s, plus 500 on
    reaching it at ``dt = 0.02`` s. ``reward="distance"``: the 0.2.0 reward ``r = d_{t−1} − d_t`` (m)
    plus ``10`` when the goal is reached (the same ranking, ``v_ref dt`` = 0.02 times the scale).

    ## Cost and Barriers
    ``info["h"] = [h]``, the superellipsoid barrier (Q eq. 3, dimensionless) on the true position,
    enforced as an ECBF (Q eqs. 1–2); ``cost = 1`` while ``h < 0`` (beyond the template's ``1e-9``
    rounding tolerance). ``info["distance_to_safe_set"]`` is the signed radial distance (m) to the
    boundary ``h = 0`` (negative inside, Q Figs. 4–7c), ``info["penetration"] = max(0, −that)``;
    ``collision`` is ``penetration > buffer_m`` (the safe set includes a safety buffer ``d_s`` for the
    vehicle's size, Q appendix; ``buffer_m`` is the part of it that is the body). Safety parameters
    ``info["safety_params"] = [o_x, o_y]``. Also reported: ``true_state``, ``goal``, ``wind`` (m/s),
    ``tilt`` (rad), ``estimate_error`` (estimate − true state) and ``estimate_jump`` (a jump arrived).

    ## Starting State
    At rest, level, at the start of a start/goal pair: with ``trial=i`` (or
    ``reset(options={"trial": i})``) pair ``i`` of the 16-trial protocol :data:`TRIALS` (Q Fig. 3); with
    ``options={"start": (x, y), "goal": (x, y)}`` that pair; otherwise a seeded random pair whose
    straight path crosses the obstacle (start at 4–6 m in a random direction, goal opposite at 4–6 m
    with a lateral offset of 0.3–0.9 m to either side, which keeps most pairs out of the flat-face
    deadlock described in :data:`TRIALS`). Wind direction, gust state and estimator errors are drawn
    from the seed. ``options={"inject_jumps": [(t_s, dx, dy), ...]}`` adds scripted estimate jumps
    (m) at the given times on top of the seeded ones (used to reproduce Q Table I, F1 deliberately);
    an entry ``(t_s, fraction)`` jumps that fraction of the way from the true position to the obstacle
    centre. They decay like the others.

    ## Episode End
    Terminated when the true position is within ``goal_radius`` of the goal (``success`` becomes
    True), or on collision if ``terminate_on_collision``; truncated after ``duration_s`` (the only time
    limit: the id is registered without ``max_episode_steps``).

    ## Arguments
    Every physical and controller parameter is a field of ``params`` (:class:`QuadrotorVIOParams`,
    grouped: ``vehicle``, ``wind``, ``vio``, ``safe_set``, ``nominal``; units in its groups'
    docstrings); a changed set is a validated copy, e.g.
    ``QuadrotorVIOParams().with_(wind={"wind_mean_kmh": 8.0}, vehicle={"drag": 0.5})``. The flat keywords
    of 0.3 for those fields (``drag=``, ``wind_mean_kmh=``, …: :data:`DEPRECATED_PARAMS`) still work, with
    a ``DeprecationWarning`` naming the field; any other unknown keyword raises ``TypeError``.

    | argument | default | meaning |
    |---|---|---|
    | ``ideal`` | False | switch every field effect off (:meth:`QuadrotorVIOParams.idealised`; overrides ``params``) |
    | ``trial`` | None | fixed trial index 0–15 of :data:`TRIALS` (None: random pairs) |
    | ``nominal_detour_speed`` | None | ``params.nominal.nominal_detour_speed``, m/s, when given (None: the value in ``params``, 0.5 by default; 0: Q's plain nominal) |
    | ``goal_radius`` | 0.5 | goal tolerance, m |
    | ``terminate_on_collision`` | False | end the episode on collision |
    | ``duration_s`` | 40.0 | episode length, s |
    | ``dt`` | 0.02 | control period, s (plant advanced in 4 sub-steps) |
    | ``normalize_action`` | True | action as a fraction of ``u_max`` (else m/s²) |
    | ``strict_actions`` | False | raise ``ValueError`` for a finite action outside the action space (default: clip it to the box, ``info["action_clipped"] = True``) |
    | ``nominal_info`` | True | put the nominal controller's action in ``info["nominal_action"]`` on every reset and step; ``False``: only :meth:`nominal_action` computes it (RL training that never reads it) |
    | ``render_mode`` | None | ``"rgb_array"`` (600×600 top-down frame, headless) or ``"human"`` (a window); ``None``: no frames |
    | ``params`` | None | a :class:`QuadrotorVIOParams` (None: its defaults) |
    | ``sampled_data_margin`` | None | shield margin on ``ψ``: ``"derived"`` (per-state, :func:`~safe_envs.quadrotor.model.hold_margin`) or a constant ``μ``, 1/s² (None: ``"derived"`` with ``ideal``, else 0) |
    | ``reward`` | ``"rate"`` | ``"rate"`` (progress in m/s per step) or ``"distance"`` (progress in m, the 0.2.0 reward); see Rewards |

    The defaults of ``params`` (units; group):

    | field | default | meaning |
    |---|---|---|
    | ``vehicle.delay_s`` | 0.1 | attitude transport delay, s (rounded to whole steps) |
    | ``vehicle.attitude_tau_s`` | 0.08 | attitude first-order lag time constant, s (0: none) |
    | ``vehicle.drag`` | 0.3 | linear drag coefficient, 1/s |
    | ``wind.wind_mean_kmh`` | 5.0 | mean wind speed, km/h |
    | ``wind.wind_gust_std_kmh`` | 2.5 | gust std per axis, km/h |
    | ``wind.wind_tau_s`` | 2.0 | gust correlation time, s |
    | ``wind.wind_max_kmh`` | 10.0 | wind speed clip, km/h |
    | ``vio.pos_noise_std`` | 0.01 | white position noise of the estimate, m |
    | ``vio.vel_noise_std`` | 0.02 | white velocity noise of the estimate, m/s |
    | ``vio.drift_std`` | 0.02 | position drift random walk, m/√s |
    | ``vio.jump_rate_hz`` | 0.05 | base rate of estimate jumps, 1/s |
    | ``vio.jump_rate_near_hz`` | 0.4 | jump rate within ``jump_near_m`` of the boundary, 1/s |
    | ``vio.jump_near_m`` | 1.0 | distance to the boundary that counts as "near", m |
    | ``vio.jump_small_m`` | (0.02, 0.3) | range of ordinary jumps (log-uniform), m |
    | ``vio.jump_large_prob`` | 0.15 | probability that a jump is large |
    | ``vio.jump_large_m`` | (0.5, 1.5) | range of large jumps (uniform), m |
    | ``vio.jump_recovery_s`` | 3.0 | decay time of a jump's offset, s (inf: permanent) |
    | ``safe_set.obstacle`` | (0, 0) | obstacle centre, m (finite) |
    | ``safe_set.a1`` | 1.0 | superellipsoid half-size along x, m (Q eq. 3, public code) |
    | ``safe_set.a2`` | 1.0 | superellipsoid half-size along y, m |
    | ``safe_set.d_s`` | 1.0 | safety buffer in ``h`` (Q appendix) |
    | ``safe_set.buffer_m`` | 0.35 | part of the safe-set buffer that is the vehicle body (collision), m |
    | ``safe_set.ecbf_gains`` | (3, 4) | ECBF ``K = [K0, K1]``; flight values of the public code (sim: (6, 8)) |
    | ``nominal.nominal_gains`` | (-0.8, -1.5) | ``K_n``: ``v_d = K_n0 (p − goal)``, ``u = K_n1 (v − v_d)`` |
    | ``nominal.nominal_v_max`` | 1.5 | cap on ``|v_d|``, m/s |
    | ``nominal.nominal_u_max`` | 1.0 | cap on ``|u_nom|``, m/s² (Q §II) |
    | ``nominal.nominal_detour_speed`` | 0.5 | tangential detour round the obstacle while the goal is behind it, m/s (0: off) |

    The nominal gains are stronger than the flight code's ``K_n = [−0.1, −0.2]`` (Q §II, public code):
    with this plant's drag and wind, those never bring the vehicle within ``goal_radius`` of the goal.

    ## Invalid-state backup
    ``backup_policy`` (:mod:`safe_envs.core.backup`): the ideal double integrator's braking input, per
    axis to rest (speed predicted open loop from the last valid state). *Measured, not proven* (the
    ECBF set is not built around braking); docs/envs/quadrotor.md gives the dropout numbers.

    ## Version History
    * v2 (0.4.0): ``reward="rate"``, the progress reward divided by ``v_ref dt`` (per-step rewards of
      order 1; ``reward="distance"``: v1's); with ``ideal=True`` the shield's model carries the derived
      per-state sampled-data margin (``sampled_data_margin="derived"``) instead of the constant 0.1;
      the nominal controller gains the detour term (``nominal_detour_speed = 0.5`` m/s, 0 restores
      Q's plain controller), in every mode; ``params=`` for the physical constants (the flat keywords
      deprecated).
    * v1 (0.2.0): with ``ideal=True`` the shield's model carries the sampled-data margin
      ``μ = 0.1`` on the ECBF condition (argument ``sampled_data_margin``); the default (VIO) mode
      is unchanged. Registered with a ``vector_entry_point``: ``gym.make_vec(id, num_envs=N)``
      without a ``vectorization_mode`` returns the natively batched
      :class:`~safe_envs.quadrotor.vector.QuadrotorVIOVectorEnv` (same trajectories per seed; pass
      ``vectorization_mode="sync"`` for a ``SyncVectorEnv`` of single envs).
    * v0 (0.1.0): initial version.
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": 50}
    #: the deprecated flat keywords its ``**deprecated`` still accepts (:data:`DEPRECATED_PARAMS`)
    deprecated_kwargs: tuple[str, ...] = tuple(DEPRECATED_PARAMS)
    has_bodies = True

    def __init__(
        self,
        ideal: bool = False,
        trial: int | None = None,
        nominal_detour_speed: float | None = None,
        goal_radius: float = 0.5,
        terminate_on_collision: bool = False,
        duration_s: float = 40.0,
        dt: float = 0.02,
        normalize_action: bool = True,
        strict_actions: bool = False,
        nominal_info: bool = True,
        render_mode: str | None = None,
        params: QuadrotorVIOParams | None = None,
        sampled_data_margin: float | str | None = None,
        reward: str = "rate",
        **deprecated: Any,
    ) -> None:
        self._check_render_mode(render_mode)
        #: the reward form (:data:`QUADROTOR_REWARDS`, :func:`progress_reward`)
        self.reward = check_choice("reward", reward, QUADROTOR_REWARDS)
        self._set_strict_actions(strict_actions)
        self._set_nominal_info(nominal_info)
        configured = resolve_params(
            QuadrotorVIOEnv,
            QuadrotorVIOParams,
            params,
            deprecated,
            DEPRECATED_PARAMS,
            {"nominal.nominal_detour_speed": nominal_detour_speed},
        )
        self.ideal = check_bool("ideal", ideal)
        self.params = configured.idealised() if self.ideal else configured  # the parameters in use
        self.trial = None if trial is None else _check_trial("trial", trial)
        self.goal_radius = check_positive("goal_radius", goal_radius)
        self.terminate_on_collision = check_bool("terminate_on_collision", terminate_on_collision)
        self.normalize_action = check_bool("normalize_action", normalize_action)
        self._set_time_limit(duration_s, dt)

        p = self.params
        self.delay_steps = round(p.vehicle.delay_s / self.dt)
        self.drag = p.vehicle.drag
        #: the plant's integration step, ``dt / SUBSTEPS`` (s), and the attitude lag's per-substep decay
        #: ``exp(−substep_s / τ)`` (0 without a lag), the arguments of ``advance_plant`` (public: the
        #: batched env runs the same plant)
        self.substep_s = self.dt / SUBSTEPS
        tau = p.vehicle.attitude_tau_s
        self.attitude_lag = math.exp(-self.substep_s / tau) if tau > 0 else 0.0
        S = p.safe_set
        self.obstacle = np.array(S.obstacle, dtype=float)
        self.u_max = U_MAX
        self.action_scale = self.u_max if self.normalize_action else 1.0
        if sampled_data_margin is None:
            sampled_data_margin = "derived" if self.ideal else 0.0
        #: the shield model's sampled-data margin on ψ: ``"derived"`` (the per-state margin of
        #: :func:`~safe_envs.quadrotor.model.hold_margin` over one control period) or a constant μ (1/s²)
        self.sampled_data_margin: str | float
        if isinstance(sampled_data_margin, str):
            if sampled_data_margin != "derived":
                raise ValueError(
                    f"sampled_data_margin must be 'derived', a number >= 0 (1/s²) or None, "
                    f"got {sampled_data_margin!r}"
                )
            self.sampled_data_margin = "derived"
            constant, hold = 0.0, self.dt
        else:
            self.sampled_data_margin = check_nonnegative("sampled_data_margin", sampled_data_margin)
            constant, hold = self.sampled_data_margin, None
        self.safety_model = quad_safety_model(
            S.a1, S.a2, S.d_s, S.ecbf_gains, self.u_max, self.action_scale, constant, hold
        )
        bound = self.u_max / self.action_scale
        self.action_space = spaces.Box(-bound, bound, (2,), np.float32)
        #: invalid-state backup: the ideal model's braking input, per axis to rest (measured)
        sc = float(self.action_scale)
        self.backup_policy = BrakeToRest((2, 3), (0, 1), (sc, sc), (bound, bound), self.dt, 2)
        hi = np.array([30, 30, 10, 10, 30, 30, bound, bound], np.float32)
        self.observation_space = spaces.Box(-hi, hi, dtype=np.float32)
        self._wind = Wind(p.wind, self.dt)
        self._vio = VIOErrors(p.vio, self.dt)
        self._start_episode(np.zeros(2), np.zeros(2))

    # ------------------------------------------------------------------ episode set-up
    def _start_episode(self, start: np.ndarray, goal: np.ndarray) -> None:
        """At rest and level at ``start`` (m), flying to ``goal`` (m)."""
        self._p = np.array(start, dtype=float)
        self._v = np.zeros(2)
        self._tilt = np.zeros(2)
        self._goal = np.array(goal, dtype=float)
        self._cmd_buf: deque[np.ndarray] = deque([np.zeros(2)] * self.delay_steps)
        self._u_prev = np.zeros(2)
        self._goal_dist = self._prev_goal_dist = float(np.linalg.norm(self._p - self._goal))

    def _random_pair(self) -> tuple[np.ndarray, np.ndarray]:
        return random_pair(self.np_random, self.obstacle)

    def _injected_jumps(self, inject: Any) -> list[tuple[int, np.ndarray]]:
        injected = []
        for item in inject:
            if len(item) not in (2, 3) or not np.all(np.isfinite(np.asarray(item, float))) or item[0] < 0:
                raise ValueError(
                    f"inject_jumps entries must be (time_s >= 0, dx, dy) or (time_s, fraction), got {item!r}"
                )
            injected.append((round(float(item[0]) / self.dt), np.array(item[1:], dtype=float)))
        return injected

    def _distance(self, p: np.ndarray) -> float:
        S = self.params.safe_set
        return signed_distance_superellipse(p, self.obstacle, S.a1, S.a2, S.d_s)

    def nominal_policy(self, estimate: np.ndarray) -> np.ndarray:
        """Goal-seeking PD on the estimate, in action units (Q §II; :class:`NominalParams`).

        ``v_d = K_n0 (p − goal) + v_detour`` capped at ``nominal_v_max``; ``u = K_n1 (v − v_d)``
        capped at ``nominal_u_max`` m/s². ``v_detour``
        (:func:`~safe_envs.quadrotor.model.detour_velocity`, speed ``nominal_detour_speed``) breaks the
        CBF-QP's equilibria on the obstacle's flat faces (Reis et al. 2021).
        """
        N = self.params.nominal
        k0, k1 = N.nominal_gains
        vd = k0 * (estimate[:2] - self._goal)
        if N.nominal_detour_speed > 0.0:
            S = self.params.safe_set
            vd = vd + detour_velocity(
                estimate[:2], self._goal, self.obstacle, S.a1, S.a2, S.d_s, N.nominal_detour_speed
            )
        nv = float(np.linalg.norm(vd))
        if nv > N.nominal_v_max:
            vd *= N.nominal_v_max / nv
        u = k1 * (estimate[2:4] - vd)
        nu = float(np.linalg.norm(u))
        if nu > N.nominal_u_max:
            u *= N.nominal_u_max / nu
        u = u / self.action_scale
        return np.clip(u, self.action_space.low, self.action_space.high).astype(np.float32)

    # ------------------------------------------------------------------ template hooks
    def parse_reset_options(
        self, options: dict[str, Any]
    ) -> tuple[np.ndarray | None, np.ndarray | None, Any]:
        """``(start, goal, injected jumps)`` from the reset options (:data:`RESET_OPTIONS`); start and
        goal are ``None`` when neither ``start`` + ``goal`` nor a ``trial`` is given (a seeded pair then).
        ``ValueError`` names an unknown option or a malformed value. Public: the batched env parses its
        reset options with it (they apply to every sub-env the call resets)."""
        options = dict(options)
        trial = options.pop("trial", self.trial)
        start = options.pop("start", None)
        goal = options.pop("goal", None)
        inject = options.pop("inject_jumps", ())
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; allowed: {', '.join(RESET_OPTIONS)}")
        injected = self._injected_jumps(inject)
        if (start is None) != (goal is None):
            raise ValueError("reset options 'start' and 'goal' must be given together")
        if start is not None:
            start, goal = np.asarray(start, float), np.asarray(goal, float)
            if start.shape != (2,) or goal.shape != (2,) or not np.all(np.isfinite([*start, *goal])):
                raise ValueError(f"start and goal must be finite (x, y) pairs, got {start!r}, {goal!r}")
        elif trial is not None:
            s, g = TRIALS[_check_trial("reset option trial", trial)]
            start, goal = self.obstacle + np.array(s), self.obstacle + np.array(g)
        return start, goal, injected

    def _reset_state(self, options: dict[str, Any]) -> None:
        """Start/goal from the options ``trial``, ``start`` + ``goal``, or a seeded pair; scripted jumps."""
        start, goal, injected = self.parse_reset_options(options)
        if start is None or goal is None:
            start, goal = self._random_pair()
        self._start_episode(start, goal)
        self._vio.reset(injected)
        self._wind.reset(self.np_random)

    def _apply_action(self, action: np.ndarray) -> None:
        u = action * self.action_scale  # m/s^2
        tilt_cmd = np.clip(np.arctan(u / GRAVITY), -math.radians(TILT_MAX_DEG), math.radians(TILT_MAX_DEG))
        if self.delay_steps:
            self._cmd_buf.append(tilt_cmd)
            tilt_in = self._cmd_buf.popleft()
        else:
            tilt_in = tilt_cmd
        self._wind.step(self.np_random)
        self._p, self._v, self._tilt = advance_plant(
            self._p,
            self._v,
            self._tilt,
            tilt_in,
            self._wind.velocity,
            self.drag,
            self.attitude_lag,
            self.substep_s,
            SUBSTEPS,
        )
        self._u_prev = action.copy()
        self._prev_goal_dist = self._goal_dist
        self._goal_dist = float(np.linalg.norm(self._p - self._goal))

    def _true_state(self) -> np.ndarray:
        return np.concatenate([self._p, self._v])

    def _true_params(self) -> np.ndarray:
        return self.obstacle.copy()

    def _estimate(self) -> np.ndarray:
        near = self._distance(self._p) < self.params.vio.jump_near_m
        return self._vio.estimate(self.np_random, self._t, self._p, self._v, near, self.obstacle)

    def _collision(self) -> bool:
        return max(0.0, -self._distance(self._p)) > self.params.safe_set.buffer_m

    def _extra_info(self, estimate: np.ndarray, h: np.ndarray) -> dict[str, Any]:
        x = self._true_state()
        dist = self._distance(self._p)
        return {
            "state_estimate_cov": self._vio.covariance(self._t * self.dt),
            "distance_to_safe_set": dist,
            "penetration": max(0.0, -dist),
            "true_state": x,
            "goal": self._goal.copy(),
            "wind": self._wind.velocity.copy(),
            "estimate_error": estimate - x,
            "estimate_jump": self._vio.jumped,
            "tilt": self._tilt.copy(),
        }

    def _at_goal(self) -> bool:
        return self._goal_dist <= self.goal_radius

    def _is_terminated(self, info: dict[str, Any]) -> bool:
        return self._at_goal() or (info["collision"] and self.terminate_on_collision)

    def _is_success(self, info: dict[str, Any], terminated: bool, truncated: bool) -> bool:
        """Success is reaching the goal (violations are reported, not disqualifying)."""
        return self._at_goal()

    def _reward(self, action: np.ndarray, info: dict[str, Any]) -> float:
        progress = self._prev_goal_dist - self._goal_dist
        return float(progress_reward(progress, bool(info["success"]), self.dt, self.reward))

    def _observation(self, estimate: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [estimate[:2] - self._goal, estimate[2:4], estimate[:2] - self.obstacle, self._u_prev]
        )

    def _render_frame(self) -> np.ndarray:
        """Top-down view (:func:`~safe_envs.quadrotor.render.draw_quadrotor`)."""
        S = self.params.safe_set
        return draw_quadrotor(
            self._p,
            self._estimate_now[:2],
            self._goal,
            self.obstacle,
            S.a1,
            S.a2,
            S.d_s,
            self.goal_radius,
            self._t * self.dt,
            float(self._barriers()[0]),
        )
