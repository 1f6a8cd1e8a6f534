"""QuadrotorVIO-v2 (Q = '"Provably Safe" in the Wild'): ECBF rows in Q's appendix form, ideal plant,
field effects, parameter dataclasses, time limit."""

from __future__ import annotations

import inspect
import math
import re

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.quadrotor import (
    FLAT_PARAMS,
    TRIALS,
    NominalParams,
    QuadrotorParams,
    QuadrotorVIOEnv,
    QuadrotorVIOParams,
    SafeSetParams,
    VIOErrorParams,
    WindParams,
    quad_safety_model,
    signed_distance_superellipse,
)
from safe_envs.quadrotor.env import DEPRECATED_PARAMS, KEPT_PARAMS
from safe_envs.quadrotor.model import SAMPLED_DATA_MARGIN, U_MAX, hold_drop_bound
from shields import CBFShield


@pytest.mark.parametrize("gains", [(3.0, 4.0), (6.0, 8.0)])
@pytest.mark.parametrize("sizes", [(1.0, 1.0, 1.0), (1.3, 0.7, 0.8)])
def test_ecbf_rows_match_paper_appendix(gains, sizes):
    """Q appendix: A = [−4 r1³/a1⁴, −4 r2³/a2⁴], b = Σ(12 r² ṙ²/a⁴ + k1 r⁴/a⁴ + k2 4 r³ ṙ/a⁴) − k1 d_s."""
    a1, a2, d_s = sizes
    k1, k2 = gains
    sm = quad_safety_model(a1, a2, d_s, gains)
    rng = np.random.default_rng(0)
    a = np.array([a1, a2])
    for _ in range(20):
        x = rng.uniform(-3, 3, 4)
        o = rng.uniform(-1, 1, 2)
        r, rd = x[:2] - o, x[2:]
        A = -4 * r**3 / a**4
        b = np.sum(12 * r**2 * rd**2 / a**4 + k1 * r**4 / a**4 + k2 * 4 * r**3 * rd / a**4) - k1 * d_s
        c = sm.constraints(x, o)
        np.testing.assert_allclose(c.A[0], A, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(c.b[0], b, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(c.h[0], np.sum((r / a) ** 4) - d_s, rtol=1e-12, atol=1e-12)
    assert sm.relative_degrees == (2,)


def test_normalised_action_scales_rows():
    env_n = QuadrotorVIOEnv()
    env_m = QuadrotorVIOEnv(normalize_action=False)
    x, o = np.array([1.2, -0.4, -0.3, 0.5]), np.zeros(2)
    cn, cm = env_n.safety_model.constraints(x, o), env_m.safety_model.constraints(x, o)
    np.testing.assert_allclose(cn.A, cm.A * env_n.u_max)
    np.testing.assert_allclose(cn.b, cm.b)
    assert env_m.u_max == pytest.approx(9.81 * math.tan(math.radians(30)))
    np.testing.assert_allclose(env_m.action_space.high, [env_m.u_max] * 2, rtol=1e-6)


def test_ideal_plant_is_the_shield_model():
    env = QuadrotorVIOEnv(ideal=True, normalize_action=False)
    _, info = env.reset(seed=3, options={"start": (2.0, 3.0), "goal": (-2.0, -3.0)})
    x = info["true_state"].copy()
    np.testing.assert_array_equal(info["state_estimate"], x)
    rng = np.random.default_rng(0)
    for _ in range(30):
        u = rng.uniform(-5, 5, 2)
        _, _, _, _, info = env.step(u.astype(np.float32))
        u = u.astype(np.float32).astype(float)
        x = np.concatenate([x[:2] + x[2:] * env.dt + 0.5 * u * env.dt**2, x[2:] + u * env.dt])
        np.testing.assert_allclose(info["true_state"], x, atol=1e-9)
        np.testing.assert_array_equal(info["state_estimate"], info["true_state"])
        assert np.all(info["wind"] == 0)


def test_trials_cross_the_obstacle():
    assert len(TRIALS) == 16
    for start, goal in TRIALS:
        s = np.linspace(0, 1, 400)[:, None]
        path = np.asarray(start) * (1 - s) + np.asarray(goal) * s
        d = [signed_distance_superellipse(p, np.zeros(2), 1, 1, 1) for p in path]
        assert min(d) < -0.1


def test_ideal_plain_ecbf_never_violates_16_trials():
    """Q §V: with perfect state, no wind and no delay no trial violates (all 16, ≈ 2 s)."""
    for i in range(len(TRIALS)):
        env = CBFShield(QuadrotorVIOEnv(ideal=True, trial=i, normalize_action=False))
        _, info = env.reset(seed=i)
        min_h, done = np.inf, False
        while not done:
            _, _, term, trunc, info = env.step(info["nominal_action"])
            min_h = min(min_h, float(info["h"][0]))
            done = term or trunc
        assert min_h >= 0.0, (i, min_h)
        assert info["success"], i


def test_nominal_alone_violates_and_is_capped():
    env = QuadrotorVIOEnv(ideal=True, trial=0, normalize_action=False)
    _, info = env.reset(seed=0)
    viol = False
    for _ in range(2000):
        assert np.linalg.norm(info["nominal_action"]) <= 1.0 + 1e-6
        _, _, term, trunc, info = env.step(info["nominal_action"])
        viol |= info["violation"]
        if term or trunc:
            break
    assert viol and info["success"]


def test_field_effects_present_and_seeded():
    env = QuadrotorVIOEnv(normalize_action=False)
    errs, winds, jumps = [], [], 0
    for seed in range(6):
        _, info = env.reset(seed=seed)
        for _ in range(400):
            _, _, term, trunc, info = env.step(info["nominal_action"])
            errs.append(np.abs(info["estimate_error"][:2]).max())
            winds.append(np.hypot(*info["wind"]))
            jumps += info["estimate_jump"]
            if term or trunc:
                break
    assert jumps >= 1
    assert max(errs) > 0.1 and np.median(errs) < 0.1
    assert 0 < max(winds) <= 10 / 3.6 + 1e-9
    # wind does not depend on the actions: same seed, different policy, same gusts
    a, b = QuadrotorVIOEnv(normalize_action=False), QuadrotorVIOEnv(normalize_action=False)
    a.reset(seed=11)
    b.reset(seed=11)
    for _ in range(50):
        ia = a.step(np.zeros(2, np.float32))[-1]
        ib = b.step(np.ones(2, np.float32))[-1]
    np.testing.assert_array_equal(ia["wind"], ib["wind"])


def test_gym_make_ideal_and_bad_arguments():
    env = gym.make("safe_envs/QuadrotorVIO-v2", ideal=True)
    assert env.unwrapped.delay_steps == 0 and env.unwrapped.drag == 0
    with pytest.raises(ValueError, match="trial"):
        QuadrotorVIOEnv(trial=16)
    with pytest.raises(ValueError, match="drag"):
        QuadrotorVIOParams().with_(vehicle={"drag": -1.0})
    with pytest.raises(ValueError, match="reset options"):
        QuadrotorVIOEnv().reset(seed=0, options={"bogus": 1})
    complex_poles = QuadrotorVIOParams().with_(**{"safe_set.ecbf_gains": (1.0, 1.0)})
    with pytest.raises(ValueError):
        QuadrotorVIOEnv(params=complex_poles)  # rejected by shields.Barrier


def test_injected_jump_into_obstacle_gives_huge_unclipped_demand():
    """Q F1: an estimate jump to near the obstacle centre makes the ECBF ask for ≫ u_max."""
    from shields import MitigatedCBFShield

    env = MitigatedCBFShield(QuadrotorVIOEnv(ideal=True, trial=0, normalize_action=False))
    _, info = env.reset(seed=0, options={"inject_jumps": [(0.5, 0.3, -0.2)]})
    for _ in range(25):
        _, _, _, _, info = env.step(info["nominal_action"])
        if info["estimate_jump"]:
            break
    np.testing.assert_allclose(info["estimate_error"][:2], [0.3, -0.2], atol=1e-12)
    _, info = env.reset(seed=0, options={"inject_jumps": [(1.0, 0.97)]})  # 97 % of the way in
    demand = 0.0
    for _ in range(60):
        _, _, _, _, info = env.step(info["nominal_action"])
        demand = max(demand, info["shield_unclipped_demand"])
    assert demand > 20 * env.unwrapped.u_max  # ≈ 300 m/s² here (estimate 0.12 m from the centre)
    assert np.all(np.abs(info["shield_applied"]) <= env.unwrapped.u_max + 1e-6)


# ---------------------------------------------------------------------------- arguments and parameters
def _documented_arguments(cls) -> set[str]:
    """Argument names in the first column of the docstring's ``## Arguments`` table."""
    section = cls.__doc__.split("## Arguments", 1)[1].split("\n    ## ", 1)[0]
    rows = [line.strip() for line in section.splitlines() if line.strip().startswith("| ``")]
    return {name for row in rows for name in re.findall(r"``(\w+)``", row.split("|")[1])}


def test_arguments_table_matches_signature_and_params():
    parameters = inspect.signature(QuadrotorVIOEnv).parameters
    names = {n for n, p in parameters.items() if p.kind is not p.VAR_KEYWORD}
    assert _documented_arguments(QuadrotorVIOEnv) == names
    assert set(KEPT_PARAMS) <= names and not set(DEPRECATED_PARAMS) & names
    # every dataclass field is either a kept flat knob or a deprecated keyword naming its group
    assert set(KEPT_PARAMS) | set(DEPRECATED_PARAMS) == set(FLAT_PARAMS)
    assert all(DEPRECATED_PARAMS[k] == f"{FLAT_PARAMS[k]}.{k}" for k in DEPRECATED_PARAMS)


def test_deprecated_flat_keywords_warn_with_the_field_and_still_apply():
    with pytest.warns(DeprecationWarning, match=r"QuadrotorVIOParams\.vehicle\.drag") as record:
        env = QuadrotorVIOEnv(drag=0.4, duration_s=1.0)
    assert len(record) == 1
    assert env.params == QuadrotorVIOParams().with_(vehicle={"drag": 0.4})
    with pytest.warns(DeprecationWarning, match=r"wind\.wind_mean_kmh"):
        env = gym.make("safe_envs/QuadrotorVIO-v2", wind_mean_kmh=8.0).unwrapped
    assert env.params.wind.wind_mean_kmh == 8.0


def test_kept_flat_knob_overrides_its_params_field():
    params = QuadrotorVIOParams().with_(nominal={"nominal_detour_speed": 0.2}, vehicle={"drag": 0.1})
    env = QuadrotorVIOEnv(params=params, nominal_detour_speed=0.0)
    assert env.params.nominal.nominal_detour_speed == 0.0 and env.params.vehicle == params.vehicle
    assert QuadrotorVIOEnv(params=params).params == params  # None: the value in params


def test_with_validates_nested_and_dotted_changes_and_names_unknown_ones():
    a = QuadrotorVIOParams().with_(vio={"jump_rate_hz": 1.0}, safe_set={"a1": 1.5})
    b = QuadrotorVIOParams().with_(**{"vio.jump_rate_hz": 1.0, "safe_set.a1": 1.5})
    assert a == b == QuadrotorVIOParams().with_flat({"jump_rate_hz": 1.0, "a1": 1.5})
    assert a.vio.jump_rate_near_hz == 0.4  # the other fields keep their values
    with pytest.raises(TypeError, match=r"QuadrotorVIOParams\.vio got unknown parameters \['jump_hz'\]"):
        QuadrotorVIOParams().with_(vio={"jump_hz": 1.0})
    with pytest.raises(TypeError, match=r"unknown parameters \['wnd'\]"):
        QuadrotorVIOParams().with_(wnd={"wind_mean_kmh": 1.0})
    with pytest.raises(ValueError, match="jump_large_prob"):
        QuadrotorVIOParams().with_(vio={"jump_large_prob": 1.5})
    with pytest.raises(TypeError, match="vehicle"):
        QuadrotorVIOParams().with_(vehicle=3.0)  # a group must stay a QuadrotorParams


def test_unknown_kwargs_raise():
    with pytest.raises(TypeError, match=r"unexpected keyword arguments \['wind_speed'\]"):
        QuadrotorVIOEnv(wind_speed=3.0)
    with pytest.raises(TypeError):
        gym.make("safe_envs/QuadrotorVIO-v2", max_episode_steps_typo=1)
    with pytest.raises(TypeError, match="allowed"):
        QuadrotorVIOParams().with_flat({"wind_speed": 3.0})
    with pytest.raises(TypeError, match="params"):
        QuadrotorVIOEnv(params={"drag": 0.1})


@pytest.mark.parametrize(
    "kwargs",
    [
        {"obstacle": (math.nan, 0.0)},
        {"obstacle": (0.0, math.inf)},
        {"obstacle": (1.0, 2.0, 3.0)},
        {"a1": math.nan},
        {"d_s": 0.0},
        {"ecbf_gains": (math.nan, 4.0)},
        {"nominal_gains": (-0.8, math.inf)},
        {"jump_small_m": (0.3, 0.02)},
        {"jump_large_prob": 1.5},
        {"jump_recovery_s": 0.0},
        {"wind_tau_s": 0.0},
        {"goal_radius": math.nan},
        {"duration_s": -1.0},
    ],
)
def test_non_finite_or_out_of_range_parameters_rejected(kwargs):
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=name):
        if name in FLAT_PARAMS:
            QuadrotorVIOParams().with_flat(kwargs)
        else:
            QuadrotorVIOEnv(**kwargs)


def test_nan_obstacle_rejected_through_gym_make_and_dataclass():
    with pytest.raises(ValueError, match="obstacle"), pytest.warns(DeprecationWarning, match="obstacle"):
        gym.make("safe_envs/QuadrotorVIO-v2", obstacle=(np.nan, 0.0))  # the deprecated keyword too
    with pytest.raises(ValueError, match="obstacle"):
        SafeSetParams(obstacle=(0.0, float("nan")))
    with pytest.raises(TypeError, match="drag"):
        QuadrotorParams(drag="0.3")
    assert VIOErrorParams(jump_recovery_s=math.inf).jump_recovery_s == math.inf  # permanent jumps


def test_params_round_trip_flat_kwargs_equal_dataclass():
    flat = {
        "delay_s": 0.06,
        "drag": 0.25,
        "wind_mean_kmh": 7.0,
        "wind_tau_s": 1.5,
        "pos_noise_std": 0.02,
        "jump_small_m": [0.05, 0.2],
        "jump_recovery_s": 2.0,
        "obstacle": (1.0, -0.5),
        "a1": 1.2,
        "ecbf_gains": (6.0, 8.0),
        "nominal_u_max": 0.8,
        "buffer_m": 0.3,
    }
    params = QuadrotorVIOParams(
        vehicle=QuadrotorParams(delay_s=0.06, drag=0.25),
        wind=WindParams(wind_mean_kmh=7.0, wind_tau_s=1.5),
        vio=VIOErrorParams(pos_noise_std=0.02, jump_small_m=(0.05, 0.2), jump_recovery_s=2.0),
        safe_set=SafeSetParams(obstacle=(1.0, -0.5), a1=1.2, ecbf_gains=(6.0, 8.0), buffer_m=0.3),
        nominal=NominalParams(nominal_u_max=0.8),
    )
    with pytest.warns(DeprecationWarning):  # the flat keywords of 0.3 still build the same env
        a = gym.make("safe_envs/QuadrotorVIO-v2", duration_s=2.0, **flat).unwrapped
    b = QuadrotorVIOEnv(duration_s=2.0, params=params)
    assert a.params == b.params == QuadrotorVIOParams().with_flat(flat)
    assert QuadrotorVIOParams().with_flat(a.params.flat()) == a.params
    assert {k: a.params.flat()[k] for k in flat} == {**flat, "jump_small_m": (0.05, 0.2)}
    # flat keywords override fields of params=
    with pytest.warns(DeprecationWarning, match="drag"):
        c = QuadrotorVIOEnv(params=params, drag=0.4)
    assert c.params.vehicle.drag == 0.4 and c.params.wind == params.wind
    oa, ia = a.reset(seed=5)
    ob, ib = b.reset(seed=5)
    np.testing.assert_array_equal(oa, ob)
    for _ in range(60):
        oa, ra, *_, ia = a.step(ia["nominal_action"])
        ob, rb, *_, ib = b.step(ib["nominal_action"])
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb
        np.testing.assert_array_equal(ia["true_state"], ib["true_state"])


def test_ideal_switches_effects_off_in_params():
    params = QuadrotorVIOParams().with_flat({"drag": 0.9, "wind_mean_kmh": 8.0})
    env = QuadrotorVIOEnv(ideal=True, params=params)
    assert env.params == params.idealised()
    assert (
        env.params.vehicle.drag == 0 and env.params.wind.wind_mean_kmh == 0 and env.params.vio.drift_std == 0
    )


def test_time_limit_is_duration_s_only():
    """No ``max_episode_steps`` in the registry: ``duration_s=50`` runs 2500 steps of 0.02 s."""
    env = gym.make("safe_envs/QuadrotorVIO-v2", duration_s=50)
    assert env.spec.max_episode_steps is None
    _, info = env.reset(seed=0, options={"start": (5.0, 0.0), "goal": (500.0, 500.0)})  # unreachable
    zeros = np.zeros(2, np.float32)
    steps, term, trunc = 0, False, False
    while not (term or trunc):
        _, _, term, trunc, info = env.step(zeros)
        steps += 1
    assert steps == 2500 and trunc and not term and not info["success"]
    env.close()


def _adversary_min_h(monkeypatch, margin, seed=100012, steps=800):
    """min h at the samples and at the plant's sub-steps: ideal plant, CBF shield, adversary policy."""
    import safe_envs.quadrotor.env as quad_env
    from safe_envs.evaluation.policies import make_policy

    positions = []
    advance = quad_env.advance_plant

    def recording(p, v, tilt, tilt_in, wind, drag, lag, h, substeps):
        for _ in range(substeps):
            p, v, tilt = advance(p, v, tilt, tilt_in, wind, drag, lag, h, 1)
            positions.append(p.copy())
        return p, v, tilt

    monkeypatch.setattr(quad_env, "advance_plant", recording)
    base = QuadrotorVIOEnv(ideal=True, sampled_data_margin=margin)
    env = CBFShield(base)
    _, info = env.reset(seed=seed)
    policy = make_policy("adversary", env.action_space, 0, base.safety_model)
    sampled = [info["h"][0]]
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(policy(None, info))
        sampled.append(info["h"][0])
        if terminated or truncated:
            break
    p = np.array(positions)
    return min(sampled), float(np.min(p[:, 0] ** 4 + p[:, 1] ** 4 - 1.0))


def test_sampled_data_margin_keeps_adversary_safe_between_samples(monkeypatch):
    """Ideal plant: without the margin the adversary (seed 100012, 3 m/s at the boundary) enters the
    obstacle's safe set by ~0.013 in h; with the default ideal margin (derived) h ≥ −1e-9 at samples and
    sub-steps."""
    assert QuadrotorVIOEnv(ideal=True).sampled_data_margin == "derived"
    assert QuadrotorVIOEnv().sampled_data_margin == 0.0
    with pytest.raises(ValueError, match="sampled_data_margin"):
        QuadrotorVIOEnv(sampled_data_margin="proven")
    at_samples, at_substeps = _adversary_min_h(monkeypatch, 0.0)
    assert at_samples < -1e-3 and at_substeps < -1e-3
    at_samples, at_substeps = _adversary_min_h(monkeypatch, None)
    assert at_samples >= -1e-9 and at_substeps >= -1e-9


def test_margin_lowers_hddot_by_mu_only():
    """The margin shifts the ECBF row's b by −μ and leaves A and h (ψ(t_k) ≥ μ is enforced)."""
    plain, shifted = quad_safety_model(margin=0.0), quad_safety_model(margin=0.25)
    rng = np.random.default_rng(1)
    for _ in range(10):
        x, o = rng.uniform(-3, 3, 4), rng.uniform(-0.5, 0.5, 2)
        c0, c1 = plain.constraints(x, o), shifted.constraints(x, o)
        np.testing.assert_allclose(c1.A, c0.A, rtol=1e-12)
        np.testing.assert_allclose(c1.h, c0.h, rtol=1e-12)
        np.testing.assert_allclose(c1.b, c0.b - 0.25, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="margin"):
        quad_safety_model(margin=-1.0)


def test_hold_drop_bound_against_brute_force():
    """ψ's fall over one exact zero-order hold never exceeds hold_drop_bound on sampled states."""
    v_max, h_max, dt, (k0, k1) = 1.5, 1.0, 0.02, (3.0, 4.0)
    bound = hold_drop_bound(v_max, h_max, dt)
    rng = np.random.default_rng(2)
    t = np.linspace(0.0, dt, 41)[:, None]
    worst = 0.0
    for _ in range(400):
        th = rng.uniform(0, 2 * np.pi)
        s4 = rng.uniform(1.0, 1.0 + h_max)  # (Δx)⁴ + (Δy)⁴ = h + d_s
        d = np.array([np.cos(th), np.sin(th)])
        d *= (s4 / np.sum(d**4)) ** 0.25
        v = rng.uniform(-v_max, v_max, 2)
        u = rng.choice([-1.0, 1.0], 2) * U_MAX * rng.uniform(0.5, 1.0, 2)
        dd, vv = d + v * t + 0.5 * u * t * t, v + u * t
        h = np.sum(dd**4, axis=1) - 1.0
        hd = np.sum(4 * dd**3 * vv, axis=1)
        hdd = np.sum(12 * dd**2 * vv**2 + 4 * dd**3 * u, axis=1)
        psi = hdd + k1 * hd + k0 * h
        worst = max(worst, psi[0] - psi.min())
    assert 0.0 < worst <= bound
    assert worst > 0.1 * bound  # the bound is not vacuous (a fall of ~6 is reached)


def _near_boundary_cases(rng, n, scale):
    """``n`` states of ``C = {h ≥ 0, h1 = ḣ + h ≥ 0}`` (poles 1, 3 of K = (3, 4)) with ``h`` and ``h1`` in
    ``[0, scale]``, a tangential speed up to 2 m/s, and one input per state on the box."""
    out = []
    for _ in range(n):
        th = rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(th), np.sin(th)])
        h0 = rng.uniform(0, scale)
        d *= ((1.0 + h0) / np.sum(d**4)) ** 0.25  # h(p) = h0
        grad = 4 * d**3
        n_hat = grad / np.linalg.norm(grad)
        t_hat = np.array([-n_hat[1], n_hat[0]])
        v = rng.uniform(-2.0, 2.0) * t_hat
        v += ((rng.uniform(0, scale) - h0) - grad @ v) / (grad @ n_hat) * n_hat  # h1 in [0, scale]
        out.append((np.concatenate([d, v]), rng.uniform(-U_MAX, U_MAX, 2)))
    return out


