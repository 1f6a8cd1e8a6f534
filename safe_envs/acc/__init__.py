"""The adaptive-cruise-control family: ``ACC-v2``, ``ACCSwitching-v1`` and ``ACCHighway-v0``.

One vehicle model (Ames et al. 2014), safety-model builders for a constant-speed lead (fixed or
switching road) and for a lead that brakes (shared with the highway model), one plant right-hand side, one CLF nominal controller; the switching road is the setting of the
thesis T's ch. 6 (its constants are not T's: :data:`~safe_envs.acc.ROAD_MODES`), the highway traffic is highway-env's (Leurent 2018). See ``docs/envs/acc.md``.

Modules: :mod:`~safe_envs.acc.params` (constants, parameter sets), :mod:`~safe_envs.acc.model`
(safety models), :mod:`~safe_envs.acc.plant` (plant right-hand side), :mod:`~safe_envs.acc.state`
(the explicit state, start sampling, the lead's manoeuvres),
:mod:`~safe_envs.acc.control` (CLF), :mod:`~safe_envs.acc.env` (``ACC-v2``),
:mod:`~safe_envs.acc.switching` (``ACCSwitching-v1``), :mod:`~safe_envs.acc.highway` (``ACCHighway-v0``;
imports highway-env when constructed).
"""

from safe_envs.acc.control import CLF_RATE, clf_action, clf_force
from safe_envs.acc.env import ACCEnv
from safe_envs.acc.highway import ACCHighwayEnv
from safe_envs.acc.model import (
    IDM_ACC_MAX,
    V_MAX,
    acc_lead_model,
    acc_safety_model,
    ego_accel_bound,
    highway_safety_model,
    sampled_data_margin,
    switching_oracle_model,
)
from safe_envs.acc.params import ACC_BARRIERS, LEAD_BARRIERS, ROAD_MODES, ACCHighwayParams, ACCParams
from safe_envs.acc.plant import LEAD_ACCEL_RANGE, plant_rhs
from safe_envs.acc.state import ACCState, LeadEvents, lead_acceleration_profile
from safe_envs.acc.switching import SHIELD_MODELS, ACCSwitchingEnv

__all__ = [
    "ACC_BARRIERS",
    "CLF_RATE",
    "IDM_ACC_MAX",
    "LEAD_ACCEL_RANGE",
    "LEAD_BARRIERS",
    "ROAD_MODES",
    "SHIELD_MODELS",
    "V_MAX",
    "ACCEnv",
    "ACCHighwayEnv",
    "ACCHighwayParams",
    "ACCParams",
    "ACCState",
    "ACCSwitchingEnv",
    "LeadEvents",
    "acc_lead_model",
    "acc_safety_model",
    "clf_action",
    "clf_force",
    "ego_accel_bound",
    "highway_safety_model",
    "lead_acceleration_profile",
    "plant_rhs",
    "sampled_data_margin",
    "switching_oracle_model",
]
