"""Moved to :mod:`shields.learning.recording` (:mod:`shields.learning` is cut by role: ``models/``,
``shields/``, the data, the cone filter, the calibration); this old path re-exports it."""

from shields.learning.recording import *  # noqa: F403
from shields.learning.recording import (
    TARGET_METHODS,  # noqa: F401
    __all__,  # noqa: F401
)
