"""ACCSwitching-v1: mode logic, per-mode plant and models, and the oracle/dry claim at small scale."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.acc import ROAD_MODES, ACCParams, acc_safety_model, plant_rhs, switching_oracle_model
from shields import CBFShield


def make(**kw):
    return gym.make("safe_envs/ACCSwitching-v1", **kw)


def test_mode_parameters_of_the_switching_road():
    assert ROAD_MODES["dry"].u_max == pytest.approx(4855.95)
    assert ROAD_MODES["ice"].u_max == pytest.approx(1618.65)
    assert (ROAD_MODES["ice"].f0, ROAD_MODES["ice"].f1, ROAD_MODES["ice"].f2) == (0.1, 5.0, 0.25)
    assert (ROAD_MODES["dry"].f0, ROAD_MODES["dry"].f1, ROAD_MODES["dry"].f2) == (0.3, 15.0, 0.75)


def test_mode_by_position_and_preview():
    env = make(ice_segments=((10.0, 20.0), (50.0, 60.0))).unwrapped
    assert [env.mode_at(p) for p in (0, 10, 19.9, 20, 55, 60)] == ["dry", "ice", "ice", "dry", "ice", "dry"]
    assert env.mode_ahead(0.0, 9.0) == "dry" and env.mode_ahead(0.0, 10.0) == "ice"
    assert env.mode_ahead(25.0, 20.0) == "dry" and env.mode_ahead(25.0, 30.0) == "ice"


def test_plant_saturates_on_ice_and_info_uses_true_mode():
    env = make(ice_segments=((0.0, 1000.0),), randomize_start=False)
    obs, info = env.reset(seed=0)
    assert info["mode"] == "ice" and obs[3] == 1.0
    obs, _r, _term, _trunc, info = env.step(np.array([-1.0], np.float32))
    assert info["force_saturated"]
    dv = (obs[0] - 20.0) / 0.02
    drag = (0.1 + 5.0 * 20 + 0.25 * 400) / 1650
    assert dv == pytest.approx(-1618.65 / 1650 - drag, abs=0.01)  # ice friction limit, not 2.94 m/s²
    # true braking barrier uses c_d = 0.1
    x = env.unwrapped.state.x[0]
    v_l = info["lead_speed"]
    h_b = x[2] - 1.8 * x[1] - (x[1] - v_l) ** 2 / (2 * 0.1 * 9.81)
    assert info["h"][1] == pytest.approx(h_b)


def test_safety_params_per_model():
    for model, dim in (("dry", 1), ("ice", 1), ("oracle", 5), ("oracle_preview", 5)):
        env = make(shield_model=model, randomize_start=False)
        _, info = env.reset(seed=0)
        assert env.unwrapped.safety_model.param_dim == dim
        assert info["safety_params"].shape == (dim,)
    env = make(shield_model="oracle", ice_segments=((0.0, 5.0),), randomize_start=False)
    _, info = env.reset(seed=0)
    assert info["safety_params"][4] == pytest.approx(0.1)  # on ice now
    env = make(shield_model="oracle_preview", randomize_start=False)  # ice at 80 m, v·4 s = 80 m
    _, info = env.reset(seed=0)
    assert info["model_mode"] == "ice" and info["mode"] == "dry"


def _violations(model: str, seed: int) -> int:
    env = CBFShield(make(shield_model=model, duration_s=12.0))
    _, info = env.reset(seed=seed)
    viol, done = 0, False
    while not done:
        _obs, _r, term, trunc, info = env.step(info["nominal_action"])
        viol += info["violation"]
        done = term or trunc
    return viol


@pytest.mark.parametrize("seed", [0, 1])
def test_preview_oracle_safe_dry_model_violates_on_ice(seed):
    assert _violations("oracle_preview", seed) == 0
    assert _violations("dry", seed) > 0


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="shield_model"):
        make(shield_model="wet")
    with pytest.raises(ValueError, match="ice_segments"):
        make(ice_segments=((5.0, 1.0),))
    with pytest.raises(ValueError, match="preview_s"):
        make(preview_s=-1.0)
    with pytest.raises(TypeError, match="not_an_argument"):
        make(not_an_argument=1)


@pytest.mark.parametrize("mode", ["dry", "ice"])
def test_road_as_params_model_equals_the_fixed_model_of_that_road(mode):
    """One builder: with p = [v_lead, f0, f1, f2, c_d] of a mode it gives that mode's fixed model."""
    M = ROAD_MODES[mode]
    fixed = acc_safety_model(M, ("headway", "braking"), 5.0, (1.0, 1.0), ROAD_MODES["dry"].u_max)
    oracle = switching_oracle_model(5.0, ROAD_MODES["dry"].u_max)
    assert oracle.param_dim == 5 and fixed.param_dim == 1
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = np.array([rng.uniform(0, 500), rng.uniform(0, 30), rng.uniform(5, 150)])
        v_lead = rng.uniform(0, 25)
        a = fixed.constraints(x, [v_lead])
        b = oracle.constraints(x, [v_lead, M.f0, M.f1, M.f2, M.c_d])
        np.testing.assert_allclose(b.h, a.h, rtol=1e-12)
        np.testing.assert_allclose(b.A, a.A, rtol=1e-12)
        np.testing.assert_allclose(b.b, a.b, rtol=1e-12, atol=1e-12)


def test_one_plant_rhs_for_both_envs():
    """ACC-v2 and the switching road use the same right-hand side; only the road constants differ."""
    s = np.array([0.0, 20.0, 50.0, 14.0])
    dry = plant_rhs(s, 1000.0, -2.0, ROAD_MODES["dry"])
    ice = plant_rhs(s, 1000.0, -2.0, ROAD_MODES["ice"], lead_accel_max=0.1 * 9.81)
    assert dry[1] == pytest.approx((1000.0 - (0.3 + 15.0 * 20 + 0.75 * 400)) / 1650)
    assert ice[1] == pytest.approx((1000.0 - (0.1 + 5.0 * 20 + 0.25 * 400)) / 1650)
    assert dry[3] == -2.0 and ice[3] == pytest.approx(-0.981)  # lead limited to its surface's c_d g
    np.testing.assert_array_equal(dry[[0, 2]], [20.0, -6.0])
    mismatch = plant_rhs(s, 0.0, 0.0, ACCParams(), mass_scale=2.0, friction_scale=3.0)
    assert mismatch[1] == pytest.approx(-3.0 * (0.1 + 5.0 * 20 + 0.25 * 400) / 3300)
    stopped = plant_rhs(np.array([0.0, 0.0, 5.0, 0.0]), -500.0, -1.0, ACCParams())
    assert stopped[1] == 0.0 and stopped[3] == 0.0  # brakes hold a stopped car, they do not reverse it
