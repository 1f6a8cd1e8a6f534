"""Shared helpers of the batched-vs-single tests: a batched env and its ``SyncVectorEnv`` twin, and the
comparison of their ``info`` dicts (same keys in the same order, dtypes, shapes, values)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

TOL = 1e-12  # vectorised numpy functions may round the last bit differently from the scalar ones


def make_pair(env_id: str, n: int, kwargs: dict[str, Any], mode: Any) -> tuple[Any, Any]:
    """The natively batched env of ``env_id`` and ``n`` single envs in a ``SyncVectorEnv``, both with
    ``autoreset_mode=mode`` and the env arguments ``kwargs``."""
    native = gym.make_vec(
        env_id, num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs
    )
    sync = gym.make_vec(
        env_id, num_envs=n, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **kwargs
    )
    return native, sync


def same_infos(a: dict[str, Any], b: dict[str, Any], where: str, tol: float = TOL) -> None:
    """``a`` (batched) equals ``b`` (``SyncVectorEnv``): keys and order, nested dicts, ``final_obs``
    (float32, 1e-6), bool and object arrays exactly (``None`` where unset), floats to ``tol``."""
    assert list(a) == list(b), where  # same keys, same order
    for key, y in b.items():
        x = a[key]
        if isinstance(y, dict):
            same_infos(x, y, f"{where}/{key}", tol)
        elif key == "final_obs":
            for u, v in zip(x, y, strict=True):
                assert (u is None) == (v is None), where
                if v is not None:
                    np.testing.assert_allclose(u, v, atol=1e-6, rtol=0, err_msg=where)
        else:
            assert x.dtype == y.dtype and x.shape == y.shape, (where, key, x.dtype, y.dtype)
            if y.dtype in (bool, object):
                assert x.tolist() == y.tolist(), f"{where}/{key}"
            else:
                np.testing.assert_allclose(x, y, atol=tol, rtol=0, err_msg=f"{where}/{key}")


def same_step(out1: tuple, out2: tuple, where: str, tol: float = TOL) -> None:
    """One ``step`` of the batched env (``out1``) equals the ``SyncVectorEnv``'s (``out2``): float32
    observations (1e-6), rewards, terminations and truncations (``tol``, same dtypes), the infos."""
    assert out1[0].dtype == out2[0].dtype == np.float32
    np.testing.assert_allclose(out1[0], out2[0], atol=1e-6, rtol=0)
    for k in (1, 2, 3):
        assert out1[k].dtype == out2[k].dtype
        np.testing.assert_allclose(out1[k], out2[k], atol=tol, rtol=0, err_msg=f"{where} output {k}")
    same_infos(out1[4], out2[4], where, tol)


def same_shielded_statistics(
    native: Any, sync: Any, seeds: list[int], steps: int, actions: np.ndarray | None = None
) -> dict[str, Any]:
    """Step two ``VectorRecordSafetyStatistics(VectorCBFShield(...))`` stacks with ``actions`` (default:
    full throttle, so the shield must act) for ``steps`` steps, the episodes ending at the last one: the
    applied actions, rewards, barriers and the episode statistics agree (1e-9). Returns the batched
    stack's statistics."""
    native.reset(seed=seeds)
    sync.reset(seed=seeds)
    full = np.ones((native.num_envs, *native.single_action_space.shape), np.float32)
    if actions is not None:
        full = actions
    for _ in range(steps):
        out1, out2 = native.step(full), sync.step(full)
        np.testing.assert_allclose(out1[4]["shield_applied"], out2[4]["shield_applied"], atol=1e-9)
        np.testing.assert_allclose(out1[1], out2[1], atol=1e-9, rtol=0)
        np.testing.assert_allclose(out1[4]["h"], out2[4]["h"], atol=1e-9, rtol=0)
    s1, s2 = out1[4]["safety"], out2[4]["safety"]
    assert out1[4]["_safety"].all()
    for key in ("l", "violated", "min_h", "intervention_rate", "mean_correction"):
        np.testing.assert_allclose(s1[key], s2[key], atol=1e-9, err_msg=key)
    return s1
