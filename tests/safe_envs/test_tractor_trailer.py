"""Tractor-trailer model, shield model, geometry, courses and env (T §4.5–4.6)."""

from __future__ import annotations

import copy
import inspect
import math
import re

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.tractor_trailer import (
    BODY_WIDTH,
    D1,
    D2,
    L1,
    L2,
    OBSTACLE_RADIUS,
    TractorTrailerEnv,
    TractorTrailerParams,
    obstacle_clearances,
    plant_step,
    protected_radius,
    random_course,
    trailer_point,
    ttr_safety_model,
    ttr_spec,
    turn_course,
)
from safe_envs.tractor_trailer.env import DEPRECATED_PARAMS, KEPT_PARAMS
from safe_envs.tractor_trailer.safety_model import ANY_POLICY, sampled_barriers, state_set_barriers
from shields import CBFShield, RecordSafetyStatistics


def _random_state(rng, steering="multi"):
    spec = ttr_spec(steering)
    x = np.zeros(spec.n)
    i = spec.idx
    x[0], x[1] = rng.uniform(-3, 3, 2)
    x[i["v"]] = rng.uniform(1.0, 4.0)
    x[i["theta"]] = rng.uniform(-np.pi, np.pi)
    x[i["psi"]] = rng.uniform(-0.5, 0.5)
    for k in ("a", "delta1", "delta2"):
        if k in i:
            x[i[k]] = rng.uniform(-0.5, 0.5)
    return x


def _trajectory_h(sm, index, x0, u, p, dt, steps):
    """h along a plant trajectory with constant input, fine RK4 (the true plant, not the model)."""
    xs = [x0]
    for _ in range(steps):
        xs.append(plant_step(xs[-1], u, "multi", dt=dt, substeps=4, steering_stops=False))
    return np.array([sm.barrier_values(x, p)[index] for x in xs]), xs


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lie_derivatives_match_finite_differences_along_plant_trajectories(seed):
    rng = np.random.default_rng(seed)
    sm = ttr_safety_model("multi", 2)
    p = np.array([6.0, 4.0, -5.0, 3.0])
    x0 = _random_state(rng)
    u = rng.uniform(-1, 1, 3) * np.array([2.5, 1.5, 0.5])
    d = 2e-3
    for index, order in ((0, 3), (1, 3), (2, 2), (3, 2)):
        assert sm.relative_degrees[index] == order
        h, xs = _trajectory_h(sm, index, x0, u, p, d, 4)
        xc = xs[2]  # centre of the stencil
        lie, row = sm.lie_derivatives(index, xc, p)
        deriv = lie[order] + row @ u  # automatic h^(r) = Lf^r h + Lg Lf^{r-1} h u
        if order == 3:
            fd = (h[4] - 2 * h[3] + 2 * h[1] - h[0]) / (2 * d**3)
        else:
            fd = (h[3] - 2 * h[2] + h[1]) / d**2
        assert deriv == pytest.approx(fd, rel=2e-3, abs=2e-3), (index, deriv, fd)
        # lower derivatives carry no input and match too
        fd1 = (h[3] - h[1]) / (2 * d)
        assert lie[1] == pytest.approx(fd1, rel=1e-4, abs=1e-4)
        assert np.all(sm.lie_derivatives(index, xc, p)[0][0] == sm.barrier_values(xc, p)[index])


