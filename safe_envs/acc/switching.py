"""``ACCSwitching-v1``: ACC over dry and icy road segments, one unswitched safety model (T ch. 6).

The road is a switching system (T §3.1.3, eq. 3.4) whose mode is the surface under the ego; the
shield's model does not switch, so its CLF and CBF constraints carry piecewise residuals (T ch. 6,
abstract and §1.2). See ``docs/envs/acc.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from safe_envs.acc.env import ACCEnv
from safe_envs.acc.model import acc_safety_model
from safe_envs.acc.params import ROAD_MODES, ACCParams
from safe_envs.acc.plant import select
from safe_envs.core import check_choice, check_nonnegative, true_barriers

__all__ = [
    "SHIELD_MODELS",
    "ACCSwitchingEnv",
    "friction_limited_force",
    "ice_ahead",
    "lead_accel_limit",
    "model_on_ice",
    "on_ice",
    "road_params",
]

SHIELD_MODELS = ("dry", "ice", "oracle", "oracle_preview")
"""The safety models ``ACCSwitching-v1`` can give the shield (see :class:`ACCSwitchingEnv`)."""


def road_params(mode: str) -> np.ndarray:
    """``[f0, f1, f2, c_d]`` of the road mode ``mode`` (``"dry"``/``"ice"``), the switching models' parameters."""
    m = ROAD_MODES[mode]
    return np.array([m.f0, m.f1, m.f2, m.c_d])


def _mode(ice: bool) -> str:
    return "ice" if ice else "dry"


def on_ice(position: Any, segments: np.ndarray) -> Any:
    """Whether ``position`` (m) lies in an ice segment ``[start, end)`` of ``segments`` ``(k, 2)``: a
    ``bool`` for a float, a bool array for an array of positions (element by element the same)."""
    p = np.asarray(position, dtype=float)[..., None]
    ice = np.any((segments[:, 0] <= p) & (p < segments[:, 1]), axis=-1)
    return bool(ice) if ice.ndim == 0 else ice


def ice_ahead(position: Any, distance: Any, segments: np.ndarray) -> Any:
    """Whether an ice segment meets ``[position, position + distance]`` (m); floats or arrays, as
    :func:`on_ice`."""
    p, end = (
        np.asarray(position, dtype=float)[..., None],
        np.asarray(position + distance, dtype=float)[..., None],
    )
    ice = np.any((segments[:, 0] <= end) & (p < segments[:, 1]), axis=-1)
    return bool(ice) if ice.ndim == 0 else ice


def model_on_ice(shield_model: str, state: Any, segments: np.ndarray, preview_s: float) -> Any:
    """Whether the shield model and the nominal use the ice constants at ``state`` ``[p, v, …]`` (``(3,)``:
    a ``bool``; ``(3, N)``, one state per column: ``(N,)``): ``"oracle"`` the surface under the ego,
    ``"oracle_preview"`` any ice on ``[p, p + max(v, 0) · preview_s]``, else the fixed model's."""
    if shield_model == "oracle":
        return on_ice(state[0], segments)
    if shield_model == "oracle_preview":
        return ice_ahead(state[0], np.maximum(state[1], 0.0) * preview_s, segments)
    ice = shield_model == "ice"
    return ice if np.ndim(state) == 1 else np.full(np.shape(state)[1:], ice)


def friction_limited_force(force: Any, ice: Any) -> tuple[Any, Any]:
    """``(applied, saturated)``: the wheel force (N) clipped to the friction limit ``u_max`` of the
    surface under the ego (``ice``), and whether the request exceeded it (beyond ``1e-6`` relative);
    floats or arrays."""
    u_mode = select(ice, ROAD_MODES["ice"].u_max, ROAD_MODES["dry"].u_max)
    saturated = abs(force) > u_mode * (1 + 1e-6)
    applied = np.clip(force, -u_mode, u_mode)
    return (float(applied), bool(saturated)) if np.ndim(applied) == 0 else (applied, saturated)


def lead_accel_limit(ego_ice: bool, lead_ice: bool) -> float:
    """The random lead's acceleration bound (m/s²): ``c_d g`` of the surface under the lead."""
    return ROAD_MODES[_mode(lead_ice)].c_d * ROAD_MODES[_mode(ego_ice)].g


