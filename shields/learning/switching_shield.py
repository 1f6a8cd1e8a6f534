"""Moved to :mod:`shields.learning.shields.switching` (:mod:`shields.learning` is cut by role: ``models/``,
``shields/``, the data, the cone filter, the calibration); this old path re-exports it."""

from shields.learning.shields.switching import *  # noqa: F403
from shields.learning.shields.switching import (
    BoolFn,  # noqa: F401
    __all__,  # noqa: F401
)
