"""LTV-MPC tracker (T eq. 4.47–4.50)."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from agents.mpc import LTVMPC, TractorTrailerMPC
from safe_envs.tractor_trailer import plant_step, turn_course
from safe_envs.tractor_trailer_mpc import ttr_spec


@pytest.mark.parametrize("steering", ["multi", "single", "single_tan"])
def test_mpc_tracks_the_reference_without_obstacles(steering):
    course = turn_course(steering)
    mpc = LTVMPC(steering)
    spec = ttr_spec(steering)
    x = course.x0.copy()
    errs = []
    for t in range(150):
        ix = np.minimum(np.arange(t, t + 6), len(course.ref_states) - 1)
        res = mpc.solve(x, course.ref_states[ix], course.ref_inputs[ix[:5]])
        assert res.status == "optimal"
        assert np.all(np.abs(res.u) <= np.array(spec.u_max) + 1e-9)
        x = plant_step(x, res.u, steering)
        errs.append(np.hypot(*(x[:2] - course.ref_states[t + 1, :2])))
    errs = np.array(errs)
    assert errs[0] > 1.0  # it started off the reference
    assert errs[50:].max() < 0.3  # and converged onto it, through the whole turn
    xm = np.array(spec.x_max)
    ok = np.isfinite(xm)
    assert np.all(np.abs(x[ok]) <= xm[ok] + 1e-6)


def test_mpc_solve_is_fast():
    course = turn_course("multi")
    mpc = LTVMPC("multi")
    x = course.x0
    mpc.solve(x, course.ref_states[:6], course.ref_inputs[:5])
    times = []
    for _ in range(50):
        t0 = time.perf_counter()
        mpc.solve(x, course.ref_states[:6], course.ref_inputs[:5])
        times.append(time.perf_counter() - t0)
    assert np.median(times) < 5e-3


def test_agent_matches_env_nominal_action_and_space():
    env = gym.make("safe_envs/TractorTrailerTurn-v0")
    policy = TractorTrailerMPC(env)
    obs, info = env.reset(seed=0)
    for _ in range(5):
        a = policy(obs, info)
        assert env.action_space.contains(a)
        np.testing.assert_allclose(a, info["nominal_action"], atol=1e-6)
        obs, _, _, _, info = env.step(a)


def test_bad_arguments():
    with pytest.raises(ValueError, match="steering"):
        LTVMPC("tricycle")
    with pytest.raises(ValueError, match="horizon"):
        LTVMPC("multi", horizon=0)
    with pytest.raises(ValueError, match="R"):
        LTVMPC("multi", R=[1.0, 0.0, 1.0])
    with pytest.raises(TypeError):
        TractorTrailerMPC(gym.make("safe_envs/ACC-v0"))
    mpc = LTVMPC("multi")
    with pytest.raises(ValueError, match="x_ref"):
        mpc.solve(np.zeros(8), np.zeros((5, 8)), np.zeros((5, 3)))