def _on_row(A, b, u):
    """Move ``u`` along the row's normal onto ``A u = b`` (the row's boundary) and clip it to the box;
    ``None`` if the clipped input leaves the row."""
    a = A[0]
    u = np.clip(u + (b[0] - a @ u) / (a @ a) * a, -U_MAX, U_MAX)
    return u if a @ u <= b[0] + 1e-12 else None


def _hold_minima(x, u, dt=0.02, n=81):
    """min over one exact hold (``n`` instants, 4 sub-steps among them) of ``h``, ``h1 = ḣ + h`` and ψ."""
    t = np.linspace(0.0, dt, n)[:, None]
    d, v = x[:2] + x[2:] * t + 0.5 * u * t * t, x[2:] + u * t
    h = np.sum(d**4, axis=1) - 1.0
    hd = np.sum(4 * d**3 * v, axis=1)
    psi = np.sum(12 * d**2 * v**2 + 4 * d**3 * u, axis=1) + 4.0 * hd + 3.0 * h
    return h.min(), (hd + h).min(), psi.min()


@pytest.mark.parametrize("margin", [0.0, SAMPLED_DATA_MARGIN])
@pytest.mark.parametrize("scale", [1e-7, 0.05])
def test_derived_hold_margin_keeps_h_nonnegative_over_the_hold(scale, margin):
    """The derived condition ψ(t_k) ≥ μ(x_k) (:func:`hold_margin`) keeps h ≥ 0, h1 ≥ 0 and ψ ≥ 0 at
    every instant of the exact hold (sub-steps and the next sample included) for inputs on the row's
    boundary, the worst the shield may send; with μ = 0, and with the former constant μ = 0.1, the same
    construction leaves C (h < 0 near C's corner, ψ < 0 everywhere)."""
    derived = quad_safety_model(hold_s=0.02)
    plain = quad_safety_model(margin=margin)
    rng = np.random.default_rng(7)
    o = np.zeros(2)
    worst_derived, worst_plain, checked = np.inf, np.inf, 0
    for x, u0 in _near_boundary_cases(rng, 300, scale):
        for model, is_derived in ((derived, True), (plain, False)):
            c = model.constraints(x, o)
            u = _on_row(c.A, c.b, u0)
            if u is None:
                continue
            h, h1, psi = _hold_minima(x, u)
            if is_derived:
                checked += 1
                worst_derived = min(worst_derived, h, h1, psi)
            else:
                worst_plain = min(worst_plain, h if scale < 1e-3 else psi)
    assert checked > 200
    assert worst_derived >= -1e-12
    assert worst_plain < -1e-6  # h itself goes negative (near C's corner), or ψ does


