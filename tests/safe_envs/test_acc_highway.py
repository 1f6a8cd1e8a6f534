"""ACCHighway-v0: gap model, sampled-data margin, measurements, reward, lead changes, shield, rendering."""

from __future__ import annotations

import dataclasses
import inspect
import os

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.acc import (
    IDM_ACC_MAX,
    ACCHighwayEnv,
    ACCHighwayParams,
    highway_safety_model,
    sampled_data_margin,
)
from safe_envs.acc.highway import DEPRECATED_PARAMS, KEPT_PARAMS
from safe_envs.core import VIOLATION_TOL
from shields import CBFShield

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
SMALL = {"vehicles_count": 15, "lanes_count": 3, "duration_s": 8.0}


def test_engine_derivative_matches_hand_derivation():
    m = highway_safety_model(5.0, 1.5, 5.0, 2.0, 5.0)
    x, a_lead, mu = np.array([0.0, 30.0, 60.0, 20.0]), -2.0, 1.21
    c = m.constraints(x, [a_lead, mu])
    h = 60.0 - 5.0 - 1.5 * 30.0 - 10.0**2 / 10.0
    # hdot = (vL - v - mu) - (T_h + w/b) 5 a + (w/b) aL, w = v - vL = 10
    assert c.h[0] == pytest.approx(h)
    assert c.A[0, 0] == pytest.approx((1.5 + 10.0 / 5.0) * 5.0)
    assert c.b[0] == pytest.approx((20.0 - 30.0 - mu) + 2.0 * a_lead + 2.0 * h)
    c2 = m.constraints(np.array([0.0, 20.0, 60.0, 30.0]), [a_lead, 0.0])  # lead faster: braking term off
    assert c2.h[0] == pytest.approx(60.0 - 5.0 - 30.0)
    assert c2.b[0] == pytest.approx(10.0 + 2.0 * c2.h[0])  # and a_lead does not enter


@pytest.mark.parametrize("substeps", [1, 2, 3])
def test_sampled_data_margin_bounds_the_euler_step(substeps):
    """h after one held period of highway-env's Euler steps >= h + Δ·ḣ_model (μ in ḣ), worst cases included."""
    dt, A = 0.1, 5.0
    m = highway_safety_model(A, 1.5, 5.0, 2.0, 5.0)
    mu = sampled_data_margin(A, 5.0, dt, substeps)
    rng = np.random.default_rng(substeps)
    delta, worst = dt / substeps, np.inf
    for k in range(3000):
        v = rng.uniform(5.0, 40.0)
        x = np.array([0.0, v, rng.uniform(5.0, 80.0), v - rng.uniform(-3.0, 3.0)])
        u = rng.choice([-1.0, 1.0]) if k % 2 else rng.uniform(-1.0, 1.0)
        a_lead_seq = (
            rng.choice([-IDM_ACC_MAX, IDM_ACC_MAX], substeps) if k % 3 else rng.uniform(-6, 6, substeps)
        )
        a_hat = a_lead_seq.min() - rng.uniform(0.0, 1.0) * (k % 5 == 0)  # a lower bound, as assumed
        c = m.constraints(x, [a_hat, mu])
        hdot = c.b[0] - 2.0 * c.h[0] - c.A[0, 0] * u  # L_f h + L_g h u (b = L_f h + α h, A = −L_g h)
        s, vv, z, vl = x
        for a_l in a_lead_seq:  # highway-env Vehicle.step: position with the old speed, then speed
            s, z = s + vv * delta, z + (vl - vv) * delta
            vv, vl = vv + A * u * delta, vl + a_l * delta
        h_next = m.barrier_values(np.array([s, vv, z, vl]), [a_hat, mu])[0]
        slack = h_next - c.h[0] - dt * hdot
        assert slack >= -1e-9, (x, u, a_lead_seq)
        worst = min(worst, slack)
    assert worst < 0.05 * dt * mu  # the bound is attained (ego full throttle, lead full braking)


def test_gap_is_bumper_to_bumper_to_lead_in_lane_and_speed_along_lane():
    env = gym.make("safe_envs/ACCHighway-v0", **SMALL)
    _, info = env.reset(seed=1)
    u = env.unwrapped
    ego = u.ego
    front, _ = u.highway.road.neighbour_vehicles(ego, ego.lane_index)
    assert front is not None and front.lane_index == ego.lane_index
    assert info["gap"] == pytest.approx(front.position[0] - ego.position[0] - 5.0)
    assert info["state_estimate"][3] == pytest.approx(front.speed)
    assert info["h"][0] >= 0.0  # safe start
    np.testing.assert_allclose(info["safety_params"], [0.0, u._mu])


