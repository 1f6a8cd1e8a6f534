"""The natively batched QuadrotorVIO and ACC envs equal N single envs in a SyncVectorEnv, step by step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

if not hasattr(gym.vector, "AutoresetMode"):  # pragma: no cover - gymnasium 0.29
    pytest.skip("natively batched envs need gymnasium >= 1.0", allow_module_level=True)

import safe_envs  # noqa: F401
import shields.filters
from safe_envs.acc import ACCParams, clf_action, clf_force, plant_rhs
from safe_envs.acc.vector import ACCVectorEnv
from safe_envs.quadrotor import QuadrotorVIOParams
from safe_envs.quadrotor.vector import QuadrotorVIOVectorEnv
from shields import VectorCBFShield, VectorRecordSafetyStatistics
from tests.safe_envs.vector_compare import TOL, make_pair, same_shielded_statistics, same_step
from tests.safe_envs.vector_compare import same_infos as _same_infos

QUAD = "safe_envs/QuadrotorVIO-v2"
NEXT, SAME = gym.vector.AutoresetMode.NEXT_STEP, gym.vector.AutoresetMode.SAME_STEP
N = 5
# 1 s episodes; frequent jumps (the rare branch) and a large goal radius (terminations mid-episode)
BUSY = {
    "duration_s": 1.0,
    "params": QuadrotorVIOParams().with_(vio={"jump_rate_hz": 3.0, "jump_rate_near_hz": 10.0}),
    "goal_radius": 8.5,
}
IDEAL = {"duration_s": 0.6, "ideal": True, "normalize_action": False}  # ideal: no delay
SEEDS = [3, 11, 100001, 7, 42]


def _pair(kwargs, mode=NEXT):
    native, sync = make_pair(QUAD, N, kwargs, mode)
    return native, sync


def _run_both(native, sync, steps, rng, scale):
    (o1, i1), (o2, i2) = native.reset(seed=SEEDS), sync.reset(seed=SEEDS)
    np.testing.assert_allclose(o1, o2, atol=1e-6, rtol=0)
    _same_infos(i1, i2, "reset")
    ends = jumps = 0
    for t in range(steps):
        actions = (rng.uniform(-1, 1, (N, 2)) * scale).astype(np.float32)
        out1, out2 = native.step(actions), sync.step(actions)
        same_step(out1, out2, f"step {t}")
        ends += int(np.sum(out2[2] | out2[3]))
        jumps += int(np.sum(out2[4]["estimate_jump"]))
    return ends, jumps


def test_next_step_batch_equals_single_envs_with_jumps_and_terminations():
    native, sync = _pair(BUSY)
    assert isinstance(native, QuadrotorVIOVectorEnv)
    ends, jumps = _run_both(native, sync, 130, np.random.default_rng(0), 1.0)
    assert ends >= N + 2 and jumps >= 5  # autoresets and the jump branch were exercised


def test_ideal_plant_in_physical_units_equals_single_envs():
    native, sync = _pair(IDEAL)
    ends, _ = _run_both(native, sync, 70, np.random.default_rng(1), native.single.u_max)
    assert ends >= 2 * N


def test_same_step_autoreset_and_reset_mask_equal_sync_vector_env():
    native, sync = _pair(BUSY, SAME)
    ends, _ = _run_both(native, sync, 60, np.random.default_rng(2), 1.0)
    assert ends >= N
    mask = np.array([False, True, False, False, True])
    (o1, i1), (o2, i2) = native.reset(options={"reset_mask": mask}), sync.reset(options={"reset_mask": mask})
    np.testing.assert_allclose(o1, o2, atol=1e-6, rtol=0)
    _same_infos(i1, i2, "masked reset")
    assert i1["_h"].tolist() == mask.tolist()


def test_composes_with_the_vector_shield_and_statistics_one_batched_solve_per_step(monkeypatch):
    kw = {"duration_s": 0.8}
    native = VectorRecordSafetyStatistics(VectorCBFShield(gym.make_vec(QUAD, num_envs=N, **kw)))
    sync = VectorRecordSafetyStatistics(
        VectorCBFShield(gym.make_vec(QUAD, num_envs=N, vectorization_mode="sync", **kw))
    )
    assert isinstance(native.unwrapped, QuadrotorVIOVectorEnv)
    calls = []
    solve = shields.filters.solve_batch  # the QP filter's batch solve (shields.filters.QPFilter)
    monkeypatch.setattr(shields.filters, "solve_batch", lambda *a, **k: calls.append(1) or solve(*a, **k))
    native.reset(seed=SEEDS)
    sync.reset(seed=SEEDS)
    toward = np.array([[-1.0, 0.0]], np.float32)  # full acceleration along -x, through some obstacles
    for _ in range(40):  # 0.8 s: the episodes end at the 40th step
        n_before = len(calls)
        out1 = native.step(np.repeat(toward, N, axis=0))
        assert len(calls) == n_before + 1
        out2 = sync.step(np.repeat(toward, N, axis=0))
        np.testing.assert_allclose(out1[4]["shield_applied"], out2[4]["shield_applied"], atol=1e-9)
        np.testing.assert_allclose(out1[1], out2[1], atol=1e-9, rtol=0)
    s1, s2 = out1[4]["safety"], out2[4]["safety"]
    assert out1[4]["_safety"].all()
    for key in ("l", "violated", "min_h", "intervention_rate", "mean_correction"):
        np.testing.assert_allclose(s1[key], s2[key], atol=1e-9, err_msg=key)
    assert np.any(s1["intervention_rate"] > 0)


def test_arguments_and_misuse_are_checked():
    with pytest.raises(ValueError, match="num_envs"):
        QuadrotorVIOVectorEnv(0)
    with pytest.raises(ValueError, match="autoreset_mode"):
        QuadrotorVIOVectorEnv(2, autoreset_mode="Disabled")
    with pytest.raises(ValueError, match="render"):
        QuadrotorVIOVectorEnv(2, render_mode="rgb_array")
    with pytest.raises(ValueError, match="goal_radius"):
        QuadrotorVIOVectorEnv(2, goal_radius=-1.0)  # the single env's checks
    with pytest.raises(TypeError, match="wind_speed"):
        QuadrotorVIOVectorEnv(2, wind_speed=3.0)
    env = QuadrotorVIOVectorEnv(2)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((2, 2)))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 2)))
    strict = QuadrotorVIOVectorEnv(2, strict_actions=True)
    strict.reset(seed=0)
    with pytest.raises(ValueError, match=r"sub-envs \[1\] are outside the action space"):
        strict.step(np.array([[0.0, 0.0], [2.0, 0.0]]))
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"trail": 1})
    obs, info = env.reset(seed=[5, 6], options={"trial": 2})
    single = gym.make(QUAD, trial=2)
    np.testing.assert_allclose(obs[1], single.reset(seed=6)[0], atol=1e-6)
    env.close()
    with pytest.raises(gym.error.ClosedEnvironmentError):
        env.step(np.zeros((2, 2)))
    env.reset(seed=0)  # as a single env: reset after close starts again
    assert env.step(np.zeros((2, 2)))[0].shape == (2, 8)


ACC_CASES = {
    # seeded starts and lead profile, estimate noise, crashes under full throttle (terminations)
    "random_lead": {"randomize_start": True, "lead_profile": "random", "state_noise_std": 0.3},
    "random_lead_jerk": {"lead_profile": "random", "lead_jerk_bound": 30.0},
    "constant_lead": {"randomize_start": True, "state_noise_std": 0.3},
    "constant_lead_fixed_start": {"sampled_data": False},
}


def _acc_lead_brakes(kwargs):
    """The random lead's first event starts at period 50-199: short periods bring it into 2 s."""
    return kwargs.get("lead_profile") == "random"