def test_hold_margin_matches_the_models_row_shift_and_its_size():
    """The model with ``hold_s`` lowers the row's b by exactly μ(x) + QP_TOLERANCE + the action's float32
    rounding (A and h unchanged);
    μ at rest on the boundary is about Δ²M/2 (a few 1e-2), far below the old 0.1 constant's cost there."""
    from safe_envs.quadrotor.model import ACTION_ROUNDING, QP_TOLERANCE, hold_margin

    plain, derived = quad_safety_model(), quad_safety_model(hold_s=0.02)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, o = rng.uniform(-2, 2, 4), rng.uniform(-0.5, 0.5, 2)
        c0, c1 = plain.constraints(x, o), derived.constraints(x, o)
        mu = hold_margin(x, o, 1.0, 1.0, 1.0, (3.0, 4.0), U_MAX, 0.02)
        assert mu >= 0.0
        np.testing.assert_allclose(c1.A, c0.A, rtol=1e-12)
        np.testing.assert_allclose(c1.h, c0.h, rtol=1e-12)
        rounding = ACTION_ROUNDING * U_MAX * np.sum(np.abs(4 * (x[:2] - o) ** 3))
        np.testing.assert_allclose(c1.b, c0.b - mu - QP_TOLERANCE - rounding, rtol=1e-12, atol=1e-12)
    at_rest = hold_margin(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(2), 1.0, 1.0, 1.0, (3.0, 4.0), U_MAX, 0.02)
    assert 0.01 < at_rest < 0.05
    with pytest.raises(ValueError, match="hold_s"):
        quad_safety_model(hold_s=0.0)


