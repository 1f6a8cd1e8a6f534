"""CBF-QP safety shields for any control-affine environment.

Main entry points: :class:`ControlAffineModel`, :class:`Barrier`, :class:`SafetyModel` (the engine),
:class:`QPFilter` (the QP), :class:`ShieldCore` (one shield, no Gymnasium) and its options
:class:`ShieldOptions`, the Gymnasium wrappers
:class:`CBFShield` / :class:`VectorCBFShield` / :class:`MitigatedCBFShield`, and
:class:`RecordSafetyStatistics` / :class:`VectorRecordSafetyStatistics` (per-episode aggregates in
``info["safety"]``). Learning shields under model mismatch live in :mod:`shields.learning`
(:class:`~shields.learning.GPCBFShield`, :class:`~shields.learning.RobustCBFShield`,
:class:`~shields.learning.AffineGP`; imported on first use).
"""

from shields.core import ShieldCore
from shields.model import Barrier, ControlAffineModel, ecbf_gains_from_cascade
from shields.options import ShieldOptions
from shields.qp import SOLVERS, FilterResult, QPFilter, Status, available_solvers, make_solver
from shields.safety_model import Constraints, SafetyModel
from shields.statistics import DEFAULT_STATS_KEY, SafetyStatistics
from shields.wrappers import (
    CBFShield,
    MitigatedCBFShield,
    RecordSafetyStatistics,
    VectorCBFShield,
    VectorRecordSafetyStatistics,
    get_safety_model,
)

__all__ = [
    "DEFAULT_STATS_KEY",
    "SOLVERS",
    "Barrier",
    "CBFShield",
    "Constraints",
    "ControlAffineModel",
    "FilterResult",
    "MitigatedCBFShield",
    "QPFilter",
    "RecordSafetyStatistics",
    "SafetyModel",
    "SafetyStatistics",
    "ShieldCore",
    "ShieldOptions",
    "Status",
    "VectorCBFShield",
    "VectorRecordSafetyStatistics",
    "available_solvers",
    "ecbf_gains_from_cascade",
    "get_safety_model",
    "make_solver",
]

_LEARNING = ("AffineGP", "GPCBFShield", "RobustCBFShield")


def __getattr__(name: str):  # the learning names load scipy.optimize: import them on first use only
    if name in _LEARNING:
        import shields.learning

        return getattr(shields.learning, name)
    raise AttributeError(f"module 'shields' has no attribute {name!r}")