def test_decoupling_matrix_structure_multi():
    """T §4.5: tractor rows see J and ω1 only, trailer rows see ω2 only (rank 2)."""
    assert ttr_safety_model("multi", 8).relative_degrees == (3,) * 8 + (2,) * 8  # the thesis's model
    sm = ttr_safety_model("multi", 8, **ANY_POLICY)  # the env's
    base = (3,) * 8 + (2,) * 8 + (2, 2) + (1,) * 6 + (2, 2)
    assert sm.relative_degrees == base + (3,) * 8 + (2,) * 8 + (3,) * 8 + (2,) * 4  # then the sampled rows
    assert sm.barrier_names[16:26] == tuple(b.name for b in state_set_barriers())
    assert sm.barrier_names[26:] == tuple(b.name for b in sampled_barriers(8))
    rng = np.random.default_rng(5)
    for _ in range(20):
        x = _random_state(rng)
        p = rng.uniform(-20, 20, 16)
        c = sm.constraints(x, p)
        E = -c.A
        assert np.all(E[:8, 2] == 0.0)  # tractor rows: no ω2
        assert np.all(np.abs(E[:8, :2]).max(axis=1) > 0)
        assert np.all(E[8:16, 1] == 0.0)  # trailer rows: ω2, and J through the speed term c v² (no ω1)
        assert np.all(np.abs(E[8:16, 0]) > 0) or x[2] == 0.0
        assert np.all(np.abs(E[8:16, 2]) > 0)
        assert np.all(E[16:20, 1:] == 0.0)  # speed and acceleration rows: J only
        assert np.all(E[20:22] * [1, 0, 1] == 0.0) and np.all(E[22:24] * [1, 1, 0] == 0.0)
        assert np.all(np.abs(E[24:26, 1:]).min(axis=1) > 0)  # hitch rows: both steering rates (and J)
        # the sampled-data rows share their barrier's decoupling structure
        assert np.all(E[26:34, 2] == 0.0) and np.all(E[34:42, :2] == 0.0) and np.all(E[42:50, 2] == 0.0)
        assert np.all(E[50:52, 1:] == 0.0) and np.all(np.abs(E[52:54, 1:]).min(axis=1) > 0)
        assert np.linalg.matrix_rank(E[[0, 8]]) == 2


def test_ssttr_structure_spec_model_vs_five_state_model():
    """SSTTR with δ1 a state (u = [a, ω1]): the tractor ECBF row sees a only; the five-state model sees both."""
    rng = np.random.default_rng(0)
    sm = ttr_safety_model("single_rate", 2, "tractor", "ecbf", (1.0, 2.0))
    smt = ttr_safety_model("single", 2, "tractor", "ecbf", (1.0, 2.0))
    assert sm.relative_degrees == (2, 2) and smt.relative_degrees == (2, 2)
    x, xt = _random_state(rng, "single_rate"), _random_state(rng, "single")
    p = np.array([5.0, 5.0, -5.0, 2.0])
    assert np.all(sm.constraints(x, p).A[:, 1] == 0.0)
    assert np.all(np.abs(smt.constraints(xt, p).A) > 0)


def test_cascade_gains_and_ecbf_option():
    sm = ttr_safety_model("multi", 2)
    assert sm.barriers[0].ecbf_gains == pytest.approx((4.0, 8.0, 5.0))  # (s+1)(s+2)^2
    assert sm.barriers[2].ecbf_gains == pytest.approx((16.0, 8.0))  # (s+4)^2
    with pytest.raises(ValueError, match="poles"):
        ttr_safety_model("multi", 2, "both", "ecbf", (1.0, 2.0, 2.0), (4.0, 4.0))


def test_plant_substeps_are_accurate():
    x = turn_course("multi").x0.copy()
    u = np.array([0.5, 0.8, -0.3])
    fine = plant_step(x, u, "multi", substeps=64, steering_stops=False)
    used = plant_step(x, u, "multi", steering_stops=False)
    assert np.max(np.abs(fine - used)) < 1e-7


