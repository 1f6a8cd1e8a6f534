"""CBF-QP safety shields for any control-affine environment (SPEC §1–3).

Main entry points: :class:`ControlAffineModel`, :class:`Barrier`, :class:`SafetyModel` (the engine),
:class:`QPFilter` (the QP), :class:`CBFShield` / :class:`VectorCBFShield` (Gymnasium wrappers) and
:class:`RecordSafetyStatistics`.
"""

from shields.model import Barrier, ControlAffineModel, ecbf_gains_from_cascade
from shields.qp import SOLVERS, FilterResult, QPFilter, available_solvers, make_solver
from shields.safety_model import Constraints, SafetyModel
from shields.wrappers import (
    CBFShield,
    RecordSafetyStatistics,
    VectorCBFShield,
    VectorRecordSafetyStatistics,
    get_safety_model,
)

__all__ = [
    "SOLVERS",
    "Barrier",
    "CBFShield",
    "Constraints",
    "ControlAffineModel",
    "FilterResult",
    "QPFilter",
    "RecordSafetyStatistics",
    "SafetyModel",
    "VectorCBFShield",
    "VectorRecordSafetyStatistics",
    "available_solvers",
    "ecbf_gains_from_cascade",
    "get_safety_model",
    "make_solver",
]