class ACCSwitchingEnv(ACCEnv):
    """ACC over dry and icy road segments; the shield's model does not switch.

    ## Description
    The ACC car of ``ACC-v2`` (Ames et al. 2014: ``m = 1650 kg``, ``T_h = 1.8 s``, lead at
    ``v0 = 14 m/s``, ``x0 = [0, 20, 100]``) drives over road segments whose surface, chosen by the
    ego's position, switches the plant (the setting of T ch. 6's switching ACC;
    :data:`~safe_envs.acc.ROAD_MODES`): dry ``(f0, f1, f2) = (0.3, 15, 0.75)``, ``c_d = 0.3``,
    ``u_max = 4855.95 N``; ice ``(0.1, 5, 0.25)``, ``c_d = 0.1``, ``u_max = 1618.65 N`` (T gives no
    constants in its abstract and §1.2, the only parts of ch. 6 at hand: these follow public
    switching-ACC CBF examples, unverified against a primary source). The default layout (*proposed*) is an ice patch on
    ``[80, 400)`` m: the ego reaches it while closing in on the lead, so the braking it needs happens
    on ice, and leaves it while following.

    The shield's safety model is a single unswitched model chosen by ``shield_model``:

    * ``"dry"`` / ``"ice"`` — :func:`~safe_envs.acc.acc_safety_model` with that mode's constants
      (``safety_params = [v_lead]``; the ice model's input box is ``|a| ≤ 1/3``);
    * ``"oracle"`` — the same builder with the road constants as parameters
      (:func:`~safe_envs.acc.switching_oracle_model`), ``safety_params = [v_lead, f0, f1, f2, c_d]`` of
      the mode under the ego *now* (an unswitched model whose parameters the env switches: what a
      per-mode model would give). Its box is the dry one, ``|a| ≤ 1``. Because the per-mode braking
      barrier drops when the ego enters ice faster than the lead (see Cost and Barriers), this oracle
      still violates at a dry→ice switch: it learns of the ice only when it is on it.
    * ``"oracle_preview"`` — the same model, but with the parameters of the most slippery surface on
      ``[p, p + v · preview_s]`` ahead of the ego (a map-aware per-mode model): it slows down for the
      ice before it reaches it, so the ice barrier already holds at the switch.

    The nominal CLF controller (:func:`~safe_envs.acc.clf_action`) uses the same model's resistance
    and bound. The gap between the chosen model and the plant is the piecewise residual that the
    learning-based shields of T ch. 6 (a batch multi-output GP) must remove.

    **What the shield guarantees here: nothing of ACC-v2's kind, on purpose.** The guarantee of
    :class:`~safe_envs.acc.ACCEnv` needs an exact model; here the model's road is wrong on the other
    surface (``"dry"`` on ice assumes 3× the braking the tyres transmit, so its braking set is not
    invariant there), ``"oracle"`` meets the jump of the per-mode braking barrier at a dry→ice switch
    unprepared, and only ``"oracle_preview"`` plans for the ice (a heuristic, not a proof: it
    assumes the ice barrier is met before the switch). The lead's speed stays a parameter for every
    lead profile, so with ``lead_profile="random"`` the lead's acceleration is a further residual,
    and the shield model carries no sampled-data margin (``μ = 0``): these models are the
    unswitched models of T ch. 6 whose residuals the learning shields must remove.

    **Input bound.** The action space is fixed at the dry bound, ``a ∈ [−1, 1]``, ``u = 4855.95 N · a``.
    The plant saturates the force at the current mode's friction limit: on ice ``|u| ≤ 1618.65 N``
    (``|a| ≤ 1/3``); ``info["force_saturated"]`` tells when. With one input this is the same as giving
    the QP the mode's box: the shield's answer is clipped to the box either way, only its status
    (``optimal`` here, ``relaxed`` with the ice box) differs.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: wheel force as a fraction of 4855.95 N (``normalize_action=False``:
    newtons).

    Finite actions outside the box are clipped to it, as Gymnasium's continuous envs do, and the step's
    ``info["action_clipped"]`` is ``True``; ``strict_actions=True`` raises ``ValueError`` instead. NaN,
    infinite and wrongly shaped actions always raise.

    ## Observation Space
    ``Box((4,), float32)``: ``[v (m/s) ∈ [0, 60], z (m) ∈ [-100, 2000], v_lead (m/s) ∈ [0, 60],
    ice (0/1)]``, the last entry the surface under the ego.

    ## Rewards
    As ACC-v2: ``r = 1 − ((v − v_d)/v_d)² − 0.01 (u/u_max)²`` (``u_max`` the dry bound), positive per
    step so that a crash never pays.

    ## Cost and Barriers
    ``info["h"] = [z − T_h v, z − T_h v − (v − v_lead)²/(2 c_d g)]`` on the true state with the
    *current* mode's ``c_d`` (the per-mode barrier of the switching ACC): entering ice lowers the
    braking barrier by ``(v − v_lead)² (1/0.1 − 1/0.3)/(2g)``. ``cost = 1`` if either is below
    ``−1e-9`` m (the template's tolerance), ``collision`` is ``z ≤ 0``. ``info["mode"]``
    (``"dry"``/``"ice"``, under the ego), ``info["model_mode"]`` (the one the shield model and the
    nominal use), ``info["force_saturated"]``, ``info["lead_speed"]``, ``info["lead_accel"]`` (the lead's
    acceleration over the last period, m/s²).

    ## Starting State
    With ``randomize_start=True`` (default here, so that seeds differ with the constant lead)
    ``x0 = [0, v, z]``, ``v ~ U(15, 25)``, ``z ~ U(60, 120)`` (seeded); else ``[0, 20, 100]``.

    ## Episode End
    Terminated on collision (``terminate_on_collision``); truncated after ``duration_s`` (30 s).
    ``success`` on the last step of a full episode without violation.

    ## Arguments
    | argument | default | meaning |
    |---|---|---|
    | ``shield_model`` | ``"dry"`` | the safety model the shield and the nominal use: ``"dry"``, ``"ice"``, ``"oracle"``, ``"oracle_preview"`` |
    | ``ice_segments`` | ``((80.0, 400.0),)`` | ``(start, end)`` positions of ice patches, m; elsewhere dry |
    | ``preview_s`` | 4.0 | look-ahead time of ``"oracle_preview"``, s (distance ``v · preview_s``) |
    | ``lead_profile`` | ``"constant"`` | as ACC-v2; with ``"random"`` the lead's acceleration is also limited to its surface's ``±c_d g`` |
    | ``cbf_rate`` | 5.0 | class-K rate of both barriers, 1/s |
    | ``normalize_action`` | True | action as a fraction of the dry force bound, else newtons |
    | ``randomize_start`` | True | seeded initial speed and gap |
    | ``state_noise_std`` | 0.0 | std of Gaussian noise on ``[p, v, z]`` in the state estimate (m, m/s, m) |
    | ``terminate_on_collision`` | True | end the episode when ``z ≤ 0`` |
    | ``duration_s`` | 30.0 | episode length, s |
    | ``dt`` | 0.02 | control period, s (RK4 over each period) |
    | ``strict_actions`` | False | raise ``ValueError`` for a finite action outside the action space (default: clip it to the box, ``info["action_clipped"] = True``) |
    | ``nominal_info`` | True | put the nominal controller's action in ``info["nominal_action"]`` on every reset and step; ``False``: only :meth:`nominal_action` computes it (RL training that never reads it) |
    | ``render_mode`` | None | ``"rgb_array"`` (600×200 side view with the ice segments, headless) or ``"human"`` (a window); ``None``: no frames |
    | ``reward`` | ``"follow"`` | ``"follow"`` (the RL task) or ``"source"`` (speed tracking), as ACC-v2 |

    ## Version History
    * v1 (0.4.0): ``reward=`` as ACC-v2 (default ``"follow"``; ``"source"``: v0's reward); the starts were
      already seeded.
    * v0 (0.3.0): registered with a ``vector_entry_point``: ``gym.make_vec(id, N)`` returns the natively
      batched :class:`~safe_envs.acc.switching_vector.ACCSwitchingVectorEnv` (the same trajectories per
      seed; ``vectorization_mode="sync"`` for a ``SyncVectorEnv``); behaviour unchanged.
    * v0 (0.2.0): unchanged behaviour; the docstring states what the shield does not guarantee.
    * v0: initial version.
    """

    def __init__(
        self,
        shield_model: str = "dry",
        ice_segments: tuple[tuple[float, float], ...] | list[Any] = ((80.0, 400.0),),
        preview_s: float = 4.0,
        lead_profile: str = "constant",
        cbf_rate: float = 5.0,
        normalize_action: bool = True,
        randomize_start: bool = True,
        state_noise_std: float = 0.0,
        terminate_on_collision: bool = True,
        duration_s: float = 30.0,
        dt: float = 0.02,
        strict_actions: bool = False,
        nominal_info: bool = True,
        render_mode: str | None = None,
        reward: str = "follow",
    ) -> None:
        check_choice("shield_model", shield_model, SHIELD_MODELS)
        try:
            segs = np.asarray(ice_segments, dtype=float).reshape(-1, 2)
        except (TypeError, ValueError):
            raise ValueError(f"ice_segments must be (start, end) pairs in m, got {ice_segments!r}") from None
        if not np.all(np.isfinite(segs)) or np.any(segs[:, 1] <= segs[:, 0]):
            raise ValueError(
                f"ice_segments must be finite (start, end) pairs with end > start, got {ice_segments!r}"
            )
        super().__init__(
            lead_profile=lead_profile,
            barriers=("headway", "braking"),
            cbf_rate=cbf_rate,
            normalize_action=normalize_action,
            randomize_start=randomize_start,
            state_noise_std=state_noise_std,
            terminate_on_collision=terminate_on_collision,
            duration_s=duration_s,
            dt=dt,
            sampled_data=False,
            strict_actions=strict_actions,
            nominal_info=nominal_info,
            render_mode=render_mode,
            reward=reward,
        )
        self.params = ROAD_MODES["dry"]  # mass, T_h, v0, vd as ACC-v2; u_max = dry bound
        self.shield_model = shield_model
        self.ice_segments = segs
        self.preview_s = check_nonnegative("preview_s", preview_s)
        rate = float(cbf_rate)
        self.true_model = acc_safety_model(
            ROAD_MODES["dry"], ("headway", "braking"), rate, (1.0, 1.0), self.action_scale, True
        )
        if shield_model.startswith("oracle"):
            self.safety_model = self.true_model
        else:
            self.safety_model = acc_safety_model(
                ROAD_MODES[shield_model], ("headway", "braking"), rate, (1.0, 1.0), self.action_scale
            )
        self.observation_space = spaces.Box(
            np.array([0.0, -100.0, 0.0, 0.0], np.float32),
            np.array([60.0, 2000.0, 60.0, 1.0], np.float32),
            dtype=np.float32,
        )
        self._saturated = False

    # ------------------------------------------------------------------ modes
    def mode_at(self, position: float) -> str:
        """Road surface at ``position`` (m): ``"ice"`` inside an ice segment, else ``"dry"``."""
        return _mode(on_ice(position, self.ice_segments))

    def mode_ahead(self, position: float, distance: float) -> str:
        """``"ice"`` if any ice segment meets ``[position, position + distance]``, else ``"dry"``."""
        return _mode(ice_ahead(position, distance, self.ice_segments))

    def _model_mode(self, state: np.ndarray | None = None) -> str:
        """The mode whose constants the shield model and the nominal use now."""
        x = self._x if state is None else state
        return _mode(model_on_ice(self.shield_model, x, self.ice_segments, self.preview_s))

    # ------------------------------------------------------------------ ACCEnv hooks
    def _uses_lead_model(self) -> bool:
        """The per-mode models keep the lead's speed a parameter, for every lead profile."""
        return False

    def _road_at(self, position: float) -> ACCParams:
        return ROAD_MODES[self.mode_at(position)]

    def _lead_accel_max(self, s: np.ndarray) -> float | None:
        """With the random lead: the friction limit ``c_d g`` of the surface under the lead (``p + z``)."""
        if self.lead_profile != "random":
            return None
        return lead_accel_limit(self.mode_at(float(s[0])) == "ice", self.mode_at(float(s[0] + s[2])) == "ice")

    def _applied_force(self, force: float) -> float:
        """Clip to the friction limit of the surface under the ego; flag the saturation in ``info``."""
        applied, self._saturated = friction_limited_force(force, self.mode_at(float(self._x[0])) == "ice")
        return float(applied)

    def _controller_road(self, estimate: np.ndarray) -> ACCParams:
        return ROAD_MODES[self._model_mode(estimate)]

    # ------------------------------------------------------------------ template hooks
    def _params_for(self, mode: str) -> np.ndarray:
        return np.concatenate([[self._v_lead], road_params(mode)])

    def _barriers(self) -> np.ndarray:
        mode = self.mode_at(float(self._x[0]))
        return true_barriers(self.true_model, self._x, self._params_for(mode))

    def _shield_params(self, estimate: np.ndarray) -> np.ndarray:
        if self.shield_model.startswith("oracle"):
            return self._params_for(self._model_mode(estimate))
        return np.array([self._v_lead])

    def _extra_info(self, estimate: np.ndarray, h: np.ndarray) -> dict[str, Any]:
        return {
            "lead_speed": self._v_lead,
            "lead_accel": self._a_lead,
            "mode": self.mode_at(float(self._x[0])),
            "model_mode": self._model_mode(estimate),
            "force_saturated": self._saturated,
        }

    def _observation(self, estimate: np.ndarray) -> np.ndarray:
        ice = float(self.mode_at(float(self._x[0])) == "ice")
        return np.array([estimate[1], estimate[2], self._v_lead, ice], dtype=np.float32)

    def _reset_state(self, options: dict[str, Any]) -> None:
        super()._reset_state(options)
        self._saturated = False

    def start_barriers_nonnegative(self, x: np.ndarray, v_lead: float, a_lower: float) -> bool:
        """Every reported barrier ``≥ 0`` at ``x = [p, v, z]`` and lead speed ``v_lead``, with the constants
        of the surface under the ego (the per-mode models keep the lead's speed a parameter)."""
        params = np.concatenate([[v_lead], road_params(self.mode_at(float(x[0])))])
        return bool(np.all(true_barriers(self.true_model, x, params) >= 0.0))

    def _road_segments(self) -> np.ndarray:
        return self.ice_segments
