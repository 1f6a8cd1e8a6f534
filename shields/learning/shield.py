"""Moved to :mod:`shields.learning.shields.gp` (:mod:`shields.learning` is cut by role: ``models/``,
``shields/``, the data, the cone filter, the calibration); this old path re-exports it."""

from shields.learning.shields.gp import *  # noqa: F403
from shields.learning.shields.gp import (
    __all__,  # noqa: F401
    check_beta_predictor,  # noqa: F401
)
