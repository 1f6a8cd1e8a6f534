"""Moved to :mod:`shields.learning.models.gp` (:mod:`shields.learning` is cut by role: ``models/``,
``shields/``, the data, the cone filter, the calibration); this old path re-exports it."""

from shields.learning.models.gp import *  # noqa: F403
from shields.learning.models.gp import (  # noqa: F401
    JITTER,
    KERNELS,
    __all__,
)