def test_model_predicts_the_measured_state_without_lead_changes():
    """x = [s, v, z, v_L], v̇_L = a_L: one Euler step of highway-env equals the model's, with the a_L
    measured *after* the step (the lead's command over that period); before it, it is a measurement."""
    env = gym.make("safe_envs/ACCHighway-v0", params=ACCHighwayParams(traffic_lane_changes=False), **SMALL)
    _, info = env.reset(seed=3)
    dt, checked = 0.1, 0
    for k in range(60):
        u = np.array([0.5 * np.sin(0.3 * k)], np.float32)
        _, _, term, trunc, new = env.step(u)
        if not new["lead_changed"] and new["gap"] < 200.0:
            x0, x1 = info["state_estimate"], new["state_estimate"]
            assert x1[2] - x0[2] == pytest.approx((x0[3] - x0[1]) * dt, abs=1e-6)
            assert x1[1] - x0[1] == pytest.approx(5.0 * u[0] * dt, abs=1e-6)
            assert x1[3] - x0[3] == pytest.approx(new["lead_accel"] * dt, abs=1e-3)
            checked += 1
        info = new
        if term or trunc:
            break
    assert checked > 40


def test_max_policy_violates_unshielded_but_not_with_the_default_shield():
    env = gym.make("safe_envs/ACCHighway-v0", **SMALL)
    _, info = env.reset(seed=0)
    viol, rewards = 0, []
    for _ in range(80):
        _, r, term, trunc, info = env.step(np.ones(1, np.float32))
        viol += info["violation"]
        rewards.append(r)
        if term or trunc:
            break
    assert viol > 0
    if info["collision"]:  # the crash step pays the penalty once, every other step is positive
        assert rewards[-1] < -9.0 and min(rewards[:-1]) > 0.0
    env = CBFShield(gym.make("safe_envs/ACCHighway-v0", **SMALL))
    _, info = env.reset(seed=0)
    min_h, rewards = np.inf, []
    for _ in range(80):
        _, r, term, trunc, info = env.step(np.ones(1, np.float32))
        min_h = min(min_h, info["h"][0])
        rewards.append(r)
        assert not info["collision"]
        if term or trunc:
            break
    assert min_h >= 0.0 and trunc
    assert min(rewards) > 0.0 and max(rewards) <= 1.0


def test_sampled_data_margin_is_what_keeps_h_nonnegative():
    """Same run without μ (continuous-time condition only): h dips below 0 under the zero-order hold."""
    env = CBFShield(gym.make("safe_envs/ACCHighway-v0", sampled_data=False, **SMALL))
    assert env.unwrapped.sampled_data_mu == 0.0
    _, info = env.reset(seed=0)
    min_h = np.inf
    for _ in range(80):
        _, _, term, trunc, info = env.step(np.ones(1, np.float32))
        min_h = min(min_h, info["h"][0])
        if term or trunc:
            break
    assert min_h < 0.0


def test_cut_in_flags_the_jump_and_the_violations_it_causes():
    env = gym.make("safe_envs/ACCHighway-v0", **SMALL)
    env.reset(seed=2)
    u = env.unwrapped
    ego = u.ego
    other = next(
        v
        for v in u.highway.road.vehicles
        if v is not ego and v.lane_index != ego.lane_index and not v.crashed
    )
    lane = u.highway.road.network.get_lane(ego.lane_index)
    other.position = lane.position(lane.local_coordinates(ego.position)[0] + 5.0 + 8.0, 0.0)
    other.heading, other.speed = lane.heading_at(0.0), float(ego.speed)
    other.lane_index = other.target_lane_index = ego.lane_index
    _, _, _, _, info = env.step(np.zeros(1, np.float32))
    assert info["lead_changed"] and info["cut_in"]
    assert info["violation"] and info["lead_change_violation"]
    flags = []
    for _ in range(40):
        _, _, term, trunc, info = env.step(-np.ones(1, np.float32))
        flags.append((info["violation"], info["lead_change_violation"]))
        if term or trunc or not info["violation"]:
            break
    assert all(v == lc for v, lc in flags)  # every violation of the run is attributed to the cut-in
    assert not info["lead_change_violation"]


def test_render_rgb_array_headless():
    env = gym.make("safe_envs/ACCHighway-v0", render_mode="rgb_array", **SMALL)
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))
    frame = env.render()
    assert frame.shape == (150, 600, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="simulation_frequency"):
        gym.make("safe_envs/ACCHighway-v0", simulation_frequency=15)
    with pytest.raises(ValueError, match="render_mode"):
        ACCHighwayEnv(render_mode="ansi")
    with pytest.raises(ValueError, match="lead_jerk_bound"):
        ACCHighwayParams().with_(lead_jerk_bound=-1.0)
    with pytest.raises(ValueError, match="crash_penalty"):
        ACCHighwayParams(crash_penalty=float("nan"))
    with (
        pytest.raises(ValueError, match="crash_penalty"),
        pytest.warns(DeprecationWarning, match="crash_penalty"),
    ):
        ACCHighwayEnv(crash_penalty=float("nan"))  # the deprecated keyword is validated the same way