def test_protected_radius_is_a_tight_lower_bound_that_clears_the_default_disc():
    """With h1 >= 0 and h2 >= 0 no body comes nearer than protected_radius() to an obstacle centre."""
    tractor_bound, trailer_bound = protected_radius()
    assert min(tractor_bound, trailer_bound) > OBSTACLE_RADIUS  # the default disc is provably cleared
    rng = np.random.default_rng(1)
    obs = np.zeros((1, 2))
    worst = np.array([np.inf, np.inf])
    for _ in range(20000):
        x = _random_state(rng)
        x[0], x[1] = rng.uniform(-9, 9, 2)
        x[5] = rng.uniform(-0.784, 0.784)
        p2 = np.array(trailer_point(x, "multi"))
        if np.hypot(x[0], x[1]) >= D1 and np.hypot(*p2) >= D2:
            worst = np.minimum(worst, obstacle_clearances(x, obs, "multi", radius=0.0)[:, 0])
    assert worst[0] >= tractor_bound - 1e-12 and worst[1] >= trailer_bound - 1e-12
    # tight: the trailer axis as the base of the triangle (d2, d1, l2), obstacle at its apex
    s = (L2**2 + D2**2 - D1**2) / (2 * L2)
    height = math.sqrt(D2**2 - s**2)
    x = np.zeros(8)
    x[0], x[1] = L2 - s, height  # p1; theta = psi = 0 puts p2 at (-s, height)
    np.testing.assert_allclose(np.hypot(*trailer_point(x, "multi")), D2)
    np.testing.assert_allclose(np.hypot(x[0], x[1]), D1)
    np.testing.assert_allclose(obstacle_clearances(x, obs, "multi", radius=0.0)[1, 0], trailer_bound)
    # tight: the tractor's front corner pointing at the obstacle, p1 on the d1 circle
    corner = math.atan2(BODY_WIDTH / 2, L1)
    x = np.zeros(8)
    x[0], x[1] = -D1 * math.cos(corner), -D1 * math.sin(corner)  # heading 0, corner direction at +corner
    np.testing.assert_allclose(obstacle_clearances(x, obs, "multi", radius=0.0)[0, 0], tractor_bound)


def test_collision_geometry():
    x = np.zeros(8)  # tractor rear axle at origin heading +x, trailer behind
    obs = np.array([[1.25, 0.0], [1.25, 2.4], [-3.0, 0.0], [20.0, 0.0]])
    c = obstacle_clearances(x, obs, "multi", radius=1.0)
    assert c[0, 0] == pytest.approx(-1.0)  # centre inside the tractor
    assert c[0, 1] == pytest.approx(2.4 - 1.25 - 1.0)
    assert c[1, 2] == pytest.approx(-1.0)  # inside the trailer
    assert c[0, 3] == pytest.approx(20 - 2.5 - 1.0)


@pytest.mark.parametrize("seed", range(12))
def test_course_generator_leaves_a_collision_free_corridor(seed):
    rng = np.random.default_rng(seed)
    c = random_course(rng, "multi", 8)
    assert c.obstacles.shape == (8, 2) and 3 <= c.n_real <= 8
    real = c.obstacles[: c.n_real]
    assert np.all(c.obstacles[c.n_real :] > 5e3)  # padding far away
    d = np.linalg.norm(c.corridor[:, None] - real[None], axis=2)
    assert d.min() >= D1 + 0.5
    # the corridor starts at the reference start, ends at the goal, and is drivable (radius >= 5 m)
    assert np.allclose(c.corridor[0], c.ref_states[0, :2], atol=1e-6)
    assert np.allclose(c.corridor[-1], c.ref_states[c.goal_index, :2], atol=1e-6)
    seg = np.diff(c.corridor, axis=0)
    heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    curvature = np.abs(np.diff(heading)) / np.linalg.norm(seg[1:], axis=1)
    assert curvature.max() < 1 / 5.0
    # obstacles really are on (near) the reference path
    dref = np.linalg.norm(c.ref_states[:, None, :2] - real[None], axis=2).min(axis=0)
    assert np.all(dref <= 1.6)


