"""safe-envs: safety-critical control environments with CBF safety models (docs/index.md).

``import safe_envs`` registers every environment under the ``safe_envs/`` namespace (idempotent); so do
Gymnasium's plugin loader (0.29) and the package's start-up hook (1.x) on ``import gymnasium``, so the ids
resolve without this import (:mod:`safe_envs.registration`).
"""

from __future__ import annotations

from safe_envs.registration import ENV_IDS, SHIELDED_IDS, register_envs

__all__ = ["ENV_IDS", "SHIELDED_IDS", "register_envs"]

register_envs()
