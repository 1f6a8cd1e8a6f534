"""``ACC-v2``: adaptive cruise control behind one lead car (Ames et al. 2014 benchmark; ``docs/envs/acc.md``)."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from safe_envs.acc.control import CLF_RATE, clf_action
from safe_envs.acc.model import acc_lead_model, acc_safety_model, ego_accel_bound, sampled_data_margin
from safe_envs.acc.params import ACCParams
from safe_envs.acc.plant import LEAD_ACCEL_RANGE, lead_acceleration, plant_step
from safe_envs.acc.render import draw_acc
from safe_envs.acc.state import (
    NO_EVENT,
    ACCState,
    LeadEvents,
    draw_lead_events,
    lead_accel_lower_bound,
    lead_command,
    noisy_estimate,
    sample_start,
)
from safe_envs.core import (
    RENDER_MODES,
    SafeEnv,
    check_bool,
    check_choice,
    check_nonnegative,
    check_positive,
    true_barriers,
)
from safe_envs.core.backup import ConstantBackup

__all__ = ["ACC_REWARDS", "ACCEnv", "tracking_reward"]


ACC_MAX_DT = 0.5
"""The longest control period ACC accepts, s: the plant takes one RK4 step per period and the speed is
clipped at 0 only at its end, and a period must stay short next to the 1.8 s time headway ``T_h`` the
barriers defend (the benchmark's period is 0.02 s)."""

ACC_MAX_NOISE_STD = 100.0
"""The largest ``state_noise_std`` ACC accepts (m, m/s): beyond it the estimate carries no information
on the headway (a few metres) the shield defends."""


ACC_REWARDS = ("follow", "source")
"""The reward forms of ACC (``reward=``): ``"follow"`` (default, the RL task) and ``"source"`` (the
benchmark's speed tracking), :func:`tracking_reward`."""


def tracking_reward(
    v: Any, action: Any, action_scale: float, params: ACCParams, z: Any = None, reward: str = "follow"
) -> Any:
    """The per-step reward for speed ``v`` (m/s), gap ``z`` (m) and action ``action`` (``u = action ·
    action_scale`` N); floats or arrays (the batched env), element by element the same.

    ``reward="source"``: ``1 − ((v − v_d)/v_d)² − 0.01 (u/u_max)²``, speed tracking with a small effort
    cost (the CLF objective ``V = (v − v_d)²`` of Ames et al. 2014, normalised).

    ``reward="follow"`` (this project's task design): ``(1 − s)(1 − g) − 0.01 (u/u_max)²`` with the
    speed error ``s = min(1, ((v − v_d)/v_d)²)`` and the following error ``g = min(1, max(0, z/max(v, 1
    m/s) − T_h)/T_h)``, the time gap beyond the headway ``T_h`` in units of ``T_h`` (0 at the headway,
    1 from ``2 T_h`` on). The source reward is maximised by spending the gap slowly (a random policy that
    keeps its start speed scores as well as the nominal controller under the shield); ``g`` rewards
    closing up to the safe headway and following there, the time-headway objective of ACC (Ames et
    al. 2014 §II; a headway-shaped efficiency term as in Zhu et al. 2020, *Safe, efficient, and
    comfortable velocity control based on reinforcement learning for autonomous driving*). Both lie in
    ``[−0.01, 1]`` per step, so ending an episode early (a crash) never pays.
    """
    a_frac = action * action_scale / params.u_max
    if reward == "source":
        return 1.0 - ((v - params.vd) / params.vd) ** 2 - 0.01 * a_frac**2
    if z is None:
        raise ValueError("tracking_reward(reward='follow') needs the gap z (m), got z=None")
    if v.__class__ is float and z.__class__ is float:  # the single env: np.minimum/np.maximum's values
        # on floats (NaN propagates as through the ufuncs), without a ufunc call per term
        q = ((v - params.vd) / params.vd) ** 2
        s = 1.0 if q > 1.0 else q
        w = z / (1.0 if v < 1.0 else v) - params.T_h
        r = (0.0 if w < 0.0 else w) / params.T_h
        g = 1.0 if r > 1.0 else r
        return (1.0 - s) * (1.0 - g) - 0.01 * a_frac**2
    s = np.minimum(1.0, ((v - params.vd) / params.vd) ** 2)
    g = np.minimum(1.0, np.maximum(0.0, z / np.maximum(v, 1.0) - params.T_h) / params.T_h)
    return (1.0 - s) * (1.0 - g) - 0.01 * a_frac**2


class ACCEnv(SafeEnv):
    """Adaptive cruise control: follow a lead car without closing the safe headway.

    ## Description
    The ego car (point mass, rolling and aerodynamic resistance ``F_r = f0 + f1 v + f2 v²``) drives
    behind a lead car on a straight road (Ames et al. 2014; values of CBF-CLF-Helper,
    :class:`~safe_envs.acc.ACCParams`; the ACC application of T ch. 5, whose GP-based high-order CBFs
    learn the model mismatch that ``mass_scale``/``friction_scale`` create). It wants to cruise at ``v_d = 24 m/s``, but the lead drives at
    ``v0 = 14 m/s`` (or follows a seeded speed profile), so tracking the desired speed alone ends in a
    crash: the nominal controller, the closed-form min-norm CLF-QP for ``V = (v − v_d)²`` with rate 5
    (:func:`~safe_envs.acc.clf_force`), needs a shield.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: wheel force as a fraction of ``0.3 m g`` (``u = 4855.95 N · a``);
    with ``normalize_action=False`` the action is the force itself in newtons, ``|u| ≤ 4855.95 N``.

    Finite actions outside the box are clipped to it, as Gymnasium's continuous envs do, and the step's
    ``info["action_clipped"]`` is ``True``; ``strict_actions=True`` raises ``ValueError`` instead. NaN,
    infinite and wrongly shaped actions always raise.

    ## Observation Space
    ``Box((3,), float32)``: ``[v (m/s), z (m), v_lead (m/s)]`` from the state estimate.

    | index | quantity | unit | range |
    |---|---|---|---|
    | 0 | ego speed ``v`` | m/s | [0, 60] |
    | 1 | gap to the lead ``z`` | m | [-100, 2000] |
    | 2 | lead speed ``v_lead`` | m/s | [0, 60] |

    Values are clipped to these ranges.

    ## Rewards
    Default (``reward="follow"``, the RL task): ``r = (1 − s)(1 − g) − 0.01 (u/u_max)²`` per step with
    the speed error ``s = min(1, ((v − v_d)/v_d)²)`` and the following error ``g = min(1, max(0,
    z/max(v, 1 m/s) − T_h)/T_h)`` (the time gap beyond the headway, in units of ``T_h``): cruise at
    ``v_d`` and, behind a slower lead, close up to the safe headway and follow there. ``reward="source"``:
    the benchmark's ``r = 1 − ((v − v_d)/v_d)² − 0.01 (u/u_max)²`` (speed tracking with a small effort
    cost), which a random policy that keeps its start speed maximises as well as the nominal controller
    (:func:`tracking_reward`; the audit in docs/rl_benchmark.md). Both lie in ``[−0.01, 1]`` per step, so
    ending the episode early (a crash) never pays.

    ## Cost and Barriers
    ``info["h"]`` holds the selected barriers on the true state (default ``("headway", "braking")``,
    m): ``headway`` ``z − T_h v``; ``braking`` ``z − T_h v − (v_lead − v)²/(2 c_d g)`` with the
    constant lead (the symmetric form of Ames et al. 2014, :func:`~safe_envs.acc.acc_safety_model`)
    and the one-sided ``z − T_h v − max(0, v − v_lead)²/(2 c_d g)`` with the random lead
    (:func:`~safe_envs.acc.acc_lead_model`); optionally ``gap`` ``z − z_min`` (relative degree 2).
    ``cost = 1`` when any is below ``−1e-9`` m (the template's tolerance: rounding on the boundary is
    not a violation). ``collision`` is ``z ≤ 0``. ``info["lead_speed"]``, ``info["lead_accel"]`` (the
    lead's acceleration over the last period, m/s²).

    ## Shield Model and Guarantee
    *Constant lead*: ``x = [p, v, z]``, ``safety_params = [v_lead]``, ``ż = v_lead − v − μ``
    (:func:`~safe_envs.acc.acc_safety_model`), the barriers as reported. With ``v̇_L = 0`` the model
    is exact, so Ames et al.'s form is kept; its set is control invariant (full braking gives
    ``ḣ ≥ T_h c_d g − μ > 0`` while closing).

    *Random lead*: the lead brakes at up to ``b_L = 3`` m/s², harder than the ego's ``c_d g = 2.94``
    m/s², and its acceleration jumps without warning. The model (:func:`~safe_envs.acc.acc_lead_model`)
    has the measured lead speed as a state, ``x = [p, v, z, v_lead]`` (``state_estimate``), and
    ``safety_params = [â_L, μ]``: ``â_L = −b_L``, the lower bound on the lead's acceleration over the
    coming period (``lead_jerk_bound=J``: ``max(a_L − J dt, −b_L)`` from the measured ``a_L``, an
    assumption on ``J`` the random profile breaks). The braking set is not control invariant
    against a lead braking at ``b_L`` (closing faster than 5.2 m/s, full braking no longer keeps
    ``h``); the shield therefore defends the smaller set ``stopping = z − T_h v − v²/(2 c_d g) +
    v_lead²/(2 b_L) ≥ 0`` (room to stop behind a lead that brakes to a stop at ``b_L``) together
    with ``headway``, which lies inside ``braking ≥ 0``: the shield's barriers (``shield_h``) are
    ``("headway", "stopping")`` where ``info["h"]`` reports ``("headway", "braking")``. Random starts
    are drawn inside the defended set.

    Both: ``μ`` (m/s, ``sampled_data``) is the sampled-data margin for the force held over ``dt``
    (:func:`~safe_envs.acc.sampled_data_margin` with the continuous plant, ego ``|v̇| ≤ 3.67``
    m/s²): 0.082 m/s (constant), 0.218 m/s (random) at ``dt = 0.02`` s.

    **Guarantee (proven).** Under the CBF-QP shield, from a start in the defended set, ``h(t) ≥ (1 −
    α t) h_k ≥ 0`` over every held period (at every sample and between samples) for every barrier
    the shield defends, hence for the reported ``headway`` and ``braking`` (no violation, no
    collision), whatever action in the box is requested and held — provided (i) the model is exact
    (``mass_scale = friction_scale = 1``, ``state_noise_std = 0``: the true state), (ii) the lead's
    acceleration stays in ``[−b_L, 1.5]`` m/s² and at least ``â_L`` over each period (any jerk with
    ``â_L = −b_L``), (iii) ``v ≤ 60`` m/s, ``α dt ≤ 1`` (refused otherwise) and ``α = cbf_rate ≥
    2 b_L/(T_h c_d g − μ) ≈ 1.2/s`` (``b_L = c_d g`` for the constant lead), (iv) ``c_d ≤ u_max_g``
    (full braking decelerates at least ``c_d g``). *Measured, not proven*: that the plant's one RK4
    step per period stays within the margin's slack of the exact flow (the least slack near the
    boundary, 0.59 mm constant / 3.2 mm random lead, ``tests/safe_envs/test_acc.py``), and that the
    ego stays below 60 m/s (28.1 m/s at most under the stress policies; docs/envs/acc.md). Argument: at full braking every defended barrier's condition
    holds on the defended set (``ḣ_stopping ≥ T_h c_d g − μ > 0``, the headway's follows from
    ``stopping ≥ 0``; :func:`~safe_envs.acc.acc_lead_model`, and for the constant lead
    :func:`~safe_envs.acc.acc_safety_model`), so the QP is feasible inside the box; the margin
    ``μ`` turns the condition at the sample into ``h_{k+1} ≥ (1 − α dt) h_k`` (forward invariance
    of each set, T Thm. 3.2, and of their intersection, T Thm. 4.1; ``μ`` bounds the held input's
    residual on ``ḣ`` as in T eq. 3.40). Not covered: the ``gap`` barrier, model mismatch, noise.
    Cost: the ego follows ``μ/α`` further back (constant lead) or at ``stopping ≈ v/α`` (random
    lead: the model assumes the lead may brake at any moment).

    ## Starting State
    Lead at ``v0 = 14`` m/s. By default (``randomize_start=True``) ``v ~ U(15, 25)`` and ``z ~ U(60,
    120)``, seeded, so that evaluation episodes differ, redrawn until every reported and every defended
    barrier is ``≥ 0`` (rejection sampling: with the constant lead about 0.5 % of draws start with a
    negative braking-distance barrier, which no shield could make safe; with the random lead the
    stopping barrier rejects more of the fast, close starts). ``randomize_start=False``: the
    benchmark's fixed ``x0 = [p, v, z] = [0, 20, 100]`` whatever the seed.

    The state is explicit: :attr:`state` is an :class:`~safe_envs.acc.state.ACCState` of one sub-env (a
    copy; assigning one loads it), and the start and the lead's events are drawn by the functions of
    :mod:`safe_envs.acc.state` that the batched :class:`~safe_envs.acc.vector.ACCVectorEnv` calls too.

    ## Episode End
    Terminated on collision (``z ≤ 0``, if ``terminate_on_collision``); truncated after ``duration_s``
    (default 20 s = 1000 steps of 0.02 s). ``success`` becomes ``True`` on the last step of an
    episode that ran its full duration without any violation.

    ## Arguments
    | argument | default | meaning |
    |---|---|---|
    | ``lead_profile`` | ``"constant"`` | ``"constant"`` (v0 = 14 m/s) or ``"random"`` (seeded braking/accelerating events) |
    | ``barriers`` | ``("headway", "braking")`` | subset of ``("headway", "braking", "gap")`` |
    | ``cbf_rate`` | 5.0 | class-K rate of the relative-degree-1 barriers, 1/s (``cbf_rate · dt ≤ 1``) |
    | ``gap_gains`` | (1.0, 1.0) | cascade gains of the gap barrier, 1/s |
    | ``mass_scale`` | 1.0 | plant mass relative to the nominal model (model mismatch) |
    | ``friction_scale`` | 1.0 | plant ``f0, f1, f2`` relative to the nominal model (model mismatch) |
    | ``normalize_action`` | True | action as a fraction of the force bound, else newtons |
    | ``randomize_start`` | True | seeded initial speed and gap (``False``: the benchmark's ``[0, 20, 100]``) |
    | ``state_noise_std`` | 0.0 | std of Gaussian noise on ``[p, v, z]`` in the state estimate (m, m/s, m), in ``[0, 100]`` |
    | ``terminate_on_collision`` | True | end the episode when ``z ≤ 0`` |
    | ``duration_s`` | 20.0 | episode length, s: at least ``dt/2`` and at most ``1e7 dt`` (:data:`~safe_envs.core.env.MAX_EPISODE_STEPS` periods) |
    | ``dt`` | 0.02 | control period, s, in ``(0, 0.5]`` (:data:`ACC_MAX_DT`); the plant is integrated with RK4 over each period |
    | ``sampled_data`` | True | include the sampled-data margin ``μ`` in the shield's model (``False``: ``μ = 0``, the continuous-time condition only) |
    | ``lead_jerk_bound`` | None | assumed bound ``J`` on the lead's jerk, m/s³, for the random lead (``â_L = max(a_L − J dt, −3)``; ``None``: ``â_L = −3``, any jerk) |
    | ``strict_actions`` | False | raise ``ValueError`` for a finite action outside the action space (default: clip it to the box, ``info["action_clipped"] = True``) |
    | ``nominal_info`` | True | put the nominal controller's action in ``info["nominal_action"]`` on every reset and step; ``False``: only :meth:`nominal_action` computes it (RL training that never reads it) |
    | ``render_mode`` | None | ``"rgb_array"`` (600×200 side view, headless) or ``"human"`` (a window); ``None``: no frames |
    | ``reward`` | ``"follow"`` | ``"follow"`` (the RL task) or ``"source"`` (the benchmark's speed tracking); see Rewards |

    ## Invalid-state backup
    ``backup_policy`` (what ``CBFShield(on_invalid_state="fallback")`` applies while the estimate is
    invalid, :mod:`safe_envs.core.backup`): full brake, ``action_space.low``. Invariance is *proven* for
    the exact model: the braking barrier (constant lead) and the stopping barrier (braking lead) are
    built around full braking, and their sets are control invariant under it (Ames et al. 2014; the
    derivations in :func:`~safe_envs.acc.acc_safety_model` and :func:`~safe_envs.acc.acc_lead_model`),
    from any state where the shield last certified ``h ≥ 0``. Measured: 0 violating episodes of 10
    at full throttle with a NaN estimate from step 100, ``randomize_start=True``
    (``python -m scripts.fallback_dropout --seed 5000``; 8 of 10 with ``fallback_action="last_certified"``). ``ACCSwitching-v1`` inherits it; there a switch to ice
    during the dropout lowers the barrier itself, which no input can prevent (docs/envs/acc.md).

    ## Version History
    * v2 (0.4.0): the RL-ready defaults ``reward="follow"`` (``"source"``: the v1 speed-tracking
      reward) and ``randomize_start=True`` (``False``: v1's fixed start); the explicit state
      (:class:`~safe_envs.acc.ACCState`, a lazy lead profile). ``reward="source",
      randomize_start=False`` gives v1's trajectories.
    * v1 (0.2.0): shield model with the sampled-data margin ``μ``; with the random lead the lead's
      speed is a model state, the lead's braking bound is in the model (``safety_params = [â_L, μ]``),
      the shield defends ``("headway", "stopping")``, ``braking`` is reported one-sided, and random
      starts lie in the defended set (``sampled_data=False`` and the constant lead restore the
      previous shield exactly). Registered with a ``vector_entry_point``: ``gym.make_vec(id, N)``
      returns the natively batched :class:`~safe_envs.acc.vector.ACCVectorEnv` (the same trajectories
      per seed; ``vectorization_mode="sync"`` for a ``SyncVectorEnv``).
    * v0 (0.1.0): initial version.
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": 50}
    has_bodies = True

    def __init__(
        self,
        lead_profile: str = "constant",
        barriers: tuple[str, ...] | list[str] = ("headway", "braking"),
        cbf_rate: float = 5.0,
        gap_gains: tuple[float, float] | list[float] = (1.0, 1.0),
        mass_scale: float = 1.0,
        friction_scale: float = 1.0,
        normalize_action: bool = True,
        randomize_start: bool = True,
        state_noise_std: float = 0.0,
        terminate_on_collision: bool = True,
        duration_s: float = 20.0,
        dt: float = 0.02,
        sampled_data: bool = True,
        lead_jerk_bound: float | None = None,
        strict_actions: bool = False,
        nominal_info: bool = True,
        render_mode: str | None = None,
        reward: str = "follow",
    ) -> None:
        self._check_render_mode(render_mode)
        #: the reward form (:data:`ACC_REWARDS`, :func:`tracking_reward`)
        self.reward = check_choice("reward", reward, ACC_REWARDS)
        self._set_strict_actions(strict_actions)
        self._set_nominal_info(nominal_info)
        self.params = ACCParams()
        self.lead_profile = check_choice("lead_profile", lead_profile, ("constant", "random"))
        self.sampled_data = check_bool("sampled_data", sampled_data)
        if lead_jerk_bound is not None:
            lead_jerk_bound = check_nonnegative("lead_jerk_bound", lead_jerk_bound)
        self.lead_jerk_bound = lead_jerk_bound
        self.mass_scale = check_positive("mass_scale", mass_scale)
        self.friction_scale = check_positive("friction_scale", friction_scale)
        self.normalize_action = check_bool("normalize_action", normalize_action)
        self.randomize_start = check_bool("randomize_start", randomize_start)
        self.state_noise_std = check_nonnegative("state_noise_std", state_noise_std)
        if self.state_noise_std > ACC_MAX_NOISE_STD:
            raise ValueError(
                f"state_noise_std must be at most {ACC_MAX_NOISE_STD} (m, m/s), got {state_noise_std!r}"
            )
        if check_positive("dt", dt) > ACC_MAX_DT:
            raise ValueError(
                f"dt must be in (0, {ACC_MAX_DT}] s (one RK4 step per control period, short next to the "
                f"1.8 s time headway), got dt={dt!r}"
            )
        self.terminate_on_collision = check_bool("terminate_on_collision", terminate_on_collision)
        self._set_time_limit(duration_s, dt)
        scale = self.params.u_max if self.normalize_action else 1.0
        self.action_scale = scale
        P, rate, gains = self.params, check_positive("cbf_rate", cbf_rate), tuple(float(k) for k in gap_gains)
        if rate * self.dt > 1.0:  # h_{k+1} ≥ (1 − α dt) h_k keeps h ≥ 0 only for α dt ≤ 1
            raise ValueError(
                f"cbf_rate * dt must be at most 1 (the sampled-data guarantee h_k+1 >= (1 - cbf_rate*dt) h_k), "
                f"got cbf_rate={cbf_rate!r} with dt={dt!r}"
            )
        #: whether the shield's model has the lead's speed as a state (:func:`~safe_envs.acc.acc_lead_model`)
        self.lead_model = self._uses_lead_model()
        #: lower bound on the lead's acceleration (its braking bound ``b_L``, ≥ 0), m/s²
        self.lead_brake = -LEAD_ACCEL_RANGE[0]
        lead_max = max(-LEAD_ACCEL_RANGE[0], LEAD_ACCEL_RANGE[1]) if self.lead_model else 0.0
        #: the sampled-data margin μ (m/s) of the shield's model (:func:`~safe_envs.acc.sampled_data_margin`)
        self.sampled_data_mu = (
            sampled_data_margin(ego_accel_bound(P), P.c_d * P.g, self.dt, None, lead_max)
            if sampled_data
            else 0.0
        )
        # safety_model: what the shield defends; true_model: the barriers info["h"] reports
        if self.lead_model:  # the shield defends stopping ⊂ braking (see acc_lead_model)
            defended = tuple(dict.fromkeys("stopping" if b == "braking" else b for b in barriers))
            self.safety_model = acc_lead_model(P, defended, rate, gains, scale, self.lead_brake)
            self.true_model = acc_lead_model(P, tuple(barriers), rate, gains, scale, self.lead_brake)
        else:
            self.safety_model = acc_safety_model(
                P, tuple(barriers), rate, gains, scale, False, self.sampled_data_mu
            )
            self.true_model = self.safety_model
        bound = self.params.u_max / scale
        self.action_space = spaces.Box(-bound, bound, (1,), np.float32)
        #: invalid-state backup: full brake (the braking / stopping barriers are built around it)
        self.backup_policy = ConstantBackup([-bound])
        self.observation_space = spaces.Box(
            np.array([0.0, -100.0, 0.0], np.float32),
            np.array([60.0, 2000.0, 60.0], np.float32),
            dtype=np.float32,
        )
        # the state (ACCState, the batch of one) unpacked for the step's speed: [p, v, z], the lead's speed
        # and last acceleration, and its events as lists (one NO_EVENT slot after the last) with the
        # index of the current one
        self._x = np.zeros(3)
        self._v_lead = self.params.v0
        self._a_lead = 0.0
        self._lead_start: list[int] = [NO_EVENT]
        self._lead_end: list[int] = [NO_EVENT]
        self._lead_accel: list[float] = [0.0]
        self._event = 0
        self._action_high = float(self.action_space.high[0])

    uniform_road: ClassVar[bool] = True
    """Whether the road and the lead's bound are ACCEnv's own (one surface, an unbounded lead), so the RK4
    stages need not ask them; ``False`` for a subclass that overrides ``_road_at`` or
    ``_lead_accel_max`` (asked at every stage)."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "_road_at" in vars(cls) or "_lead_accel_max" in vars(cls):
            cls.uniform_road = False

    # ------------------------------------------------------------------ explicit state
    @property
    def state(self) -> ACCState:
        """The current state as an :class:`~safe_envs.acc.state.ACCState` of one sub-env (a copy)."""
        lead = None
        if self.lead_profile != "constant":
            lead = LeadEvents(
                np.array([self._lead_start], np.int32),
                np.array([self._lead_end], np.int32),
                np.array([self._lead_accel]),
                np.array([self._event], np.int32),
            )
        return ACCState(
            self._x[None].copy(),
            np.array([self._v_lead]),
            np.array([self._a_lead]),
            np.array([self.lead_accel_lower_bound()]),
            lead,
        )

    @state.setter
    def state(self, state: ACCState) -> None:
        if state.x.shape != (1, 3):
            raise ValueError(
                f"state must be an ACCState of one sub-env (x of shape (1, 3)), got {state.x.shape}"
            )
        self._x = np.array(state.x[0], dtype=float)
        self._v_lead, self._a_lead = float(state.v_lead[0]), float(state.a_lead[0])
        if state.lead is None:
            self._load_events(np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0))
        else:
            keep = state.lead.start[0] != NO_EVENT
            self._load_events(state.lead.start[0][keep], state.lead.end[0][keep], state.lead.accel[0][keep])
            self._event = int(state.lead.current[0])

    def _load_events(self, start: np.ndarray, end: np.ndarray, accel: np.ndarray) -> None:
        self._lead_start = [*start.tolist(), NO_EVENT]
        self._lead_end = [*end.tolist(), NO_EVENT]
        self._lead_accel = [*accel.tolist(), 0.0]
        self._event = 0

    def start_is_safe(self, x: np.ndarray) -> bool:
        """Whether the start ``x = [p, v, z]`` (lead at ``v0``, no acceleration yet) has every reported
        barrier and every barrier the shield defends ``≥ 0`` (:func:`~safe_envs.acc.state.sample_start`)."""
        a_lower = lead_accel_lower_bound(0.0, self.lead_brake, self.lead_jerk_bound, self.dt)
        return self.start_barriers_nonnegative(x, self.params.v0, a_lower)

    def start_barriers_nonnegative(self, x: np.ndarray, v_lead: float, a_lower: float) -> bool:
        """Every reported and defended barrier ``≥ 0`` at ``x = [p, v, z]``, lead speed ``v_lead`` (m/s)
        and ``â_L = a_lower`` (m/s²)."""
        if self.lead_model:
            xm, p = np.array([*x.tolist(), v_lead]), np.array([a_lower, self.sampled_data_mu])
            safe = bool(np.all(true_barriers(self.true_model, xm, p) >= 0.0))
            return safe and bool(np.all(true_barriers(self.safety_model, xm, p) >= 0))
        return bool(np.all(true_barriers(self.true_model, x, np.array([v_lead])) >= 0.0))

    # ------------------------------------------------------------------ road and controller
    def _uses_lead_model(self) -> bool:
        """Whether the shield's model carries the lead's speed as a state: for every lead that changes speed."""
        return self.lead_profile != "constant"

    def _road_at(self, position: float) -> ACCParams:
        """Constants of the road surface under the ego at ``position`` (m); one surface here."""
        return self.params

    def _lead_accel_max(self, s: Any) -> float | None:
        """Bound on the lead's acceleration at plant state ``s = (p, v, z, v_lead)`` (a sequence of
        floats; m/s²); ``None``: unbounded here."""
        return None

    def _applied_force(self, force: float) -> float:
        """The wheel force (N) the plant receives for a commanded ``force``; subclasses may saturate."""
        return force

    def _controller_road(self, estimate: np.ndarray) -> ACCParams:
        """The road constants the nominal controller assumes at ``estimate`` (the nominal model's)."""
        return self.params

    def nominal_policy(self, estimate: np.ndarray) -> np.ndarray:
        """The CLF controller (:func:`~safe_envs.acc.clf_action`, rate 5) at the estimated speed."""
        return clf_action(
            float(estimate[1]),
            self._controller_road(estimate),
            self.action_scale,
            self._action_high,
            CLF_RATE,
        )

    # ------------------------------------------------------------------ template hooks
    def _reset_state(self, options: dict[str, Any]) -> None:
        super()._reset_state(options)
        self._v_lead = self.params.v0
        self._a_lead = 0.0
        rng = self.np_random  # the start, then the lead's events (safe_envs.acc.state)
        self._x = sample_start(rng, self.randomize_start, self.start_is_safe)
        self._load_events(*draw_lead_events(rng, self.max_steps, self.lead_profile))

    def _apply_action(self, action: np.ndarray) -> None:
        force = self._applied_force(action.item(0) * self.action_scale)
        k = self._event
        a_lead, over = lead_command(self._lead_start[k], self._lead_end[k], self._lead_accel[k], self._t)
        self._event = k + over
        p, v, z = self._x.tolist()
        p, v, z, v_lead = plant_step(  # RK4 (shields.integrate.rk4's arithmetic) on the plant floats
            (p, v, z, self._v_lead),
            self.dt,
            force,
            a_lead,
            self.params,
            None,
            self.mass_scale,
            self.friction_scale,
            None if self.uniform_road else self._stage_road,
        )
        s = (p, max(v, 0.0), z, max(v_lead, 0.0))
        self._x, self._v_lead = np.array(s[:3]), s[3]
        # the lead's acceleration over the period just simulated, by the plant's own rule
        self._a_lead = float(lead_acceleration(self._v_lead, a_lead, self._lead_accel_max(s)))

    def _stage_road(self, y: tuple[float, float, float, float]) -> tuple[ACCParams, float | None]:
        """The road under the ego and the lead's bound at an RK4 stage's plant state ``y``."""
        return self._road_at(float(y[0])), self._lead_accel_max(y)

    def lead_accel_lower_bound(self) -> float:
        """``â_L`` (m/s²) now: the lead's braking bound, or ``a_L − J dt`` (at least that) for a jerk bound ``J``
        (:func:`~safe_envs.acc.state.lead_accel_lower_bound`)."""
        return float(lead_accel_lower_bound(self._a_lead, self.lead_brake, self.lead_jerk_bound, self.dt))

    def _true_state(self) -> np.ndarray:
        if self.lead_model:
            return np.array([*self._x.tolist(), self._v_lead])
        return self._x

    def _true_params(self) -> np.ndarray:
        if self.lead_model:
            return np.array([self.lead_accel_lower_bound(), self.sampled_data_mu])
        return np.array([self._v_lead])

    def _barriers(self) -> np.ndarray:
        return true_barriers(self.true_model, self._true_state(), self._true_params())

    def _estimate(self) -> np.ndarray:
        x = self._true_state()
        if self.state_noise_std > 0:
            return noisy_estimate(x, self.np_random, self.state_noise_std)
        return x.copy() if x is self._x else x

    def _collision(self) -> bool:
        return self._x.item(2) <= 0.0  # Python floats (NaN: False, as the array comparison)

    def _extra_info(self, estimate: np.ndarray, h: np.ndarray) -> dict[str, Any]:
        return {"lead_speed": self._v_lead, "lead_accel": self._a_lead}

    def _is_terminated(self, info: dict[str, Any]) -> bool:
        return bool(info["collision"] and self.terminate_on_collision)

    def _reward(self, action: np.ndarray, info: dict[str, Any]) -> float:
        _, v, z = self._x.tolist()
        return float(tracking_reward(v, action.item(0), self.action_scale, self.params, z, self.reward))

    def _observation(self, estimate: np.ndarray) -> np.ndarray:
        e = estimate.tolist()
        return np.array([e[1], e[2], self._v_lead], dtype=np.float32)

    def _road_segments(self) -> np.ndarray | None:
        """``(start, end)`` positions (m) of road segments drawn as ice; ``None``: a uniform road."""
        return None

    def _render_frame(self) -> np.ndarray:
        """Side view (:func:`~safe_envs.acc.render.draw_acc`)."""
        p, v, z = (float(c) for c in self._x)
        return draw_acc(p, v, z, self._v_lead, self.params.T_h, self._t * self.dt, self._road_segments())
