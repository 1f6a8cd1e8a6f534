"""safe-envs: safety-critical control environments with CBF safety models (docs/index.md).

``import safe_envs`` registers every environment under the ``safe_envs/`` namespace (idempotent).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

__all__ = ["ENV_IDS", "SHIELDED_IDS", "register_envs"]

ENV_IDS: dict[str, dict] = {
    "safe_envs/ACC-v1": {
        "entry_point": "safe_envs.acc:ACCEnv",
        "vector_entry_point": "safe_envs.acc.vector:ACCVectorEnv",  # natively batched
    },
    "safe_envs/TractorTrailerTurn-v1": {
        "entry_point": "safe_envs.tractor_trailer:TractorTrailerEnv",
        "vector_entry_point": "safe_envs.tractor_trailer.vector:TractorTrailerVectorEnv",  # natively batched
        "kwargs": {"scenario": "turn"},
    },
    "safe_envs/TractorTrailerClutter-v1": {
        "entry_point": "safe_envs.tractor_trailer:TractorTrailerEnv",
        "vector_entry_point": "safe_envs.tractor_trailer.vector:TractorTrailerVectorEnv",  # natively batched
        "kwargs": {"scenario": "clutter"},
    },
    "safe_envs/TractorTrailerCourse-v1": {
        "entry_point": "safe_envs.tractor_trailer:TractorTrailerEnv",
        "vector_entry_point": "safe_envs.tractor_trailer.vector:TractorTrailerVectorEnv",  # natively batched
        "kwargs": {"scenario": "course"},
    },
    "safe_envs/ActiveSuspension-v1": {
        "entry_point": "safe_envs.suspension:ActiveSuspensionEnv",
        "vector_entry_point": "safe_envs.suspension.vector:ActiveSuspensionVectorEnv",  # natively batched
    },
    "safe_envs/ACCSwitching-v0": {
        "entry_point": "safe_envs.acc:ACCSwitchingEnv",
        "vector_entry_point": "safe_envs.acc.switching_vector:ACCSwitchingVectorEnv",  # natively batched
    },
    "safe_envs/ACCHighway-v0": {"entry_point": "safe_envs.acc:ACCHighwayEnv"},
    "safe_envs/QuadrotorVIO-v1": {
        "entry_point": "safe_envs.quadrotor:QuadrotorVIOEnv",
        "vector_entry_point": "safe_envs.quadrotor.vector:QuadrotorVIOVectorEnv",  # natively batched
    },
    # one entry per id, no max_episode_steps: the env's duration_s is the one time limit
    # (docs/howto/add_env.md)
}


def _shielded_ids() -> dict[str, str]:
    from safe_envs.shielded import shielded_id

    return {shielded_id(env_id): env_id for env_id in ENV_IDS}


SHIELDED_IDS: dict[str, str] = _shielded_ids()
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


register_envs()