@pytest.mark.parametrize("case", sorted(ACC_CASES))
def test_acc_batch_equals_single_envs(case):
    kw = {**ACC_CASES[case], "duration_s": 2.0, "dt": 0.01 if _acc_lead_brakes(ACC_CASES[case]) else 0.1}
    native = ACCVectorEnv(N, **kw)
    sync = gym.vector.SyncVectorEnv([lambda: gym.make("safe_envs/ACC-v2", **kw)] * N)
    (o1, i1), (o2, i2) = native.reset(seed=SEEDS), sync.reset(seed=SEEDS)
    np.testing.assert_array_equal(o1, o2)
    _same_infos(i1, i2, "reset")
    width = 4 if kw.get("lead_profile") == "random" else 3
    assert i1["state_estimate"].shape == (N, width) and i1["safety_params"].shape[0] == N
    rng = np.random.default_rng(3)
    ends = braking = 0
    for t in range(450 if _acc_lead_brakes(kw) else 45):
        actions = rng.uniform(0.5, 1.0, (N, 1)).astype(np.float32)
        out1, out2 = native.step(actions), sync.step(actions)
        np.testing.assert_array_equal(out1[0], out2[0])
        for k in (1, 2, 3):
            np.testing.assert_allclose(out1[k], out2[k], atol=TOL, rtol=0, err_msg=f"step {t} output {k}")
        _same_infos(out1[4], out2[4], f"step {t}")
        ends += int(np.sum(out2[2] | out2[3]))
        braking += int(np.sum(out2[4]["lead_accel"] < 0))
    assert ends >= 2 * N  # autoresets were exercised
    if _acc_lead_brakes(kw):
        assert braking > 0  # the lead's events (and the jerk-bounded â_L) were exercised
    with pytest.raises(ValueError, match="at least one"):
        native.reset(options={"reset_mask": np.zeros(N, dtype=bool)})