@pytest.mark.parametrize("n_obstacles", [1, 2])
def test_course_with_fewer_than_three_obstacles(n_obstacles):
    c = random_course(np.random.default_rng(0), "multi", n_obstacles)
    assert c.obstacles.shape == (n_obstacles, 2) and 1 <= c.n_real <= n_obstacles
    with pytest.raises(ValueError, match="n_obstacles"):
        random_course(np.random.default_rng(0), "multi", 0)


def test_course_is_seeded():
    env = gym.make("safe_envs/TractorTrailerCourse-v2")
    env.reset(seed=3)
    a = env.unwrapped.obstacles.copy()
    env.reset(seed=3)
    np.testing.assert_array_equal(a, env.unwrapped.obstacles)
    env.reset(seed=4)
    assert not np.array_equal(a, env.unwrapped.obstacles)


def test_info_has_both_bodies_and_every_obstacle():
    env = gym.make("safe_envs/TractorTrailerClutter-v2", steering="single")
    _, info = env.reset(seed=0)
    assert info["h_tractor"].shape == (8,) and info["h_trailer"].shape == (8,)
    assert info["h"].shape == (8,)  # SSTTR default shields the tractor only
    np.testing.assert_allclose(info["h"], info["h_tractor"], rtol=1e-9)
    assert info["penetration"] == 0.0 and info["collision"] is False
    env = gym.make("safe_envs/TractorTrailerClutter-v2")
    _, info = env.reset(seed=0)
    bodies = np.concatenate([info["h_tractor"], info["h_trailer"]])
    np.testing.assert_allclose(info["h"][:16], bodies, rtol=1e-9)  # then the ten state-set barriers
    assert info["h"].shape == (54,) and info["deadlock"] is False  # 16 + 10 + the 28 sampled-data barriers


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="steering"):
        TractorTrailerEnv(steering="double")
    with pytest.raises(ValueError, match="scenario"):
        TractorTrailerEnv(scenario="maze")
    with pytest.raises(ValueError, match="obstacle_radius"):
        TractorTrailerEnv(obstacle_radius=-1.0)
    with pytest.raises(ValueError, match="obstacle_radius"):
        TractorTrailerEnv(obstacle_radius=float("nan"))
    with pytest.raises(ValueError, match="n_obstacles"):
        TractorTrailerEnv(scenario="course", n_obstacles=17)
    with pytest.raises(ValueError, match=r"tractor_gains\[1\]"):
        TractorTrailerParams(tractor_gains=[1.0, -2.0, 2.0])
    with pytest.raises(TypeError, match="trailer_gains"):
        TractorTrailerParams().with_(trailer_gains=4.0)
    with pytest.raises(TypeError, match="normalize_action"):
        TractorTrailerEnv(normalize_action="no")
    with pytest.raises(ValueError, match="duration_s"):
        TractorTrailerEnv(duration_s=0.0)
    with pytest.raises(ValueError, match="render_mode"):
        TractorTrailerEnv(render_mode="ansi")


def test_unknown_kwargs_raise():
    with pytest.raises(TypeError, match="max_speed"):
        TractorTrailerEnv(max_speed=3.0)
    with pytest.raises(TypeError, match="max_speed"):
        gym.make("safe_envs/TractorTrailerTurn-v2", max_speed=3.0)


