"""The natively batched ACCSwitching-v1 equals N single envs in a SyncVectorEnv, step by step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

if not hasattr(gym.vector, "AutoresetMode"):  # pragma: no cover - gymnasium 0.29
    pytest.skip("natively batched envs need gymnasium >= 1.0", allow_module_level=True)

import safe_envs  # noqa: F401
from safe_envs.acc.switching import friction_limited_force, ice_ahead, model_on_ice, on_ice
from safe_envs.acc.switching_vector import ACCSwitchingVectorEnv
from shields import VectorCBFShield, VectorRecordSafetyStatistics
from tests.safe_envs.vector_compare import TOL, make_pair, same_shielded_statistics
from tests.safe_envs.vector_compare import same_infos as _same_infos

ID = "safe_envs/ACCSwitching-v1"
NEXT, SAME = gym.vector.AutoresetMode.NEXT_STEP, gym.vector.AutoresetMode.SAME_STEP
N = 5
SEEDS = [3, 11, 100001, 7, 42]
# short rides over many surface switches, under the ego and under the lead (60-120 m ahead at the start)
ICE = ((5.0, 25.0), (40.0, 60.0), (90.0, 130.0))
CASES = {
    # random lead (first event at period 50-199), estimate noise, crashes under throttle
    "preview_random_lead": (
        {"shield_model": "oracle_preview", "lead_profile": "random", "state_noise_std": 0.3},
        NEXT,
        (0.3, 1.0),
    ),
    "oracle_same_step": ({"shield_model": "oracle"}, SAME, (-1.0, 1.0)),
    "dry": ({}, NEXT, (0.3, 1.0)),
    "ice_fixed_start": ({"shield_model": "ice", "randomize_start": False}, SAME, (-1.0, 1.0)),
}


def _pair(kwargs, mode):
    native, sync = make_pair(ID, N, kwargs, mode)
    assert isinstance(native, ACCSwitchingVectorEnv)
    return native, sync


@pytest.mark.parametrize("case", sorted(CASES))
def test_batch_equals_single_envs(case):
    extra, mode, (low, high) = CASES[case]
    kw = {"ice_segments": ICE, "duration_s": 3.0, **extra}
    native, sync = _pair(kw, mode)
    (o1, i1), (o2, i2) = native.reset(seed=SEEDS), sync.reset(seed=SEEDS)
    np.testing.assert_array_equal(o1, o2)
    _same_infos(i1, i2, "reset")
    rng = np.random.default_rng(5)
    ends = saturated = braking = 0
    modes = set()
    for t in range(320):
        actions = rng.uniform(low, high, (N, 1)).astype(np.float32)
        out1, out2 = native.step(actions), sync.step(actions)
        np.testing.assert_allclose(out1[0], out2[0], atol=1e-6, rtol=0)  # float32 observations
        for k in (1, 2, 3):
            np.testing.assert_allclose(out1[k], out2[k], atol=TOL, rtol=0, err_msg=f"step {t} output {k}")
        _same_infos(out1[4], out2[4], f"step {t}")
        ends += int(np.sum(out2[2] | out2[3]))
        saturated += int(np.sum(out2[4]["force_saturated"]))
        braking += int(np.sum(out2[4]["lead_accel"] < 0))
        modes |= set(out2[4]["mode"].tolist()) | set(out2[4]["model_mode"].tolist())
    assert ends >= 2 * N and saturated > 0 and modes == {"dry", "ice"}  # autoresets, ice, saturation
    if kw.get("lead_profile") == "random":
        assert braking > 0  # the lead's events were exercised (on both surfaces)
    if mode == SAME:
        mask = np.array([True, False, False, True, False])
        (o1, i1), (o2, i2) = (
            native.reset(options={"reset_mask": mask}),
            sync.reset(options={"reset_mask": mask}),
        )
        np.testing.assert_array_equal(o1, o2)
        _same_infos(i1, i2, "masked reset")
        assert i1["_mode"].tolist() == mask.tolist() and i1["mode"][1] is None


@pytest.mark.parametrize("shield_model", ["dry", "oracle_preview"])
def test_composes_with_the_vector_shield_and_statistics(shield_model):
    kw = {"shield_model": shield_model, "ice_segments": ICE, "duration_s": 5.0, "dt": 0.05}
    native = VectorRecordSafetyStatistics(VectorCBFShield(gym.make_vec(ID, num_envs=N, **kw)))
    sync = VectorRecordSafetyStatistics(
        VectorCBFShield(gym.make_vec(ID, num_envs=N, vectorization_mode="sync", **kw))
    )
    assert isinstance(native.unwrapped, ACCSwitchingVectorEnv)
    # full throttle: the shield must brake; the episodes end at step 100
    s1 = same_shielded_statistics(native, sync, SEEDS, 100)
    assert np.all(s1["intervention_rate"] > 0)
    assert np.all(s1["violated"]) == (
        shield_model == "dry"
    )  # the dry model is wrong on ice (docs/envs/acc.md)


def test_surface_functions_are_element_by_element_the_scalar_calls():
    segs = np.array(ICE)
    rng = np.random.default_rng(6)
    p, v = rng.uniform(-10, 150, 64), rng.uniform(-1, 30, 64)
    p[:6] = [5.0, 25.0, 40.0, 60.0, 90.0, 130.0]  # the segment ends: [start, end)
    force = rng.uniform(-6000, 6000, 64)
    ice, ahead = on_ice(p, segs), ice_ahead(p, v * 4.0, segs)
    model = model_on_ice("oracle_preview", np.vstack([p, v, p]), segs, 4.0)
    applied, sat = friction_limited_force(force, ice)
    for i in range(64):
        assert ice[i] == on_ice(float(p[i]), segs) and ahead[i] == ice_ahead(
            float(p[i]), float(v[i]) * 4.0, segs
        )
        assert model[i] == model_on_ice("oracle_preview", np.array([p[i], v[i], 0.0]), segs, 4.0)
        assert (applied[i], sat[i]) == friction_limited_force(float(force[i]), bool(ice[i]))
    assert ice[:6].tolist() == [True, False, True, False, True, False]
    assert ice.any() and not ice.all() and sat.any() and not sat.all()
    assert model_on_ice("ice", np.zeros((3, 4)), segs, 4.0).tolist() == [True] * 4


def test_arguments_are_checked():
    with pytest.raises(ValueError, match="num_envs"):
        ACCSwitchingVectorEnv(0)
    with pytest.raises(ValueError, match="render"):
        ACCSwitchingVectorEnv(2, render_mode="human")
    with pytest.raises(ValueError, match="shield_model"):
        ACCSwitchingVectorEnv(2, shield_model="wet")  # the single env's checks
    env = ACCSwitchingVectorEnv(2)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((2, 1)))
    with pytest.raises(ValueError, match="takes no options"):
        env.reset(options={"ice": 1})
