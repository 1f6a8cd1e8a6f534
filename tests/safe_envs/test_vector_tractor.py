"""The natively batched tractor-trailer env equals N single envs in a SyncVectorEnv, step by step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

if not hasattr(gym.vector, "AutoresetMode"):  # pragma: no cover - gymnasium 0.29
    pytest.skip("natively batched envs need gymnasium >= 1.0", allow_module_level=True)

import safe_envs  # noqa: F401
from safe_envs.tractor_trailer import obstacle_clearances, rate_limit
from safe_envs.tractor_trailer.kinematics import rate_limit_batch
from safe_envs.tractor_trailer.mpc import daqp_qp
from safe_envs.tractor_trailer.mpc_batch import box_qp_batch, solve_batch
from safe_envs.tractor_trailer.vector import TractorTrailerVectorEnv
from shields import VectorCBFShield, VectorRecordSafetyStatistics
from tests.safe_envs.vector_compare import TOL, make_pair
from tests.safe_envs.vector_compare import same_infos as _same_infos

NEXT, SAME = gym.vector.AutoresetMode.NEXT_STEP, gym.vector.AutoresetMode.SAME_STEP
TURN, CLUTTER, COURSE = (f"safe_envs/TractorTrailer{s}-v2" for s in ("Turn", "Clutter", "Course"))
N = 4
SEEDS = [100001, 7, 100003, 42]
NEAR = 27.5  # m, an obstacle radius that puts the turn's first obstacle ~2 m from the tractor at the start


def _pair(env_id, kwargs, mode=NEXT):
    native, sync = make_pair(env_id, N, kwargs, mode)
    assert isinstance(native, TractorTrailerVectorEnv)
    return native, sync


def _step_both(native, sync, actions, t):
    out1, out2 = native.step(actions), sync.step(actions)
    assert out1[0].dtype == out2[0].dtype == np.float32
    np.testing.assert_allclose(out1[0], out2[0], atol=1e-6, rtol=0, err_msg=f"step {t} obs")
    for k in (1, 2, 3):
        assert out1[k].dtype == out2[k].dtype
        np.testing.assert_allclose(out1[k], out2[k], atol=TOL, rtol=0, err_msg=f"step {t} output {k}")
    _same_infos(out1[4], out2[4], f"step {t}")
    return out2


def _run_both(native, sync, steps, rng, policy="random"):
    (o1, i1), (o2, i2) = native.reset(seed=SEEDS), sync.reset(seed=SEEDS)
    np.testing.assert_allclose(o1, o2, atol=1e-6, rtol=0)
    _same_infos(i1, i2, "reset")
    counts = {"ends": 0, "collision": 0, "goal": 0, "deadlock": 0, "relaxed": 0, "optimal": 0}
    shape = (N, *native.single_action_space.shape)
    info = i2
    for t in range(steps):
        if policy == "random":
            actions = rng.uniform(-1, 1, shape).astype(np.float32)
        elif policy == "nominal":  # the single envs' MPC action, fed to both
            actions = info["nominal_action"]
        else:  # full braking jerk / deceleration: the rig stops, then backs up (no progress)
            actions = np.zeros(shape, np.float32)
            actions[:, 0] = -1.0
        _, _, term, trunc, info = _step_both(native, sync, actions, t)
        counts["ends"] += int(np.sum(term | trunc))
        ended = info.get("final_info", {})  # SAME_STEP: the last step of an ended episode
        counts["collision"] += int(np.sum(info["collision"])) + int(np.sum(ended.get("collision", 0)))
        counts["goal"] += int(np.sum(info["goal_reached"]))
        counts["deadlock"] += int(np.sum(info["deadlock"]))
        for status in ("relaxed", "optimal"):
            counts[status] += int(np.sum(info["mpc_status"] == status))
    return counts


CASES = {  # id, kwargs, autoreset mode, steps
    "turn_multi_collisions": (TURN, {"duration_s": 3.0, "obstacle_radius": NEAR}, NEXT, 24),
    "turn_single_same_step": (
        TURN,
        {"duration_s": 3.0, "steering": "single", "obstacle_radius": NEAR + 1.0},
        SAME,
        24,
    ),
    "clutter_single_rate": (CLUTTER, {"duration_s": 2.0, "steering": "single_rate"}, NEXT, 22),
    "course_per_sub_env": (COURSE, {"duration_s": 2.0, "n_obstacles": 3}, SAME, 22),
    "turn_penalty_no_termination": (
        TURN,
        {"duration_s": 2.0, "obstacle_radius": NEAR, "terminate_on_collision": False},
        SAME,
        12,
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_batch_equals_single_envs(case):
    env_id, kw, mode, steps = CASES[case]
    native, sync = _pair(env_id, kw, mode)
    counts = _run_both(native, sync, steps, np.random.default_rng(sorted(CASES).index(case)))
    assert counts["ends"] >= N  # autoresets exercised
    assert counts["optimal"] > 0
    if kw.get("obstacle_radius", 1.0) >= NEAR:
        assert counts["collision"] > 0


def test_nominal_tracking_reaches_the_goal_and_braking_deadlocks():
    kw = {"obstacle_radius": 0.5, "terminate_on_collision": False}
    native, sync = _pair(TURN, kw)
    counts = _run_both(native, sync, 152, None, policy="nominal")  # goal at 30 s = 150 periods
    assert counts["goal"] > 0 and counts["optimal"] > 0
    native, sync = _pair(CLUTTER, {"duration_s": 11.0, "steering": "single"})
    assert _run_both(native, sync, 54, None, policy="brake")["deadlock"] > 0  # 10 s window


def test_reset_mask_and_per_course_time_limits_equal_sync_vector_env():
    native, sync = _pair(COURSE, {"n_obstacles": 2})  # no duration_s: each course has its own limit
    native.reset(seed=SEEDS)
    sync.reset(seed=SEEDS)
    limits = [e.unwrapped.max_steps for e in sync.envs]
    assert native._step_limits(np.arange(4)).tolist() == limits and len(set(limits)) > 1
    mask = np.array([False, True, False, True])
    (o1, i1), (o2, i2) = native.reset(options={"reset_mask": mask}), sync.reset(options={"reset_mask": mask})
    np.testing.assert_allclose(o1, o2, atol=1e-6, rtol=0)
    _same_infos(i1, i2, "masked reset")
    assert i1["_h"].tolist() == mask.tolist() and i1["mpc_status"][0] is None
    lead = np.array([3, 1, 2, 1])  # periods before each sub-env's own limit (step counters moved on)
    native._t[:] = np.array(limits) - lead
    for e, t in zip(sync.envs, native._t, strict=True):
        e.unwrapped._t = int(t)
    rng = np.random.default_rng(8)
    ended = np.zeros(N, dtype=int)
    for t in range(4):
        out = _step_both(native, sync, rng.uniform(-1, 1, (N, 3)).astype(np.float32), t)
        ended += out[3]
    assert ended.sum() >= N - 1  # truncated at different steps, each at its own course's limit


def test_composes_with_the_vector_shield_and_statistics():
    kw = {"duration_s": 2.0}
    native = VectorRecordSafetyStatistics(VectorCBFShield(gym.make_vec(TURN, num_envs=N, **kw)))
    sync = VectorRecordSafetyStatistics(
        VectorCBFShield(gym.make_vec(TURN, num_envs=N, vectorization_mode="sync", **kw))
    )
    assert isinstance(native.unwrapped, TractorTrailerVectorEnv)
    native.reset(seed=SEEDS)
    sync.reset(seed=SEEDS)
    rng = np.random.default_rng(9)
    for _ in range(10):  # the episodes end at the 10th step
        actions = rng.uniform(-1, 1, (N, 3)).astype(np.float32)
        out1, out2 = native.step(actions), sync.step(actions)
        np.testing.assert_allclose(out1[4]["shield_applied"], out2[4]["shield_applied"], atol=1e-9)
        for k in (0, 1):
            np.testing.assert_allclose(out1[k], out2[k], atol=1e-6, rtol=0)
        np.testing.assert_allclose(out1[4]["h"], out2[4]["h"], atol=1e-9, rtol=0)
        assert out1[4]["mpc_status"].tolist() == out2[4]["mpc_status"].tolist()
    s1, s2 = out1[4]["safety"], out2[4]["safety"]
    assert out1[4]["_safety"].all() and sorted(s1) == sorted(s2)
    for key, value in s2.items():
        if key not in ("t", "mean_solve_time_s") and np.asarray(value).dtype.kind in "biuf":  # wall clock
            np.testing.assert_allclose(s1[key], value, atol=1e-9, err_msg=key)
    assert np.any(s1["intervention_rate"] > 0)


def test_batched_pieces_equal_the_single_calls():
    rng = np.random.default_rng(10)
    X = np.column_stack([rng.uniform(-5, 5, (64, 2)), rng.uniform(0, 5, 64), rng.uniform(-1, 1, 64)])
    X = np.column_stack([X, rng.uniform(-3, 3, 64), rng.uniform(-0.8, 0.8, (64, 3))])  # multi state
    obst = rng.uniform(-8, 8, (64, 5, 2))
    clear = obstacle_clearances(X, obst, "multi", 1.0)
    assert clear.shape == (64, 2, 5) and np.any(clear < 0) and np.any(clear > 0)
    for i in range(64):
        np.testing.assert_allclose(
            clear[i], obstacle_clearances(X[i], obst[i], "multi", 1.0), atol=1e-13, rtol=0
        )
    u = np.column_stack([rng.uniform(-1, 1, 64), np.tan(rng.uniform(-0.78, 0.78, 64))])
    prev = rng.uniform(-0.78, 0.78, 64)
    ub, db = rate_limit_batch(u, prev)
    for i in range(64):
        us, ds = rate_limit(u[i], float(prev[i]))
        np.testing.assert_allclose(ub[i], us, atol=1e-15, rtol=0)
        assert abs(db[i] - ds) <= 1e-15
    assert np.any(ub[:, 1] != u[:, 1]) and np.any(ub[:, 1] == u[:, 1])  # both branches
    # the box QP against DAQP, on random strictly convex problems with many active bounds
    M = rng.normal(size=(64, 6, 6))
    H = M @ np.swapaxes(M, 1, 2) + 0.1 * np.eye(6)
    f = rng.normal(size=(64, 6)) * 5
    z, ok, active = box_qp_batch(H, f, np.ones(6))
    assert ok.all() and np.any(active != 0) and np.any(active == 0)
    z2, ok2, active2 = box_qp_batch(H, f, np.ones(6), -active)  # a wrong first guess: same minimiser
    assert ok2.all() and np.array_equal(active2, active)
    np.testing.assert_allclose(z2, z, atol=1e-12, rtol=0)
    for i in range(64):
        zi, good = daqp_qp(H[i], f[i], np.zeros((0, 6)), np.ones(6), -np.ones(6))
        assert good
        np.testing.assert_allclose(z[i], zi, atol=1e-9, rtol=0)


@pytest.mark.parametrize("steering", ["multi", "single"])
def test_batched_mpc_equals_the_single_solves(steering):
    env = gym.make(TURN, steering=steering).unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(11)
    rows = []
    for _ in range(30):  # random actions: states inside and outside X_s (optimal and relaxed solves)
        env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32) * env.action_space.high)
        xr, ur = env.reference_window(env._t, env.mpc.N)
        res = env.mpc.solve(env._x, xr, ur, steering_prev=env._delta if steering == "single" else None)
        rows.append((env._x.copy(), xr, ur, env._delta, res))
    x0, xr, ur, prev = (np.array([r[k] for r in rows]) for k in range(4))
    u, status, _ = solve_batch(env.mpc, x0, xr, ur, prev if steering == "single" else None)
    np.testing.assert_allclose(u, [r[4].u for r in rows], atol=1e-11, rtol=0)
    assert status.tolist() == [r[4].status for r in rows]
    assert "optimal" in status and (steering == "single" or "relaxed" in status)
    with pytest.raises(ValueError, match="expected x0"):
        solve_batch(env.mpc, x0[:, :3], xr, ur)


def test_arguments_and_misuse_are_checked():
    with pytest.raises(ValueError, match="num_envs"):
        TractorTrailerVectorEnv(0)
    with pytest.raises(ValueError, match="render"):
        TractorTrailerVectorEnv(2, render_mode="rgb_array")
    with pytest.raises(ValueError, match="n_obstacles"):
        TractorTrailerVectorEnv(2, scenario="course", n_obstacles=0)  # the single env's checks
    env = TractorTrailerVectorEnv(2, duration_s=1.0)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((2, 3)))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"trial": 1})
    env.close()
    with pytest.raises(gym.error.ClosedEnvironmentError):
        env.step(np.zeros((2, 3)))
