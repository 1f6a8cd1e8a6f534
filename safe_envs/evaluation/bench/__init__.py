"""Moved to :mod:`safe_envs.tools.bench`; this import path stays as an alias of that module.

The alias is the same module object (``sys.modules`` entry), so attributes read or patched through
either path are one.
"""

import sys

from safe_envs.tools import bench as _moved
from safe_envs.tools.bench import *  # noqa: F403  (the public names, for static checkers)

sys.modules[__name__] = _moved
