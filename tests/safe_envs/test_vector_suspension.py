"""The natively batched ActiveSuspension-v2 equals N single envs in a SyncVectorEnv, step by step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

if not hasattr(gym.vector, "AutoresetMode"):  # pragma: no cover - gymnasium 0.29
    pytest.skip("natively batched envs need gymnasium >= 1.0", allow_module_level=True)

import safe_envs  # noqa: F401
from safe_envs.suspension import ActiveSuspensionEnv, BackupPredictor, SuspensionParams
from safe_envs.suspension.model import quarter_car_rhs
from safe_envs.suspension.travel import backup_safety_params
from safe_envs.suspension.vector import ActiveSuspensionVectorEnv
from shields import VectorCBFShield, VectorRecordSafetyStatistics
from tests.safe_envs.vector_compare import TOL, make_pair, same_shielded_statistics, same_step
from tests.safe_envs.vector_compare import same_infos as _same_infos

ID = "safe_envs/ActiveSuspension-v2"
NEXT, SAME = gym.vector.AutoresetMode.NEXT_STEP, gym.vector.AutoresetMode.SAME_STEP
N = 5
SEEDS = [3, 11, 100001, 7, 42]
# 0.8 s over the bump (at 0.5-1.0 s), seeded loads and estimate noise
BUMP = {"duration_s": 0.8, "load_variation": 0.3, "state_noise_std": 1e-3}
ISO = {"duration_s": 0.3, "road": "iso", "road_class": "F", "controller": "skyhook", "load_variation": 0.2}


def _pair(kwargs, mode=NEXT):
    native, sync = make_pair(ID, N, kwargs, mode)
    assert isinstance(native, ActiveSuspensionVectorEnv)
    return native, sync


def _run_both(native, sync, steps, rng, scale=1.0):
    (o1, i1), (o2, i2) = native.reset(seed=SEEDS), sync.reset(seed=SEEDS)
    np.testing.assert_allclose(o1, o2, atol=1e-6, rtol=0)
    _same_infos(i1, i2, "reset")
    ends, road = 0, 0.0
    for t in range(steps):
        actions = (rng.uniform(-1, 1, (N, 1)) * scale).astype(np.float32)
        out1, out2 = native.step(actions), sync.step(actions)
        same_step(out1, out2, f"step {t}")
        ends += int(np.sum(out2[2] | out2[3]))
        road = max(road, float(np.max(np.abs(out2[4]["road_height"]))))
    return ends, road


def test_bump_with_backup_shield_params_equals_single_envs():
    native, sync = _pair(BUMP)
    ends, road = _run_both(native, sync, 175, np.random.default_rng(0))
    assert ends == N and road > 0.05  # the autoreset and the bump were exercised
    assert native.reset(seed=SEEDS)[1]["safety_params"].shape == (N, 3)


def test_iso_road_same_step_autoreset_and_reset_mask_equal_sync_vector_env():
    native, sync = _pair(ISO, SAME)
    ends, road = _run_both(native, sync, 130, np.random.default_rng(1))
    assert ends == 2 * N and road > 0.0
    mask = np.array([False, True, False, False, True])
    (o1, i1), (o2, i2) = native.reset(options={"reset_mask": mask}), sync.reset(options={"reset_mask": mask})
    np.testing.assert_allclose(o1, o2, atol=1e-6, rtol=0)
    _same_infos(i1, i2, "masked reset")
    assert i1["_h"].tolist() == mask.tolist()
    actions = np.full((N, 1), 0.5, np.float32)
    for t in range(3):  # the masked sub-envs restarted, the others go on
        out1, out2 = native.step(actions), sync.step(actions)
        np.testing.assert_allclose(out1[1], out2[1], atol=TOL, rtol=0)
        _same_infos(out1[4], out2[4], f"after masked reset {t}")


def test_hocbf_shield_in_newtons_equals_single_envs():
    kw = {"duration_s": 0.7, "travel_barrier": "hocbf", "controller": "passive", "normalize_action": False}
    native, sync = _pair(kw)
    assert "safety_params" not in native.reset(seed=0)[1]
    ends, _ = _run_both(native, sync, 150, np.random.default_rng(2), native.single.params.u_max)
    assert ends == N


def test_composes_with_the_vector_shield_and_statistics():
    kw = {"duration_s": 0.8}
    native = VectorRecordSafetyStatistics(VectorCBFShield(gym.make_vec(ID, num_envs=N, **kw)))
    sync = VectorRecordSafetyStatistics(
        VectorCBFShield(gym.make_vec(ID, num_envs=N, vectorization_mode="sync", **kw))
    )
    assert isinstance(native.unwrapped, ActiveSuspensionVectorEnv)
    push = np.array([[1.0], [-1.0], [1.0], [-1.0], [0.5]], np.float32)  # full force both ways
    s1 = same_shielded_statistics(native, sync, SEEDS, 160, push)  # the episodes end at step 160
    assert np.all(s1["intervention_rate"][:4] > 0) and not np.any(s1["violated"])


def test_batched_physics_columns_equal_the_single_state_calls():
    P = SuspensionParams()
    rng = np.random.default_rng(4)
    X = rng.normal(0.0, [0.03, 0.5, 0.01, 1.0], (32, 4))
    force, zr, m_s = rng.uniform(-2500, 2500, 32), rng.normal(0, 0.5, 32), rng.uniform(250, 350, 32)
    batch = quarter_car_rhs(X.T, force, zr, P, m_s, 1.2).T
    for i in range(32):  # element by element, bit for bit
        np.testing.assert_array_equal(batch[i], quarter_car_rhs(X[i], force[i], zr[i], P, m_s[i], 1.2))
    env = ActiveSuspensionEnv(duration_s=1.0, randomize_bump=False)  # the stated bump reaches the backup set
    env.reset(seed=0)
    bp = env._backup
    assert isinstance(bp, BackupPredictor)
    k = rng.integers(0, env.max_steps + 1, 32)
    terms = bp.road_terms_of(np.stack([bp.preview_window(int(j)) for j in k]))
    params, h = backup_safety_params(bp, X.T, terms, bp._zr_dot[k], env.cbf_rate, env.action_scale, 1.0)
    assert params.shape == (32, 3) and h.shape == (32, 2)
    for i in range(32):
        p_i, h_i = backup_safety_params(
            bp,
            X[i],
            bp.road_terms(int(k[i])),
            bp.road_velocity(int(k[i])),
            env.cbf_rate,
            env.action_scale,
            1.0,
        )
        np.testing.assert_allclose(params[i], p_i, atol=TOL, rtol=0)
        np.testing.assert_allclose(h[i], h_i, atol=TOL, rtol=0)
    assert np.any(h < 0) and np.any(h > 0)  # states inside and outside the backup set


def test_arguments_and_misuse_are_checked():
    with pytest.raises(ValueError, match="num_envs"):
        ActiveSuspensionVectorEnv(0)
    with pytest.raises(ValueError, match="render"):
        ActiveSuspensionVectorEnv(2, render_mode="rgb_array")
    with pytest.raises(ValueError, match="road"):
        ActiveSuspensionVectorEnv(2, road="gravel")  # the single env's checks
    env = ActiveSuspensionVectorEnv(2, duration_s=0.1)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((2, 1)))
    with pytest.raises(ValueError, match="takes no options"):
        env.reset(options={"speed": 3.0})
    env.reset(seed=0)
    strict = ActiveSuspensionVectorEnv(2, strict_actions=True)
    strict.reset(seed=0)
    with pytest.raises(ValueError, match=r"sub-envs \[1\] are outside the action space"):
        strict.step(np.array([[0.0], [2.0]]))
