"""Learning shields under model mismatch (T ch. 5–6; Castañeda et al. 2021; Dhiman et al. 2021).

The nominal CBF condition of each barrier is corrected by a learned, input-affine residual with an
uncertainty; the filter enforces the chance constraint as a second-order cone (:mod:`shields.learning.cone`).

* :class:`ConeConstraint`, :func:`solve_cone_filter`, :func:`feasibility`, :class:`ConicFilter`:
  the SOCP filter and its per-step feasibility test;
* :class:`ResidualDataset`, :class:`ResidualPredictor`: the data a residual model is fitted on and the
  protocol it follows (``predict(x, params) -> (mean, L)``, ``fit(dataset)``).
"""

from shields.learning.cone import ConeConstraint, ConeSolution, ConicFilter, feasibility, solve_cone_filter
from shields.learning.dataset import ResidualDataset, ResidualPredictor

__all__ = [
    "ConeConstraint",
    "ConeSolution",
    "ConicFilter",
    "ResidualDataset",
    "ResidualPredictor",
    "feasibility",
    "solve_cone_filter",
]
