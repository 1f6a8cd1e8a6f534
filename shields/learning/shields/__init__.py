"""The learning shields: the shield core of :mod:`shields.core` with a cone filter as its filter stage,
or the worst-case robust CBF-QP:

* :mod:`shields.learning.shields.gp`: :class:`GPCBFShield` (the GP-HOCBF chance-constrained cones,
  T ch. 5) and its options :class:`ConeOptions`;
* :mod:`shields.learning.shields.gp_vector`: :class:`VectorGPCBFShield`, the same for a
  ``gymnasium.vector`` env;
* :mod:`shields.learning.shields.switching`: :class:`SwitchingGPShield`,
  :class:`VectorSwitchingGPShield` (soft CLF and hard CBF cones of a switching system, T ch. 6) and
  their options :class:`SwitchingOptions`;
* :mod:`shields.learning.shields.robust`: :class:`RobustCBFShield`, the CBF-QP robust over a
  parameter box.
"""

from shields.learning.shields.gp import GPCBFShield
from shields.learning.shields.gp_vector import VectorGPCBFShield
from shields.learning.shields.robust import RobustCBFShield
from shields.learning.shields.switching import SwitchingGPShield, VectorSwitchingGPShield

__all__ = [
    "GPCBFShield",
    "RobustCBFShield",
    "SwitchingGPShield",
    "VectorGPCBFShield",
    "VectorSwitchingGPShield",
]