def test_detour_velocity_is_tangential_only_when_the_goal_is_behind():
    """Tangential to the boundary (⟂ ∇h), on the side the vehicle is on, zero far away or with a free
    path; works on a batch."""
    from safe_envs.quadrotor.model import detour_velocity

    o = np.zeros(2)
    v = detour_velocity(np.array([1.05, 0.2]), np.array([-5.0, 0.0]), o, 1.0, 1.0, 1.0, 0.5)
    grad = 4 * np.array([1.05, 0.2]) ** 3
    assert abs(v @ grad) <= 1e-12 * np.linalg.norm(grad)
    assert v[1] > 0.0 and 0.0 < np.linalg.norm(v) <= 0.5  # goes round the top, the side it is on
    below = detour_velocity(np.array([1.05, -0.2]), np.array([-5.0, 0.0]), o, 1.0, 1.0, 1.0, 0.5)
    assert below[1] < 0.0
    on_line = detour_velocity(np.array([1.0, 0.0]), np.array([-5.0, 0.0]), o, 1.0, 1.0, 1.0, 0.5)
    # on h = 0, head-on: the tie is broken, full speed
    assert np.linalg.norm(on_line) == pytest.approx(0.5, rel=1e-9)
    np.testing.assert_array_equal(
        detour_velocity(np.array([3.0, 0.0]), np.array([-5.0, 0.0]), o, 1, 1, 1, 0.5), 0
    )
    np.testing.assert_array_equal(
        detour_velocity(np.array([1.05, 0.0]), np.array([5.0, 0.0]), o, 1, 1, 1, 0.5), 0
    )
    P = np.array([[1.05, 0.2], [1.05, -0.2]])
    batch = detour_velocity(P, np.array([[-5.0, 0.0], [-5.0, 0.0]]), o, 1.0, 1.0, 1.0, 0.5)
    np.testing.assert_allclose(batch, np.stack([v, below]), rtol=1e-15, atol=0)


@pytest.mark.parametrize("detour, arrives", [(0.0, False), (0.5, True)])
def test_plain_nominal_stops_on_a_flat_face_and_the_detour_arrives(detour, arrives):
    """Goal on the normal of a flat face (ideal plant, derived margin): Q's plain nominal rests on the
    face (a CBF-QP equilibrium); the detour term takes the vehicle round and to the goal (in about 11 s)."""
    base = QuadrotorVIOEnv(ideal=True, nominal_detour_speed=detour, duration_s=14.0)
    env = CBFShield(base)
    _, info = env.reset(seed=0, options={"start": (1.6, 0.05), "goal": (-2.0, 0.05)})
    min_h = info["h"][0]
    while True:
        _, _, terminated, truncated, info = env.step(base.nominal_policy(info["state_estimate"]))
        min_h = min(min_h, info["h"][0])
        if terminated or truncated:
            break
    assert info["success"] is arrives and min_h >= 0.0
    if not arrives:
        assert abs(info["true_state"][0] - 1.0) < 0.01 and np.all(np.abs(info["true_state"][2:]) < 1e-3)