def test_params_dataclass_and_flat_keywords_build_the_same_env():
    with pytest.warns(DeprecationWarning, match=r"set TractorTrailerParams\.(shielded_bodies|tractor_gains)"):
        flat = TractorTrailerEnv(
            "clutter", steering="single_rate", shielded_bodies="both", tractor_gains=[1.0, 3.0]
        )
    params = TractorTrailerParams(steering="single_rate", shielded_bodies="both", tractor_gains=(1.0, 3.0))
    env = TractorTrailerEnv("clutter", params=params)
    assert flat.params == env.params == params
    assert env.safety_model is flat.safety_model  # same cached model: same arguments
    assert env.safety_model.barriers[0].gains == (1.0, 3.0) and len(env.safety_model.barriers) == 16
    o1, i1 = flat.reset(seed=1)
    o2, i2 = env.reset(seed=1)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(i1["nominal_action"], i2["nominal_action"])
    # a kept flat knob given replaces its field of params=; None keeps the value there
    assert TractorTrailerEnv("course", params=params, n_obstacles=4).params == params.with_(n_obstacles=4)
    with pytest.raises(TypeError, match="params"):
        TractorTrailerEnv(params={"steering": "single"})
    with pytest.raises(TypeError, match=r"unexpected keyword arguments \['max_sped'\]"):
        TractorTrailerEnv(max_sped=3.0)
    with pytest.raises(AttributeError):
        params.steering = "multi"  # frozen
    # the kept knobs default to None (the value in params); the others are deprecated
    sig = inspect.signature(TractorTrailerEnv.__init__).parameters
    assert all(sig[name].default is None for name in KEPT_PARAMS)
    assert set(KEPT_PARAMS) | set(DEPRECATED_PARAMS) == set(TractorTrailerParams.__dataclass_fields__)
    assert not set(DEPRECATED_PARAMS) & set(sig)


def test_arguments_table_lists_exactly_the_keywords():
    doc = TractorTrailerEnv.__doc__ or ""
    table = doc[doc.index("## Arguments") : doc.index("The other fields of ``params``")]
    names = re.findall(r"^\s*\| ``(\w+)`` \|", table, flags=re.M)
    sig = inspect.signature(TractorTrailerEnv.__init__).parameters
    assert names == [n for n, p in sig.items() if n != "self" and p.kind is not p.VAR_KEYWORD]
    rest = doc[doc.index("The other fields of ``params``") : doc.index("## Version History")]
    assert re.findall(r"^\s*\| ``(\w+)`` \|", rest, flags=re.M) == list(DEPRECATED_PARAMS)


def test_env_deep_copies_and_the_copy_continues_identically():
    env = gym.make("safe_envs/TractorTrailerCourse-v2", n_obstacles=4).unwrapped
    _, info = env.reset(seed=2)
    for _ in range(3):
        _, _, _, _, info = env.step(info["nominal_action"])
    twin = copy.deepcopy(env)
    assert twin.mpc is not env.mpc and twin.course is not env.course
    a = np.array([0.3, -0.2, 0.1], dtype=np.float32)
    for _ in range(4):
        o1, r1, _, _, i1 = env.step(a)
        o2, r2, _, _, i2 = twin.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2
        np.testing.assert_array_equal(i1["h"], i2["h"])
        np.testing.assert_array_equal(i1["nominal_action"], i2["nominal_action"])
    env.reset(seed=5)
    twin.reset(seed=5)
    np.testing.assert_array_equal(env.obstacles, twin.obstacles)  # the copied generator draws alike


def test_time_limit_follows_the_course_or_duration_s():
    env = gym.make("safe_envs/TractorTrailerCourse-v2", n_obstacles=4).unwrapped
    limits = set()
    for seed in (3, 4):
        env.reset(seed=seed)
        assert env.max_steps == env.course.goal_index + round(15.0 / 0.2)
        limits.add(env.max_steps)
    assert len(limits) == 2  # it depends on the course
    env = gym.make("safe_envs/TractorTrailerTurn-v2", duration_s=2.0, terminate_on_collision=False)
    _, info = env.reset(seed=0)
    steps, trunc = 0, False
    while not trunc:
        _, _, term, trunc, info = env.step(info["nominal_action"])
        steps += 1
        assert not term
    assert steps == 10  # 2 s of 0.2 s periods


def test_unshielded_mpc_collides_in_the_turn():
    env = gym.make("safe_envs/TractorTrailerTurn-v2")
    _, info = env.reset(seed=0)
    for _ in range(120):
        _, _, term, trunc, info = env.step(info["nominal_action"])
        if term or trunc:
            break
    assert info["collision"] and info["penetration"] > 0


