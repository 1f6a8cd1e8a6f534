"""The residual and dynamics models of the learning shields (each follows
:class:`~shields.learning.dataset.ResidualPredictor` or gives one):

* :mod:`shields.learning.models.gp`: :class:`AffineGP`, the GP with the affine dot-product kernel
  (Castañeda et al. 2021);
* :mod:`shields.learning.models.mvgp`: :class:`MatrixVariateGP`, :class:`MVGPPredictor`, the
  matrix-variate GP on the dynamics and the barrier cones it induces (Dhiman et al. 2021);
* :mod:`shields.learning.models.switching_gp`: :class:`BatchAffineGP`, :class:`SwitchingResidualGP`,
  the batch multi-output GP of a switching system (T ch. 6).
"""

from shields.learning.models.gp import AffineGP
from shields.learning.models.mvgp import MatrixVariateGP, MVGPPredictor
from shields.learning.models.switching_gp import BatchAffineGP, SwitchingResidualGP

__all__ = ["AffineGP", "BatchAffineGP", "MVGPPredictor", "MatrixVariateGP", "SwitchingResidualGP"]
