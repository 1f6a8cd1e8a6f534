"""Moved to :mod:`shields.learning.models.switching_gp` (:mod:`shields.learning` is cut by role: ``models/``,
``shields/``, the data, the cone filter, the calibration); this old path re-exports it."""

from shields.learning.models.switching_gp import *  # noqa: F403
from shields.learning.models.switching_gp import __all__  # noqa: F401
