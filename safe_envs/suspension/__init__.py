"""Active suspension (T ch. 5): quarter-car model, roads, the backup travel shield and ``ActiveSuspension-v2``.

Modules: :mod:`~safe_envs.suspension.model` (constants, comfort LQR, the HOCBF safety model),
:mod:`~safe_envs.suspension.travel` (the input-limit-aware backup set and its exact one-step rows),
:mod:`~safe_envs.suspension.road` (cosine bump, ISO 8608 roads), :mod:`~safe_envs.suspension.env`
(:class:`ActiveSuspensionEnv`), :mod:`~safe_envs.suspension.vector` (its natively batched twin). See
docs/envs/suspension.md.
"""

from safe_envs.suspension.env import ActiveSuspensionEnv
from safe_envs.suspension.model import SuspensionParams, comfort_lqr_gain, suspension_safety_model
from safe_envs.suspension.road import ISO_CLASSES, CosineBump, ISO8608Road, Road
from safe_envs.suspension.travel import (
    CARRIER_TIME,
    BackupPredictor,
    backup_safety_params,
    row_margins,
    travel_safety_model,
)

__all__ = [
    "CARRIER_TIME",
    "ISO_CLASSES",
    "ActiveSuspensionEnv",
    "BackupPredictor",
    "CosineBump",
    "ISO8608Road",
    "Road",
    "SuspensionParams",
    "backup_safety_params",
    "comfort_lqr_gain",
    "row_margins",
    "suspension_safety_model",
    "travel_safety_model",
]