@pytest.mark.parametrize("lead", ["constant", "random"])
def test_acc_composes_with_the_vector_shield_and_statistics(lead):
    kw = {"lead_profile": lead, "randomize_start": True, "duration_s": 6.0, "dt": 0.1}
    native = VectorRecordSafetyStatistics(VectorCBFShield(ACCVectorEnv(N, **kw)))
    sync = VectorRecordSafetyStatistics(
        VectorCBFShield(gym.make_vec("safe_envs/ACC-v2", num_envs=N, vectorization_mode="sync", **kw))
    )
    # full throttle: the shield must brake; the episodes end at step 60
    s1 = same_shielded_statistics(native, sync, SEEDS, 60)
    assert np.any(s1["intervention_rate"] > 0) and not np.any(s1["violated"])


def test_acc_plant_and_controller_rows_equal_the_single_state_calls():
    # the batched env's plant and CLF: each row bit-identical to the scalar call, branches included
    P = ACCParams()
    rng = np.random.default_rng(4)
    S = np.column_stack(
        [rng.uniform(0, 50, 64), rng.uniform(0, 30, 64), rng.uniform(0, 100, 64), rng.uniform(0, 20, 64)]
    )
    S[:8, 1] = 0.0  # stopped ego (braking is held)
    S[4:12, 3] = 0.0  # stopped lead
    S[12, 1] = P.vd  # e = 0
    force, a_lead = rng.uniform(-5000, 5000, 64), rng.uniform(-3, 1.5, 64)
    batch = plant_rhs(S.T, force, a_lead, P, None, 1.3, 0.7).T  # one column per car
    clipped = plant_rhs(S.T, force, a_lead, P, 1.0).T
    for i in range(64):
        np.testing.assert_array_equal(batch[i], plant_rhs(S[i], force[i], a_lead[i], P, None, 1.3, 0.7))
        np.testing.assert_array_equal(clipped[i], plant_rhs(S[i], force[i], a_lead[i], P, 1.0))
    assert (
        np.any(batch[:8, 1] == 0.0) and np.any(batch[4:12, 3] == 0.0) and np.all(np.abs(clipped[:, 3]) <= 1.0)
    )
    v = np.concatenate([S[:, 1], [np.nan, P.vd]])
    u, a = clf_force(v, P), clf_action(v, P, P.u_max, 1.0)
    assert a.shape == (66, 1) and a.dtype == np.float32
    for i in range(66):
        assert (u[i] == clf_force(float(v[i]), P)) and a[i, 0] == clf_action(float(v[i]), P, P.u_max, 1.0)[0]
    assert u[-2] == 0.0 and np.any(u > 0) and np.any(u < 0)


def test_bench_vector_script_runs(capsys):
    from scripts.bench_vector import batched_ids, main

    assert {QUAD, "safe_envs/ACC-v2"} <= set(batched_ids())
    main(["--envs", QUAD, "safe_envs/ACC-v2", "--num-envs", "3", "--steps", "2", "--sync-steps", "1"])
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith(("QuadrotorVIO-v2", "ACC-v2"))]
    assert len(rows) == 2 and all(line.count("x") == 2 for line in rows)  # two ratios (bare, shielded)
