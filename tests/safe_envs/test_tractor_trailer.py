"""Tractor-trailer model, shield model, geometry and courses (SPEC §4.1; T §4.5–4.6)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.tractor_trailer import (
    BODY_WIDTH,
    D1,
    D2,
    OBSTACLE_RADIUS,
    TractorTrailerEnv,
    obstacle_clearances,
    plant_step,
    random_course,
    ttr_safety_model,
    turn_course,
)
from safe_envs.tractor_trailer_mpc import ttr_spec
from shields import CBFShield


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
    sm = ttr_safety_model("multi", 8)
    assert sm.relative_degrees == (3,) * 8 + (2,) * 8
    rng = np.random.default_rng(5)
    for _ in range(20):
        x = _random_state(rng)
        p = rng.uniform(-20, 20, 16)
        c = sm.constraints(x, p)
        E = -c.A
        assert np.all(E[:8, 2] == 0.0)  # tractor rows: no ω2
        assert np.all(np.abs(E[:8, :2]).max(axis=1) > 0)
        assert np.all(E[8:, :2] == 0.0)  # trailer rows: only ω2
        assert np.all(np.abs(E[8:, 2]) > 0)
        assert np.linalg.matrix_rank(E[[0, 8]]) == 2


def test_ssttr_structure_spec_model_vs_five_state_model():
    """SPEC SSTTR (u = [a, ω1]): the tractor ECBF row sees a only; the five-state model sees both."""
    rng = np.random.default_rng(0)
    sm = ttr_safety_model("single", 2, "tractor", "ecbf", (1.0, 2.0))
    smt = ttr_safety_model("single_tan", 2, "tractor", "ecbf", (1.0, 2.0))
    assert sm.relative_degrees == (2, 2) and smt.relative_degrees == (2, 2)
    x, xt = _random_state(rng, "single"), _random_state(rng, "single_tan")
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


def test_barriers_imply_no_collision_with_default_radius():
    """With h1 >= 0 and h2 >= 0 the 1 m disc cannot touch either rectangle (documented bound)."""
    rng = np.random.default_rng(1)
    worst = np.inf
    obs = np.zeros((1, 2))
    for _ in range(20000):
        x = _random_state(rng)
        x[0], x[1] = rng.uniform(-9, 9, 2)
        x[5] = rng.uniform(-0.784, 0.784)
        from safe_envs.tractor_trailer_mpc import trailer_point

        p2 = np.array(trailer_point(x, "multi"))
        if np.hypot(x[0], x[1]) >= D1 and np.hypot(*p2) >= D2:
            worst = min(worst, obstacle_clearances(x, obs, "multi").min())
    assert worst > 0.0
    assert OBSTACLE_RADIUS + 0.25 < D2 - BODY_WIDTH / 2 + 1.0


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


def test_course_is_seeded():
    env = gym.make("safe_envs/TractorTrailerCourse-v0")
    env.reset(seed=3)
    a = env.unwrapped.obstacles.copy()
    env.reset(seed=3)
    np.testing.assert_array_equal(a, env.unwrapped.obstacles)
    env.reset(seed=4)
    assert not np.array_equal(a, env.unwrapped.obstacles)


def test_info_has_both_bodies_and_every_obstacle():
    env = gym.make("safe_envs/TractorTrailerClutter-v0", steering="single")
    _, info = env.reset(seed=0)
    assert info["h_tractor"].shape == (8,) and info["h_trailer"].shape == (8,)
    assert info["h"].shape == (8,)  # SSTTR default shields the tractor only
    np.testing.assert_allclose(info["h"], info["h_tractor"], rtol=1e-9)
    assert info["penetration"] == 0.0 and info["collision"] is False
    env = gym.make("safe_envs/TractorTrailerClutter-v0")
    _, info = env.reset(seed=0)
    np.testing.assert_allclose(info["h"], np.concatenate([info["h_tractor"], info["h_trailer"]]), rtol=1e-9)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="steering"):
        TractorTrailerEnv(steering="double")
    with pytest.raises(ValueError, match="scenario"):
        TractorTrailerEnv(scenario="maze")
    with pytest.raises(ValueError, match="obstacle_radius"):
        TractorTrailerEnv(obstacle_radius=-1.0)


def test_unshielded_mpc_collides_in_the_turn():
    env = gym.make("safe_envs/TractorTrailerTurn-v0")
    _, info = env.reset(seed=0)
    for _ in range(120):
        _, _, term, trunc, info = env.step(info["nominal_action"])
        if term or trunc:
            break
    assert info["collision"] and info["penetration"] > 0


def test_short_shielded_run_in_the_turn_has_no_collision():
    """MSTTR + multiple CBFs past both turn obstacles (steps 0–90 of 146)."""
    env = CBFShield(gym.make("safe_envs/TractorTrailerTurn-v0", normalize_action=False))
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
    assert np.min(info["h_trailer"]) < 200  # it did pass near the obstacles
