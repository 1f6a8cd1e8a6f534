"""Learning shields under model mismatch (T ch. 5–6; Castañeda et al. 2021; Dhiman et al. 2021).

The nominal CBF condition of each barrier is corrected by a learned, input-affine residual with an
uncertainty; the filter enforces the chance constraint as a second-order cone (:mod:`shields.learning.cone`).

The package is cut by role: :mod:`shields.learning.models` (the GP models), :mod:`shields.learning.shields`
(the shields), :mod:`shields.learning.dataset` (the data a model is fitted on and the predictor protocol),
:mod:`shields.learning.recording` (residual data from logged episodes), :mod:`shields.learning.cone` and
:mod:`shields.learning.interval` (the cone filter), :mod:`shields.learning.calibration` (held-out coverage
and conformal ``β``). The former module paths (``shields.learning.gp``, ``.mvgp``, ``.switching``,
``.shield``, ``.vector``, ``.switching_shield``, ``.baselines``, ``.data``) re-export the moved modules.

* :class:`ConeConstraint`, :func:`solve_cone_filter`, :func:`feasibility`, :class:`ConicFilter`:
  the SOCP filter and its per-step feasibility test;
* :class:`ResidualDataset`, :class:`ResidualPredictor`: the data a residual model is fitted on and the
  protocol it follows (``predict(x, params) -> (mean, L)``, ``fit(dataset)``);
* :class:`ResidualRecorder`, :func:`residual_targets`: residual data from logged episodes;
* :class:`AffineGP`: the GP with the affine dot-product kernel (Castañeda et al. 2021);
* :func:`coverage`, :func:`conformal_beta`, :class:`Calibration`: the held-out coverage of a residual
  model's bound ``Δ ≥ μ − βσ`` and the split-conformal ``β`` (every model's ``fit(..., holdout=)``);
* :class:`GPCBFShield`: the GP-HOCBF shield (an SOCP per step; ``β`` presets, feasibility margin; its
  options :class:`ConeOptions`), and
  :class:`VectorGPCBFShield` for a ``gymnasium.vector`` env;
* :class:`RobustCBFShield`, :func:`vertex_models`: the worst-case robust CBF-QP over a parameter box;
* :class:`MatrixVariateGP`, :class:`MVGPPredictor`: the matrix-variate GP on the dynamics
  (Dhiman et al. 2021) and the barrier cones it induces;
* :class:`BatchAffineGP`, :class:`SwitchingResidualGP`, :class:`SwitchingGPShield`: the batch
  multi-output GP of switching systems (T ch. 6) and its soft-CLF / hard-CBF cone shield (options
  :class:`SwitchingOptions`), and
  :class:`VectorSwitchingGPShield` for a ``gymnasium.vector`` env;
* :class:`ConeFilter`, :class:`SwitchingConeFilter`: the cone filters these shields put in the shield
  core's filter stage (:mod:`shields.filters`).
"""

from shields.learning.calibration import Calibration, Coverage, conformal_beta, coverage, split_holdout
from shields.learning.cone import (
    ConeConstraint,
    ConeFilter,
    ConeSolution,
    ConicFilter,
    feasibility,
    solve_cone_filter,
)
from shields.learning.dataset import ResidualDataset, ResidualPredictor
from shields.learning.models.gp import AffineGP
from shields.learning.models.mvgp import MatrixVariateGP, MVGPPredictor
from shields.learning.models.switching_gp import BatchAffineGP, SwitchingResidualGP
from shields.learning.recording import ResidualRecorder, residual_targets
from shields.learning.shields.gp import (
    BETA_PRESETS,
    ConeOptions,
    GPCBFShield,
    beta_cantelli,
    beta_gaussian,
    pin_blas_threads,
)
from shields.learning.shields.gp_vector import VectorGPCBFShield
from shields.learning.shields.robust import RobustCBFShield, box_vertices, vertex_models
from shields.learning.shields.switching import (
    SwitchingConeFilter,
    SwitchingGPShield,
    SwitchingOptions,
    VectorSwitchingGPShield,
)

__all__ = [
    "BETA_PRESETS",
    "AffineGP",
    "BatchAffineGP",
    "Calibration",
    "ConeConstraint",
    "ConeFilter",
    "ConeOptions",
    "ConeSolution",
    "ConicFilter",
    "Coverage",
    "GPCBFShield",
    "MVGPPredictor",
    "MatrixVariateGP",
    "ResidualDataset",
    "ResidualPredictor",
    "ResidualRecorder",
    "RobustCBFShield",
    "SwitchingConeFilter",
    "SwitchingGPShield",
    "SwitchingOptions",
    "SwitchingResidualGP",
    "VectorGPCBFShield",
    "VectorSwitchingGPShield",
    "beta_cantelli",
    "beta_gaussian",
    "box_vertices",
    "conformal_beta",
    "coverage",
    "feasibility",
    "pin_blas_threads",
    "residual_targets",
    "solve_cone_filter",
    "split_holdout",
    "vertex_models",
]