def test_short_shielded_run_in_the_turn_has_no_collision():
    """MSTTR + multiple CBFs past both turn obstacles (steps 0–90 of 146)."""
    env = CBFShield(gym.make("safe_envs/TractorTrailerTurn-v2", normalize_action=False))
    _, info = env.reset(seed=0)
    min_h = np.inf
    for _ in range(90):
        _, _, term, trunc, info = env.step(info["nominal_action"])
        assert not info["collision"]
        min_h = min(min_h, float(np.min(info["h"])))
        assert info["shield_status"] == "optimal"
        if term or trunc:
            break
    assert min_h > -1e-3
    assert np.min(info["h_trailer"]) < 5.0  # m: it did pass near the obstacles


def test_state_set_barrier_derivatives_match_finite_differences():
    """The ten state-set barriers: derived relative degree and h^(r) against finite differences."""
    rng = np.random.default_rng(7)
    sm = ttr_safety_model("multi", 1, **ANY_POLICY)
    p = np.array([30.0, 30.0])
    d = 2e-3
    for _ in range(3):
        x0 = _random_state(rng)
        u = rng.uniform(-1, 1, 3) * np.array([2.5, 1.5, 0.5])
        for index in range(2, 12):
            order = sm.relative_degrees[index]
            h, xs = _trajectory_h(sm, index, x0, u, p, d, 4)
            lie, row = sm.lie_derivatives(index, xs[2], p)
            fd = (h[3] - h[1]) / (2 * d) if order == 1 else (h[3] - 2 * h[2] + h[1]) / d**2
            assert lie[order] + row @ u == pytest.approx(fd, rel=1e-3, abs=1e-3), sm.barrier_names[index]
            assert np.abs(row).max() > 0  # every state row sees an input at its relative degree


def _shielded(env_id, **kwargs):
    return RecordSafetyStatistics(CBFShield(gym.make(env_id, **kwargs)))


@pytest.mark.parametrize("policy", ["random", "bangbang", "adversary"])
def test_shield_keeps_any_policy_clear_of_obstacles_and_in_the_state_set(policy):
    """An aggressive policy on a procedural course: no collision, no barrier violation, state in X."""
    from safe_envs.evaluation.runner import run_episode

    env = _shielded("safe_envs/TractorTrailerCourse-v2", n_obstacles=4, duration_s=40.0)
    r = run_episode(env, policy, seed=100, record=True)
    assert r.steps == 200
    assert not r.stats["collision"] and not r.stats["violated"]
    assert not any(i["state_bound_violation"] for i in r.infos)
    assert r.stats["relaxed_steps"] == 0


def test_deadlock_fires_on_a_stall_and_not_on_a_normal_run():
    env = _shielded("safe_envs/TractorTrailerTurn-v2", duration_s=20.0)
    _, info = env.reset(seed=0)
    brake = env.action_space.low.copy()  # full braking: the shield brings the tractor to rest
    flags = []
    for _ in range(100):
        _, _, term, trunc, info = env.step(brake)
        flags.append(info["deadlock"])
    assert trunc and not any(flags[:50]) and all(flags[-10:])  # 10 s window: never before step 50
    assert info["safety"]["deadlock_steps"] == sum(flags) > 0
    _, info = env.reset(seed=0)
    while True:
        _, _, term, trunc, info = env.step(info["nominal_action"])
        assert not info["deadlock"]
        if term or trunc:
            break
    assert info["safety"]["deadlock_steps"] == 0


def test_qp_weights_steer_by_default_and_the_thesis_weighting_on_request():
    steer = ttr_safety_model("multi", 1, normalized=True, **ANY_POLICY)
    thesis = ttr_safety_model("multi", 1, normalized=True)
    np.testing.assert_allclose(thesis.input_weights, [6.25, 2.25, 0.25])  # identity in physical units
    np.testing.assert_allclose(steer.input_weights, [16 * 6.25, 2.25, 0.25])
    assert ttr_safety_model("single", 1, normalized=True).input_weights is not None
    with pytest.raises(ValueError, match="qp_weights"):
        ttr_safety_model("single", 1, qp_weights="steer")


