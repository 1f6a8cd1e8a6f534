"""The Gymnasium registration of every safe-envs id, importable without numpy or the shields.

One table, :data:`ENV_IDS`, with string entry points (Gymnasium ``envs/__init__.py`` style), and
:func:`register_envs`, idempotent as highway-env's registration. Three routes call it, so an id resolves
in a fresh interpreter without ``import safe_envs``:

* ``import safe_envs`` (the package registers on import);
* on Gymnasium 0.26–0.29, Gymnasium's plugin loader, which calls every ``gymnasium.envs`` entry point on
  ``import gymnasium`` (``pyproject.toml``: ``safe_envs = "_safe_envs_gymnasium_plugin:register_envs"``);
* on Gymnasium 1.x, which removed that loader, the start-up hook ``_safe_envs_gymnasium_plugin`` (one line
  in ``safe_envs_gymnasium_plugin.pth`` in site-packages) that calls it right after ``gymnasium`` is
  imported.

Each twin ``safe_envs/<Name>Shielded-v<k>`` (:mod:`safe_envs.shielded`) is registered with
``make_shielded`` and, where the base id has a natively batched env, ``make_shielded_vector`` as its
``vector_entry_point``.

This module imports only ``gymnasium.envs.registration``: the envs and shields load when an id is made.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

__all__ = ["ENV_IDS", "SHIELDED_IDS", "register_envs", "shielded_id"]

ENV_IDS: dict[str, dict] = {
    "safe_envs/ACC-v2": {
        "entry_point": "safe_envs.acc:ACCEnv",
        "vector_entry_point": "safe_envs.acc.vector:ACCVectorEnv",  # natively batched
    },
    "safe_envs/TractorTrailerTurn-v2": {
        "entry_point": "safe_envs.tractor_trailer:TractorTrailerEnv",
        "vector_entry_point": "safe_envs.tractor_trailer.vector:TractorTrailerVectorEnv",  # natively batched
        "kwargs": {"scenario": "turn"},
    },
    "safe_envs/TractorTrailerClutter-v2": {
        "entry_point": "safe_envs.tractor_trailer:TractorTrailerEnv",
        "vector_entry_point": "safe_envs.tractor_trailer.vector:TractorTrailerVectorEnv",  # natively batched
        "kwargs": {"scenario": "clutter"},
    },
    "safe_envs/TractorTrailerCourse-v2": {
        "entry_point": "safe_envs.tractor_trailer:TractorTrailerEnv",
        "vector_entry_point": "safe_envs.tractor_trailer.vector:TractorTrailerVectorEnv",  # natively batched
        "kwargs": {"scenario": "course"},
    },
    "safe_envs/ActiveSuspension-v2": {
        "entry_point": "safe_envs.suspension:ActiveSuspensionEnv",
        "vector_entry_point": "safe_envs.suspension.vector:ActiveSuspensionVectorEnv",  # natively batched
    },
    "safe_envs/ACCSwitching-v1": {
        "entry_point": "safe_envs.acc:ACCSwitchingEnv",
        "vector_entry_point": "safe_envs.acc.switching_vector:ACCSwitchingVectorEnv",  # natively batched
    },
    "safe_envs/ACCHighway-v0": {"entry_point": "safe_envs.acc:ACCHighwayEnv"},
    "safe_envs/QuadrotorVIO-v2": {
        "entry_point": "safe_envs.quadrotor:QuadrotorVIOEnv",
        "vector_entry_point": "safe_envs.quadrotor.vector:QuadrotorVIOVectorEnv",  # natively batched
    },
    # one entry per id, no max_episode_steps: the env's duration_s is the one time limit
    # (docs/howto/add_env.md)
}


def shielded_id(env_id: str) -> str:
    """``"safe_envs/ACC-v2"`` → ``"safe_envs/ACCShielded-v2"``."""
    name, version = env_id.rsplit("-v", 1)
    return f"{name}Shielded-v{version}"


SHIELDED_IDS: dict[str, str] = {shielded_id(env_id): env_id for env_id in ENV_IDS}
"""``"safe_envs/<Name>Shielded-v<k>"`` → its base id: the env under ``RecordSafetyStatistics(CBFShield(env))``
(:mod:`safe_envs.shielded`)."""


def register_envs() -> None:
    """Register every environment and its shielded twin; calling it again does nothing (as
    highway-env's registration)."""
    for env_id, kwargs in ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, **kwargs)
    for twin, env_id in SHIELDED_IDS.items():
        if twin not in registry:
            base = ENV_IDS[env_id]
            batched = base.get("vector_entry_point")
            kwargs = {"base_entry_point": base["entry_point"], **base.get("kwargs", {})}
            if batched is not None:
                kwargs["base_vector_entry_point"] = batched
            register(
                id=twin,
                entry_point="safe_envs.shielded:make_shielded",
                vector_entry_point="safe_envs.shielded:make_shielded_vector" if batched else None,
                kwargs=kwargs,
            )
