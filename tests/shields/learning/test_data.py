"""Residual targets from logged trajectories recover a known synthetic residual φ0(x) + φ(x)ᵀu."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from shields import Barrier, ControlAffineModel, SafetyModel
from shields.integrate import rk4
from shields.learning import residual_targets


@cache
def integrator(order: int) -> SafetyModel:
    """Nominal ``order``-fold integrator ``x⁽ʳ⁾ = u``; barrier ``h = 1 − x0`` (HOCBF gains 2, 3)."""
    if order == 1:
        model = ControlAffineModel(
            "si", 1, 1, f=lambda x, p: [0.0], g=lambda x, p: [[1.0]], u_low=[-1], u_high=[1]
        )
        return SafetyModel(model, [Barrier("wall", lambda x, p: 1 - x[0], [2.0], "cbf")], "si_learn")
    model = ControlAffineModel(
        "di", 2, 1, f=lambda x, p: [x[1], 0.0], g=lambda x, p: [[0.0], [1.0]], u_low=[-1], u_high=[1]
    )
    return SafetyModel(model, [Barrier("wall", lambda x, p: 1 - x[0], [2.0, 3.0], "hocbf")], "di_learn")


def rollout(order: int, phi0, phi, dt: float, steps: int = 300, seed: int = 0, smooth: bool = False):
    """Plant ``x⁽ʳ⁾ = φ0(x) + (1 + φ) u`` under a held input, random or ``sin(5t)`` (RK4, 4 sub-steps)."""
    rng = np.random.default_rng(seed)
    x = np.zeros(order)
    X, U = [x], []
    for k in range(steps):
        u = np.array([np.sin(5 * k * dt)]) if smooth else rng.uniform(-1, 1, 1)

        def rhs(t, y, u=u):
            acc = phi0(y) + (1.0 + phi) * u[0]
            return np.array([acc]) if order == 1 else np.array([y[1], acc])

        x = rk4(rhs, x, dt, 4)
        X.append(x)
        U.append(u)
    return np.array(X), np.array(U)


@pytest.mark.parametrize("order", [1, 2])
def test_model_targets_recover_a_constant_residual_exactly(order):
    # h = 1 - x0, so psi_r's residual is -(phi0 + phi u)
    X, U = rollout(order, lambda y: 0.3, -0.2, dt=0.02)
    z, valid, h = residual_targets(integrator(order), X, None, U, 0.02)
    assert valid.all() and z.shape == (300, 1) and h[0, 0] == 1.0
    np.testing.assert_allclose(z[:, 0], -(0.3 - 0.2 * U[:, 0]), atol=1e-8)
    coef = np.linalg.lstsq(np.hstack([np.ones((300, 1)), U]), z[:, 0], rcond=None)[0]
    np.testing.assert_allclose(coef, [-0.3, 0.2], atol=1e-8)


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("method", ["model", "fd"])
def test_targets_recover_a_state_dependent_residual(order, method):
    phi0 = lambda y: 0.5 * np.sin(3 * y[0])  # noqa: E731
    dt = 0.005
    # forward differences of order 2 span two held inputs: they need a slowly varying input
    X, U = rollout(order, phi0, 0.25, dt, steps=400, smooth=method == "fd")
    z, valid, _ = residual_targets(integrator(order), X, None, U, dt, method=method)
    true = -(0.5 * np.sin(3 * X[:-1, 0]) + 0.25 * U[:, 0])
    ok = valid[:, 0]
    assert ok.sum() >= 400 - order
    err = np.abs(z[ok, 0] - true[ok])
    assert err.max() < (0.02 if method == "model" else 0.05)


def test_targets_reject_bad_shapes():
    X, U = rollout(1, lambda y: 0.0, 0.0, 0.02, steps=5)
    with pytest.raises(ValueError, match="states"):
        residual_targets(integrator(1), X[:-1], None, U, 0.02)
    with pytest.raises(ValueError, match="method"):
        residual_targets(integrator(1), X, None, U, 0.02, method="central")
    with pytest.raises(ValueError, match="dt"):
        residual_targets(integrator(1), X, None, U, 0.0)


def test_recorder_names_the_missing_control_period(probe):
    """``ResidualRecorder`` needs ``env.unwrapped.dt``: the error names the env, the attribute and its unit."""
    from shields.learning import ResidualRecorder

    class NoPeriod(probe):
        def __init__(self):
            super().__init__(order=1)
            del self.dt

    with pytest.raises(TypeError, match=r"NoPeriod has no attribute dt; set env.unwrapped.dt .* in s"):
        ResidualRecorder(NoPeriod())
    for bad in (0.0, -0.1, float("nan"), "0.1", True):
        env = probe(order=1)
        env.dt = bad
        with pytest.raises(ValueError, match=r"env\.unwrapped\.dt must be a positive number of seconds"):
            ResidualRecorder(env)
    assert ResidualRecorder(probe(order=1)).dt == 0.1  # the probe's Euler step (s)