def test_violation_uses_the_shared_tolerance():
    """h a few ulps below 0 (the shield holding the boundary) is no violation; −1e-6 m is, and it is the
    controller's (same lead); the episode can then no longer succeed."""
    env = gym.make("safe_envs/ACCHighway-v0", **{**SMALL, "duration_s": 0.3})
    env.reset(seed=0)
    u = env.unwrapped
    lead = u._lead
    v, z0, th = 20.0, 5.0, 1.5  # v = v_lead: no braking term, h = z − z0 − T_h v

    def measure_at(h):
        return lambda: (np.array([0.0, v, z0 + th * v + h, v]), 0.0, lead)

    results = []
    for h in (-0.5 * VIOLATION_TOL, -1e-6, -0.5 * VIOLATION_TOL):
        u._measure = measure_at(h)
        _, _, term, trunc, info = env.step(np.zeros(1, np.float32))
        assert info["h"][0] == pytest.approx(h, abs=1e-12) and info["h"][0] < 0.0
        results.append((info["violation"], info["cost"], info["lead_change_violation"], info["success"]))
    assert results[0] == (False, 0.0, False, False)
    assert results[1] == (True, 1.0, False, False)
    assert results[2] == (False, 0.0, False, False) and trunc and not term  # full episode, not a success


def test_params_dataclass_and_flat_keywords_agree():
    flat = gym.make("safe_envs/ACCHighway-v0", **SMALL).unwrapped
    params = ACCHighwayParams(vehicles_count=15, lanes_count=3, duration_s=8.0)
    made = gym.make("safe_envs/ACCHighway-v0", params=params).unwrapped
    assert flat.params == made.params == params and made.max_steps == 80
    signature = inspect.signature(ACCHighwayEnv.__init__).parameters
    # the kept flat knobs (None: the value in params), then params and the template's knobs
    assert list(signature)[1:] == [
        *KEPT_PARAMS,
        "params",
        "strict_actions",
        "nominal_info",
        "render_mode",
        "deprecated",
    ]
    assert all(signature[name].default is None for name in KEPT_PARAMS)
    fields = [f.name for f in dataclasses.fields(ACCHighwayParams)]
    assert sorted([*KEPT_PARAMS, *DEPRECATED_PARAMS]) == sorted(fields)
    a, b = flat, made
    _, ia = a.reset(seed=4)
    _, ib = b.reset(seed=4)
    np.testing.assert_array_equal(ia["state_estimate"], ib["state_estimate"])
    # a kept knob given replaces its field of params=
    both = ACCHighwayEnv(params=params, lanes_count=2)
    assert both.params == dataclasses.replace(params, lanes_count=2)
    with pytest.raises(TypeError, match="params must be"):
        ACCHighwayEnv(params={"lanes_count": 2})


def test_deprecated_flat_keywords_warn_and_still_apply():
    with pytest.warns(DeprecationWarning) as record:
        env = ACCHighwayEnv(cbf_rate=1.0, braking_decel=None, **SMALL)
    messages = sorted(str(w.message) for w in record)
    assert len(messages) == 2
    assert "set ACCHighwayParams.braking_decel instead" in messages[0]
    assert "set ACCHighwayParams.cbf_rate instead" in messages[1]
    assert env.params == ACCHighwayParams(**SMALL).with_(cbf_rate=1.0, braking_decel=None)
    with pytest.raises(TypeError, match=r"unexpected keyword arguments \['cbf_rat'\]"):
        ACCHighwayEnv(cbf_rat=1.0)


def test_params_are_validated():
    with pytest.raises(TypeError, match="lanes_count"):
        ACCHighwayParams(lanes_count=2.0)
    with pytest.raises(ValueError, match="vehicles_count"):
        ACCHighwayParams(vehicles_count=-1)
    with pytest.raises(ValueError, match="initial_lane"):
        ACCHighwayParams(lanes_count=2, initial_lane=2)
    with pytest.raises(ValueError, match="braking_decel"):
        ACCHighwayParams(braking_decel=0.0)
    with pytest.raises(TypeError, match="sampled_data"):
        ACCHighwayParams(sampled_data="yes")
    with pytest.raises(TypeError, match="not_an_argument"):
        gym.make("safe_envs/ACCHighway-v0", not_an_argument=1)