def test_relaxation_tiers_and_braking_to_rest_without_reverse_creep():
    """State rows first, hitch next, obstacles last; a rig braked to rest (hitch rows without input,
    ``speed_lo`` at ``v = 0`` exactly, no creep allowed) is never relaxed and never reverses."""
    sm = ttr_safety_model("multi", 2, **ANY_POLICY)
    assert sm.priorities == (0,) * 4 + (2,) * 8 + (1, 1) + (0,) * 4 + (-1,) * 2 + (2, 2, 1, 1)  # sampled rows
    env = _shielded("safe_envs/TractorTrailerTurn-v2", duration_s=20.0)
    _, info = env.reset(seed=0)
    brake = env.action_space.low.copy()
    statuses, speeds = [], []
    for _ in range(60):
        _, _, _, _, info = env.step(brake)
        statuses.append(info["shield_status"])
        speeds.append(float(info["state_estimate"][2]))
    assert speeds[-1] < 1e-3  # at rest
    assert "relaxed" not in statuses and min(speeds) >= -1e-6


def test_hitch_rows_at_rest_on_their_boundary_hold():
    """At ``v = 0`` the hitch rows lose their input (a vanished row, ``b = k¹k² h``): on the boundary,
    rounding makes ``b ≈ −1e-12``; the filter holds it (absolute tolerance 1e-9), no relaxation."""
    from safe_envs.tractor_trailer.kinematics import STEERING_STOP
    from safe_envs.tractor_trailer.safety_model import MARGIN_HITCH
    from shields import QPFilter

    sm = ttr_safety_model("multi", 1, normalized=True, **ANY_POLICY)
    flt = QPFilter(sm.u_low, sm.u_high, weights=sm.input_weights, priorities=sm.priorities)
    for psi in (STEERING_STOP - MARGIN_HITCH + 1e-13, -(STEERING_STOP - MARGIN_HITCH + 1e-13)):
        x = np.array([0.0, 0.0, 0.0, 0.0, 0.3, psi, 0.1, -0.2])
        c = sm.constraints(x, np.array([40.0, 40.0]))
        hitch = [sm.barrier_names.index(n) for n in ("hitch_lo", "hitch_hi")]
        assert np.linalg.norm(c.A[hitch], axis=1).max() < 1e-12 and c.b[hitch].min() < 0
        assert flt.solve(np.zeros(3), c.A, c.b).status == "optimal"


@pytest.mark.parametrize("steering", ["multi", "single", "single_rate"])
def test_random_courses_equal_random_course_per_generator(steering):
    """The batched course generator (the reference plants of all sub-envs integrated side by side) gives
    each generator the course ``random_course`` gives it alone, and leaves it in the same state (its next
    draw is equal: the draws kept their order, rejected tries included)."""
    from safe_envs.tractor_trailer.courses import random_course, random_courses
    from tests.tolerance import assert_floats_close

    seeds = [0, 1, 2, 7]
    batch_rngs = [np.random.default_rng(s) for s in seeds]
    batched = random_courses(batch_rngs, steering, 5)
    for s, c, rng in zip(seeds, batched, batch_rngs, strict=True):
        one_rng = np.random.default_rng(s)
        one = random_course(one_rng, steering, 5)
        assert (c.goal_index, c.n_real, c.ref_states.shape) == (
            one.goal_index,
            one.n_real,
            one.ref_states.shape,
        )
        for name in ("ref_states", "ref_inputs", "obstacles", "x0", "corridor"):
            assert_floats_close(getattr(c, name), getattr(one, name), err_msg=f"{name}, seed {s}")
        assert rng.random() == one_rng.random()
