"""LTV-MPC tracker (T eq. 4.47–4.50)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from agents.mpc import LTVMPC, TractorTrailerMPC
from safe_envs.tractor_trailer import (
    STEERING_RATE_MAX,
    TS,
    mpc_weights,
    plant_step,
    rate_limit,
    to_model_input,
    to_mpc_input,
    ttr_rhs,
    ttr_spec,
    turn_course,
)

MODES = ["multi", "single", "single_rate"]


@pytest.mark.parametrize("steering", MODES)
def test_mpc_tracks_the_reference_without_obstacles(steering):
    course = turn_course(steering)
    mpc = LTVMPC(steering)
    spec = ttr_spec(steering)
    x = course.x0.copy()
    errs = []
    delta = 0.0
    for t in range(150):
        ix = np.minimum(np.arange(t, t + 6), len(course.ref_states) - 1)
        prev = delta if steering == "single" else None
        res = mpc.solve(x, course.ref_states[ix], course.ref_inputs[ix[:5]], steering_prev=prev)
        assert res.status == "optimal"
        assert np.all(np.abs(res.u) <= np.array(spec.u_max) + 1e-9)
        u = res.u
        if steering == "single":  # the plan respects the rate limit: the plant's limit does not act
            u_lim, delta = rate_limit(res.u, delta)
            np.testing.assert_array_equal(u_lim, res.u)
        x = plant_step(x, u, steering)
        errs.append(np.hypot(*(x[:2] - course.ref_states[t + 1, :2])))
    errs = np.array(errs)
    assert errs[0] > 1.0  # it started off the reference
    assert errs[50:].max() < 0.3  # and converged onto it, through the whole turn
    xm = np.array(spec.x_max)
    ok = np.isfinite(xm)
    assert np.all(np.abs(x[ok]) <= xm[ok] + 1e-6)


def _fd_jacobians(x, u, steering, eps=1e-6):
    """Central finite differences of the numpy vector field in the MPC's decision variables ``u``
    (``"single"``: ``[a, δ1]``, the model takes ``tan δ1``), independent of the CasADi Jacobians."""

    def F_(x, u):
        return np.array(ttr_rhs(x, to_model_input(u, steering), steering))

    F = F_(x, u)
    Fx = np.column_stack([(F_(x + e, u) - F_(x - e, u)) / (2 * eps) for e in eps * np.eye(x.size)])
    Fu = np.column_stack([(F_(x, u + e) - F_(x, u - e)) / (2 * eps) for e in eps * np.eye(u.size)])
    return F, Fx, Fu


def _ltv_rollout(x0, U, xr, ur, steering, dt):
    """x_{k+1} = A_k x_k + B_k u_k + C_k of T eq. 4.49, linearised about the reference."""
    X = [x0]
    for k in range(len(U)):
        F, Fx, Fu = _fd_jacobians(xr[k], ur[k], steering)
        A, B, C = np.eye(x0.size) + dt * Fx, dt * Fu, dt * (F - Fx @ xr[k] - Fu @ ur[k])
        X.append(A @ X[-1] + B @ U[k] + C)
    return np.array(X)


@pytest.mark.parametrize("steering", MODES)
def test_mpc_solution_is_the_optimum_of_the_ltv_problem(steering):
    """Predictions follow T eq. 4.49; no feasible input sequence has a lower T eq. 4.50 cost."""
    course = turn_course(steering)
    mpc = LTVMPC(steering)
    spec = ttr_spec(steering)
    q, p, r = mpc_weights(steering)
    xr, ur = course.ref_states[40:46], to_mpc_input(course.ref_inputs[40:45], steering)
    rng = np.random.default_rng(0)
    x0 = xr[0] + rng.normal(0.0, 0.3, spec.n) * np.array([1.0 if np.isinf(b) else 0.1 for b in spec.x_max])
    prev = float(ur[0, 1]) + 0.1 if steering == "single" else None
    res = mpc.solve(x0, xr, to_model_input(ur, steering), steering_prev=prev)
    assert res.status == "optimal"
    np.testing.assert_array_equal(res.u, res.inputs[0])
    inputs = to_mpc_input(res.inputs, steering)  # the decision variables (single: δ1 in rad)
    X = _ltv_rollout(x0, inputs, xr, ur, steering, mpc.dt)
    np.testing.assert_allclose(res.predicted_states, X, atol=1e-6)
    xm, um = np.array(spec.x_max), mpc.u_max
    bounded = np.isfinite(xm)

    def rate_ok(U):
        if steering != "single":
            return True
        return np.all(np.abs(np.diff(np.concatenate([[prev], U[:, 1]]))) <= STEERING_RATE_MAX * TS)

    def cost(U, X):
        e = xr[1:] - X[1:]
        return float(np.sum(e[:-1] ** 2 * q) + np.sum(e[-1] ** 2 * p) + np.sum((ur - U) ** 2 * r))

    best = cost(inputs, X)
    assert np.all(np.abs(inputs) <= um + 1e-9)
    assert np.all(np.abs(X[1:, bounded]) <= xm[bounded] + 1e-6)
    if steering == "single":
        steps = np.diff(np.concatenate([[prev], inputs[:, 1]]))
        assert np.all(np.abs(steps) <= STEERING_RATE_MAX * TS + 1e-9)
    tried = 0
    for _ in range(200):
        U = np.clip(inputs + rng.normal(0.0, 0.05, inputs.shape) * um, -um, um)
        Xp = _ltv_rollout(x0, U, xr, ur, steering, mpc.dt)
        if np.all(np.abs(Xp[1:, bounded]) <= xm[bounded]) and rate_ok(U):
            tried += 1
            assert cost(U, Xp) >= best - 1e-6
    assert tried > 50


def test_agent_matches_env_nominal_action_and_space():
    env = gym.make("safe_envs/TractorTrailerTurn-v2")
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
    with pytest.raises(ValueError, match="steering_rate"):
        LTVMPC("single", steering_rate=0.0)
    with pytest.raises(TypeError):
        TractorTrailerMPC(gym.make("safe_envs/ACC-v2"))
    mpc = LTVMPC("multi")
    with pytest.raises(ValueError, match="x_ref"):
        mpc.solve(np.zeros(8), np.zeros((5, 8)), np.zeros((5, 3)))


def test_single_steering_rate_limit_binds_in_the_plan():
    """T Table 4.1's |ω1| ≤ 1.5 rad/s: a planned angle moves at most 0.3 rad per period from the last."""
    course = turn_course("single")
    mpc = LTVMPC("single")
    xr, ur = course.ref_states[50:56], course.ref_inputs[50:55]  # inside the turn, δ1_ref ≈ 0.21 rad
    free = to_mpc_input(mpc.solve(xr[0], xr, ur).inputs, "single")[:, 1]
    assert free[0] > 0.1  # on the reference, the plan steers left, like the reference
    res = mpc.solve(xr[0], xr, ur, steering_prev=-0.5)  # the wheels were last turned hard right
    planned = to_mpc_input(res.inputs, "single")[:, 1]
    np.testing.assert_allclose(planned[0], -0.5 + STEERING_RATE_MAX * TS, atol=1e-9)  # limit binds
    assert np.all(np.abs(np.diff(planned)) <= STEERING_RATE_MAX * TS + 1e-9)
    unlimited = LTVMPC("single", steering_rate=None).solve(xr[0], xr, ur, steering_prev=-0.5)
    assert abs(to_mpc_input(unlimited.inputs, "single")[0, 1] - free[0]) < 1e-9


def test_agent_matches_env_nominal_action_single_steering():
    """The agent plans from the env's applied steering angle, as the env's own nominal MPC does."""
    env = gym.make("safe_envs/TractorTrailerTurn-v2", steering="single")
    policy = TractorTrailerMPC(env)
    obs, info = env.reset(seed=0)
    for k in range(8):
        a = policy(obs, info)
        np.testing.assert_allclose(a, info["nominal_action"], atol=1e-6)
        swerve = np.array([0.0, 1.0 if k % 2 else -1.0], dtype=np.float32)  # exercise the rate limit
        obs, _, _, _, info = env.step(swerve if k < 4 else a)
