"""Moved to :mod:`shields.learning.shields.robust` (:mod:`shields.learning` is cut by role: ``models/``,
``shields/``, the data, the cone filter, the calibration); this old path re-exports it."""

from shields.learning.shields.robust import *  # noqa: F403
from shields.learning.shields.robust import __all__  # noqa: F401
