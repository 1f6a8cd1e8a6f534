"""Batch multi-output GP for switching systems (T ch. 6) and its CLF/CBF cone shield on ACCSwitching-v1."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.acc import ROAD_MODES
from scripts.switching_gp import learn, make_mogp_shield, run_episode
from shields.backends import Status
from shields.learning.cone import ConeConstraint, ConicFilter
from shields.learning.models.switching_gp import BatchAffineGP


def _synthetic(seed: int, N: int):
    rng = np.random.default_rng(seed)
    Z, U = rng.uniform(-2, 2, (N, 1)), rng.uniform(-1, 1, (N, 1))
    y = np.sin(1.5 * Z[:, 0] + seed) + (0.5 + 0.3 * Z[:, 0]) * U[:, 0] + 0.05 * rng.normal(size=N)
    return Z, U, y


def test_batch_fit_equals_fitting_each_gp_alone():
    data = [_synthetic(s, N) for s, N in ((0, 40), (1, 25), (2, 33))]
    batch = BatchAffineGP(1, 1).fit(*zip(*data, strict=True))
    for g, (Z, U, y) in enumerate(data):
        alone = BatchAffineGP(1, 1).fit([Z], [U], [y])
        np.testing.assert_allclose(batch.nll_per_gp()[g], alone.nll_per_gp()[0], rtol=1e-5, atol=1e-5)
        hb, ha = batch.hyperparameters(g), alone.hyperparameters(0)
        for key in ("variances", "lengthscales", "noise"):
            np.testing.assert_allclose(np.log(hb[key]), np.log(ha[key]), atol=2e-2, err_msg=key)
    assert batch.nll == pytest.approx(batch.nll_per_gp().sum(), rel=1e-8)
    # the posterior recovers the input-affine structure: φ1(z) = 0.5 + 0.3 z
    mean, L = batch.predict(0, np.array([1.0]))
    assert abs(mean[1] - 0.8) < 0.1 and L.shape == (2, 2)


def test_batch_gradient_matches_finite_differences():
    data = [_synthetic(s, N) for s, N in ((3, 15), (4, 9))]
    gp = BatchAffineGP(1, 1).fit(*zip(*data, strict=True), maxiter=0)
    theta = np.random.default_rng(0).normal(0, 0.4, gp.theta.size)
    _, grad = gp._objective(theta)
    num = np.array(
        [
            (gp._objective(theta + e)[0] - gp._objective(theta - e)[0]) / 2e-6
            for e in 1e-6 * np.eye(theta.size)
        ]
    )
    np.testing.assert_allclose(grad, num, rtol=1e-4, atol=1e-5)


def test_one_input_soft_solve_agrees_with_the_conic_solver():
    env = make_mogp_shield(gym.make("safe_envs/ACCSwitching-v1", duration_s=1.0), learn=False)
    L = np.array([[0.05, 0.0], [0.02, 0.1]])
    cons = [
        ConeConstraint(np.array([-3.0, 2.0]), L, 2.0, "clf", soft=True),
        ConeConstraint(np.array([1.0, -2.0]), L, 2.0, "cbf"),
    ]
    u, status, _, soft_slack = env.cone_filter.solve_1d(np.array([0.9]), cons, -1.0, 1.0)
    ref = ConicFilter(soft_penalty=env.cone_filter.conic.soft_penalty).solve(
        np.array([0.9]), cons, np.array([-1.0]), np.array([1.0]), np.eye(1), False
    )
    assert status is Status.OPTIMAL and ref.status is Status.OPTIMAL
    np.testing.assert_allclose(u, ref.u, atol=1e-6)
    assert soft_slack[0] > 0 and cons[1].value(u) >= -1e-9


def test_short_switching_run_learns_the_ice_residual_and_has_no_violation():
    """One data episode, then one shielded episode: the nominal rows alone (dry dynamics on ice)
    violate; with the learned per-region residuals, no step violates."""
    make = lambda: gym.make("safe_envs/ACCSwitching-v1", duration_s=8.0)  # noqa: E731
    plain = make_mogp_shield(make(), learn=False)
    assert run_episode(plain, 7).violated
    shield = make_mogp_shield(make(), max_points=60)
    data = learn(shield, [1_000_000])
    assert data[0].steps == 400
    res = run_episode(shield, 7)
    assert not res.violated and res.steps == 400
    # the ice region's headway residual is −T_h Δv̇ with Δv̇ = (F_dry − F_ice)(v)/m, not learned on dry
    dry, ice = ROAD_MODES["dry"], ROAD_MODES["ice"]
    v = 20.0
    dv = ((dry.f0 - ice.f0) + (dry.f1 - ice.f1) * v + (dry.f2 - ice.f2) * v * v) / dry.mass
    x, p = np.array([150.0, v, 40.0]), np.array([14.0])
    mean_ice, _ = shield.predictor.predict_region(x, p, 1)
    mean_dry, _ = shield.predictor.predict_region(x, p, 0)
    ub = np.array([1.0, -0.2])
    assert mean_ice[1] @ ub == pytest.approx(-dry.T_h * dv, rel=0.15)
    assert abs(mean_dry[1] @ ub) < 0.05


def test_one_input_solve_without_soft_rows_projects_on_the_hard_interval():
    """No soft row (or a one-point hard interval) leaves nothing to trade: the answer is the request
    projected on the hard rows' interval (this path used to raise ``NameError``)."""
    from shields.learning.shields.switching import solve_soft_1d

    # hard row 0.5 − u ≥ 0 (no uncertainty): the interval is [−1, 0.5]
    hard = ConeConstraint(np.array([0.5, -1.0]), np.zeros((2, 1)), 2.326, "cbf")
    for req, want in ((1.0, 0.5), (-0.25, -0.25)):
        u, status, slack, soft_slack = solve_soft_1d(np.array([req]), [hard], -1.0, 1.0, 1.0, 1e4)
        assert status is Status.OPTIMAL and u[0] == pytest.approx(want) and slack == 0.0
        assert soft_slack.tolist() == [0.0]


def test_switching_residual_gp_fit_with_holdout_reports_per_row_coverage():
    """Two regions by the sign of x0, two rows, four episodes: one held out whole, its coverage per row."""
    from shields.learning import ResidualDataset, SwitchingResidualGP

    rng = np.random.default_rng(100001)
    N = 160
    X, U = rng.uniform(-2, 2, (N, 1)), rng.uniform(-1, 1, (N, 1))
    z = np.c_[np.sin(X[:, 0]) + U[:, 0], np.where(X[:, 0] > 0, 0.5, -0.5) * U[:, 0]]
    ds = ResidualDataset(
        X, np.zeros((N, 0)), U, z, np.ones_like(z, bool), z, np.repeat(np.arange(4), 40), ("a", "b"), 0.1
    )
    pred = SwitchingResidualGP(lambda x, p: int(x[0] > 0), 2, 2, 1, (0,), max_points=60)
    pred.fit(ds, holdout=0.25, seed=3)
    cal = pred.calibration
    assert cal is not None and cal.split == "episodes" and cal.n_held == 40 and cal.n_train == 120
    assert cal.coverage_gaussian.n.tolist() == [40, 40] and cal.output_names == ("a", "b")
    assert 0.0 <= cal.coverage_gaussian.worst <= cal.coverage_gaussian.overall <= 1.0
    pred.fit(ds)
    assert pred.calibration is None
