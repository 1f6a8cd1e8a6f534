"""ACC-v2: constraint rows against hand derivations and finite differences, the CLF, options, docstrings,
the lead model, its sampled-data margin and the any-policy guarantee (worst case, policies)."""

from __future__ import annotations

import inspect
import re

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.acc import (
    LEAD_ACCEL_RANGE,
    ROAD_MODES,
    ACCEnv,
    ACCHighwayEnv,
    ACCParams,
    ACCSwitchingEnv,
    acc_lead_model,
    acc_safety_model,
    clf_action,
    clf_force,
    ego_accel_bound,
    plant_rhs,
    sampled_data_margin,
)
from safe_envs.acc.state import NO_EVENT, LeadEvents
from safe_envs.core import rk4
from shields import CBFShield
from shields.core import ShieldCore

P = ACCParams()


def hand_rows(x, v0, alpha=5.0, k=(1.0, 1.0), scale=P.u_max):
    """A u ≤ b rows derived on paper for u in units of `scale` newtons."""
    _, v, z = x
    m, Th, cdg = P.mass, P.T_h, P.c_d * P.g
    Fr = P.f0 + P.f1 * v + P.f2 * v**2
    vdot0 = -Fr / m  # v̇ without input
    # headway: h = z − T_h v, ḣ = v0 − v − T_h (u s − F_r)/m
    h1 = z - Th * v
    A1, b1 = Th * scale / m, v0 - v - Th * vdot0 + alpha * h1
    # braking: h = z − T_h v − (v0 − v)²/(2 c_d g), ∂h/∂v = −T_h + (v0 − v)/(c_d g)
    h2 = h1 - (v0 - v) ** 2 / (2 * cdg)
    dhdv = -Th + (v0 - v) / cdg
    A2, b2 = -dhdv * scale / m, (v0 - v) + dhdv * vdot0 + alpha * h2
    # gap: h = z − z_min, ḣ = v0 − v, ḧ = −v̇; cascade (s+k1)(s+k2)
    h3 = z - P.z_min
    c1, c0 = k[0] + k[1], k[0] * k[1]
    A3, b3 = scale / m, -vdot0 + c1 * (v0 - v) + c0 * h3
    return np.array([[A1], [A2], [A3]]), np.array([b1, b2, b3]), np.array([h1, h2, h3])


@pytest.mark.parametrize("seed", range(5))
def test_rows_match_hand_derivation(seed):
    rng = np.random.default_rng(seed)
    sm = acc_safety_model(P, ("headway", "braking", "gap"), 5.0, (1.0, 1.0), P.u_max)
    x = np.array([rng.uniform(0, 100), rng.uniform(0, 30), rng.uniform(5, 150)])
    v0 = rng.uniform(0, 25)
    c = sm.constraints(x, [v0])
    A, b, h = hand_rows(x, v0)
    np.testing.assert_allclose(c.h, h, rtol=1e-12)
    np.testing.assert_allclose(c.A, A, rtol=1e-12)
    np.testing.assert_allclose(c.b, b, rtol=1e-10, atol=1e-10)
    assert sm.relative_degrees == (1, 1, 2)


def test_newton_units_option():
    env = gym.make("safe_envs/ACC-v2", normalize_action=False)
    assert env.action_space.high[0] == pytest.approx(P.u_max, rel=1e-6)
    sm = env.unwrapped.safety_model
    c = sm.constraints([0.0, 20.0, 80.0], [14.0])
    A, _, _ = hand_rows([0.0, 20.0, 80.0], 14.0, scale=1.0)
    np.testing.assert_allclose(c.A, A[:2], rtol=1e-12)


def test_nominal_is_clf_closed_form():
    env = gym.make("safe_envs/ACC-v2")
    _, info = env.reset(seed=0)
    # v = 20 < v_d: u = F_r + 2.5 m (v_d − v) = 16700 N, saturated at the bound
    assert info["nominal_action"][0] == pytest.approx(1.0)
    u = env.unwrapped.nominal_policy(np.array([0.0, 23.9, 100.0]))
    fr = P.f0 + P.f1 * 23.9 + P.f2 * 23.9**2
    assert u[0] == pytest.approx((fr + 2.5 * P.mass * 0.1) / P.u_max, rel=1e-5)


def test_random_lead_profile_is_seeded_and_brakes():
    env = gym.make("safe_envs/ACC-v2", lead_profile="random")
    speeds = []
    for _ in range(2):
        _, info = env.reset(seed=11)
        vs = []
        for _ in range(1000):
            _, _, term, trunc, info = env.step(np.array([-1.0], np.float32))
            vs.append(info["lead_speed"])
            if term or trunc:
                break
        speeds.append(vs)
    assert speeds[0] == speeds[1]
    assert min(speeds[0]) < 14.0 - 1.0


def test_model_mismatch_changes_plant_not_model():
    a = gym.make("safe_envs/ACC-v2")
    b = gym.make("safe_envs/ACC-v2", mass_scale=1.3, friction_scale=3.0)
    assert a.unwrapped.safety_model is b.unwrapped.safety_model
    a.reset(seed=0)
    b.reset(seed=0)
    act = np.array([0.5], np.float32)
    _, _, _, _, ia = a.step(act)
    _, _, _, _, ib = b.step(act)
    assert ia["state_estimate"][1] > ib["state_estimate"][1]


@pytest.mark.parametrize(
    "kwargs", [{"lead_profile": "wild"}, {"barriers": ("nope",)}, {"mass_scale": -1.0}, {"dt": 0.0}]
)
def test_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        gym.make("safe_envs/ACC-v2", **kwargs)


def _old_clf_force(v, P):
    """The closed form both envs carried before the merge (ACCEnv and ACCSwitchingEnv, verbatim)."""
    fr = P.f0 + P.f1 * v + P.f2 * v * v
    e = v - P.vd
    if e < 0:
        return max(0.0, fr - 2.5 * P.mass * e)
    if e > 0:
        return min(0.0, fr - 2.5 * P.mass * e)
    return 0.0


def _old_acc_nominal(v, P, scale, space):
    a = np.clip(_old_clf_force(v, P) / scale, space.low, space.high)
    return np.asarray([a[0]], dtype=np.float32).reshape(1)


def _old_switching_nominal(v, M, scale, high):
    bound = min(M.u_max / scale, float(high))
    return np.array([np.clip(_old_clf_force(v, M) / scale, -bound, bound)], dtype=np.float32)


SPEEDS = [*np.linspace(0.0, 40.0, 161).tolist(), 24.0, 23.999999, 24.000001, 1e-9]


@pytest.mark.parametrize("road", ["benchmark", "dry", "ice"])
def test_one_clf_equals_the_old_closed_forms(road):
    P = ACCParams() if road == "benchmark" else ROAD_MODES[road]
    for scale in (ROAD_MODES["dry"].u_max, 1.0):  # normalised actions and newtons
        env = ACCEnv(normalize_action=scale != 1.0)
        high = float(env.action_space.high[0])
        for v in SPEEDS:
            assert clf_force(v, P) == _old_clf_force(v, P)
            np.testing.assert_array_equal(
                clf_action(v, P, scale, high), _old_switching_nominal(v, P, scale, high)
            )
            if road == "benchmark":
                x = np.array([0.0, v, 50.0])
                np.testing.assert_array_equal(
                    env.nominal_policy(x), _old_acc_nominal(v, P, scale, env.action_space)
                )
    if road != "benchmark":
        env = ACCSwitchingEnv(shield_model=road)
        for v in SPEEDS:
            old = _old_switching_nominal(v, P, env.action_scale, env.action_space.high[0])
            np.testing.assert_array_equal(env.nominal_policy(np.array([0.0, v, 50.0])), old)


def test_clf_meets_its_condition_where_the_bound_allows():
    """V̇ = 2 e (u − F_r)/m ≤ −5 e² for the unbounded force, with equality when it is not 0."""
    P = ACCParams()
    for v in np.linspace(0.5, 40.0, 80):
        u, e = clf_force(v, P), v - P.vd
        fr = P.f0 + P.f1 * v + P.f2 * v * v
        vdot = 2 * e * (u - fr) / P.mass
        assert vdot <= -5.0 * e**2 + 1e-9 * max(1.0, e**2)
        if u != 0.0:
            assert vdot == pytest.approx(-5.0 * e**2, rel=1e-9)


def test_duration_s_sets_the_episode_length_and_success():
    env = CBFShield(gym.make("safe_envs/ACC-v2", duration_s=30))
    _, info = env.reset(seed=0)
    steps, done, successes = 0, False, []
    while not done:
        _, _, term, trunc, info = env.step(info["nominal_action"])
        steps += 1
        successes.append(info["success"])
        done = term or trunc
    assert steps == 1500 and trunc and not term
    assert successes[-1] and not any(successes[:-1])


@pytest.mark.parametrize(
    "env_id", ["safe_envs/ACC-v2", "safe_envs/ACCSwitching-v1", "safe_envs/ACCHighway-v0"]
)
def test_unknown_kwargs_raise(env_id):
    with pytest.raises(TypeError, match="not_an_argument"):
        gym.make(env_id, not_an_argument=1)


def _table_arguments(cls):
    section = cls.__doc__.split("## Arguments", 1)[1].split("## ", 1)[0]
    rows, started = [], False
    for line in (raw.strip() for raw in section.splitlines()):  # the first table: the constructor's
        if line.startswith("|"):
            started = True
            if line.startswith("| ``"):
                rows.append(line)
        elif started:
            break
    return [name for row in rows for name in re.findall(r"``(\w+)``", row.split("|")[1])]


@pytest.mark.parametrize("cls", [ACCEnv, ACCSwitchingEnv, ACCHighwayEnv])
def test_arguments_table_lists_the_constructor_keywords(cls):
    parameters = inspect.signature(cls.__init__).parameters.values()
    signature = [p.name for p in parameters if p.name != "self" and p.kind is not p.VAR_KEYWORD]
    assert _table_arguments(cls) == signature
    assert "render_mode" in signature


def test_bad_argument_types():
    with pytest.raises(TypeError, match="normalize_action"):
        ACCEnv(normalize_action="no")
    with pytest.raises(ValueError, match="state_noise_std"):
        ACCEnv(state_noise_std=float("nan"))
    with pytest.raises(ValueError, match="render_mode"):
        ACCEnv(render_mode="ansi")


def test_random_starts_are_inside_the_safe_set():
    """Rejection sampling: every randomised start has all barriers >= 0 (the raw ranges do not)."""
    env = gym.make("safe_envs/ACC-v2", randomize_start=True).unwrapped
    starts = [env.reset(seed=seed)[1]["h"] for seed in range(1500)]
    assert min(float(np.min(h)) for h in starts) >= 0.0
    # the raw box of starts reaches h_braking = 60 − 1.8·25 − 11²/(2·0.3·9.81) ≈ −5.6 m
    P = env.params
    assert 60.0 - P.T_h * 25.0 - (P.v0 - 25.0) ** 2 / (2 * P.c_d * P.g) < -5.0


# ---------------------------------------------------------------------- lead model, guarantee
B = P.c_d * P.g  # the ego's guaranteed deceleration
B_LEAD = -LEAD_ACCEL_RANGE[0]
LEAD_ALL = ("headway", "braking", "stopping", "gap")


def _grad(fun, x, eps=1e-6):
    return np.array([(fun(x + eps * e) - fun(x - eps * e)) / (2 * eps) for e in np.eye(x.size)])


@pytest.mark.parametrize("seed", range(4))
def test_lead_model_rows_are_the_lie_derivatives_of_one_definition(seed):
    """A = −L_g h, b = L_f h + α h of every lead-model barrier vs finite differences of h along f and g,
    and the stopping row against the hand derivation of its ḣ."""
    rng = np.random.default_rng(seed)
    sm = acc_lead_model(P, LEAD_ALL, 5.0, (1.0, 1.0), P.u_max, B_LEAD)
    assert sm.relative_degrees == (1, 1, 1, 2)
    v, v_l = rng.uniform(1, 30), rng.uniform(1, 30)
    if seed % 2:
        v_l = v - rng.uniform(0.5, 5)  # closing: the one-sided braking term is active
    x = np.array([rng.uniform(0, 100), v, rng.uniform(5, 150), v_l])
    p = np.array([rng.uniform(-3, 1.5), rng.uniform(0, 0.3)])
    c = sm.constraints(x, p)
    f, g = sm.dynamics(x, p)
    for i in range(3):  # the relative-degree-1 barriers
        grad = _grad(lambda z, i=i: sm.barrier_values(z, p)[i], x)
        assert c.A[i, 0] == pytest.approx(-grad @ g[:, 0], rel=1e-6, abs=1e-6)
        assert c.b[i] == pytest.approx(grad @ f + 5.0 * c.h[i], rel=1e-6, abs=1e-6)
    fr = P.f0 + P.f1 * v + P.f2 * v * v
    h_stop = x[2] - P.T_h * v - v**2 / (2 * B) + v_l**2 / (2 * B_LEAD)
    lf = v_l - v - p[1] + (P.T_h + v / B) * fr / P.mass + v_l * p[0] / B_LEAD
    assert c.h[2] == pytest.approx(h_stop, rel=1e-12)
    assert c.A[2, 0] == pytest.approx((P.T_h + v / B) * P.u_max / P.mass, rel=1e-12)
    assert c.b[2] == pytest.approx(lf + 5.0 * h_stop, rel=1e-10)


def test_random_lead_env_defends_stopping_and_reports_braking():
    env = gym.make("safe_envs/ACC-v2", lead_profile="random", randomize_start=False).unwrapped
    _, info = env.reset(seed=0)
    assert env.safety_model.barrier_names == ("headway", "stopping")
    assert env.true_model.barrier_names == ("headway", "braking")
    np.testing.assert_array_equal(info["state_estimate"], [0.0, 20.0, 100.0, 14.0])
    mu = sampled_data_margin(ego_accel_bound(P), B, 0.02, None, B_LEAD)
    np.testing.assert_allclose(info["safety_params"], [-B_LEAD, mu])
    assert info["h"][1] == pytest.approx(100 - P.T_h * 20 - 6.0**2 / (2 * B))  # one-sided, closing
    jerk = gym.make("safe_envs/ACC-v2", lead_profile="random", lead_jerk_bound=10.0).unwrapped
    _, info = jerk.reset(seed=0)
    assert info["safety_params"][0] == pytest.approx(-0.2)  # a_L = 0 measured, −J dt
    const = gym.make("safe_envs/ACC-v2").unwrapped
    assert const.safety_model.state_dim == 3 and const.safety_model.param_dim == 1
    assert const.sampled_data_mu == pytest.approx(sampled_data_margin(ego_accel_bound(P), B, 0.02, None, 0.0))
    with pytest.raises(ValueError, match="lead_jerk_bound"):
        ACCEnv(lead_jerk_bound=-1.0)
    starts = ACCEnv(lead_profile="random", randomize_start=True)  # drawn inside the defended set
    for seed in range(200):
        _, info = starts.reset(seed=seed)
        assert starts.safety_model.barrier_values(info["state_estimate"], info["safety_params"]).min() >= 0


def test_defended_set_lies_in_the_reported_one_and_full_braking_is_feasible_on_it():
    """stopping ≥ 0 and headway ≥ 0 ⇒ braking ≥ 0; full braking meets both defended rows (QP feasible)."""
    rng = np.random.default_rng(1)
    env = ACCEnv(lead_profile="random")
    sm, true = env.safety_model, env.true_model
    p = np.array([-B_LEAD, env.sampled_data_mu])
    inside = 0
    for _ in range(3000):
        v, v_l = rng.uniform(0, 40, 2)
        stop_gap = P.T_h * v + max(v**2 / (2 * B) - v_l**2 / (2 * B_LEAD), 0.0)
        x = np.array([0.0, v, stop_gap + rng.exponential(3.0) * (rng.random() < 0.8), v_l])
        c = sm.constraints(x, p)
        if np.min(c.h) < 0:
            continue
        inside += 1
        assert np.min(true.barrier_values(x, p)) >= -1e-9
        assert np.all(c.A @ sm.u_low <= c.b + 1e-9), (x, c)
    assert inside > 2000


def _worst_case_episode(barriers, steps=1000):
    """Lead braking at its bound from t = 0, ego on the defended set's boundary requesting full throttle."""
    env = ACCEnv(lead_profile="random")
    env.reset(seed=0)
    v, v_l = 22.0, 14.0
    lead = LeadEvents(
        np.array([[0, NO_EVENT]], np.int32),
        np.array([[NO_EVENT] * 2], np.int32),
        np.array([[-B_LEAD, 0.0]]),
        np.zeros(1, np.int32),
    )  # braking at b_L from t = 0 on
    x = np.array([[0.0, v, P.T_h * v + v**2 / (2 * B) - v_l**2 / (2 * B_LEAD)]])
    env.state = env.state._replace(x=x, v_lead=np.array([v_l]), lead=lead)
    sm = acc_lead_model(P, barriers, 5.0, (1.0, 1.0), P.u_max, B_LEAD)
    core = ShieldCore(sm, env.action_space)
    x, params = env._true_state(), env._true_params()
    hs, statuses = [], []
    for _ in range(steps):
        u, sinfo = core.filter_action(np.ones(1, np.float32), x, params)
        _, _, term, _, info = env.step(u)
        hs.append(np.concatenate([info["h"], sm.barrier_values(info["state_estimate"], params)]))
        statuses.append(sinfo["shield_status"])
        x, params = info["state_estimate"], info["safety_params"]
        if term:
            break
    return np.array(hs), statuses, env


def test_worst_case_lead_braking_from_the_boundary_keeps_h_nonnegative():
    hs, statuses, env = _worst_case_episode(("headway", "stopping"))
    assert hs.min() >= 0.0 and set(statuses) == {"optimal"}
    st = env.state
    assert st.v_lead[0] == 0.0 and st.x[0, 1] < 0.5 and st.x[0, 2] > 0.0  # both stopped (or crawling)
    # defending the one-sided braking barrier instead lets it go negative: the lead out-brakes the ego
    hs_braking, _, _ = _worst_case_episode(("headway", "braking"))
    assert hs_braking[:, 1].min() < -1.0


def test_sampled_data_margin_bounds_the_held_force_step():
    """h after one RK4 period of the plant ≥ h + dt·ḣ_model (μ inside ḣ; near ``v = 0`` the smaller of
    ``ḣ_model`` and its value with the car held, ``v̇ = 0``) for every defended barrier, inputs at the box vertices, lead
    accelerations at their bounds; and μ is not far from attained."""
    rng = np.random.default_rng(0)
    dt, worst = 0.02, np.inf
    for lead in ("constant", "random"):
        env = ACCEnv(lead_profile=lead, barriers=("headway", "braking"))
        sm, mu = env.safety_model, env.sampled_data_mu
        for k in range(1500):
            v = rng.uniform(0.0, 40.0) if k % 4 else 0.05
            v_l = 14.0 if lead == "constant" else rng.uniform(0.0, 30.0)
            s0 = np.array([0.0, v, rng.uniform(5.0, 120.0), v_l])
            u = rng.choice([-1.0, 1.0]) if k % 3 else rng.uniform(-1, 1)
            a_l = 0.0 if lead == "constant" else rng.choice([*LEAD_ACCEL_RANGE, -B_LEAD / 2])
            x0 = s0 if env.lead_model else s0[:3]
            p = np.array([-B_LEAD, mu]) if env.lead_model else np.array([v_l])
            c = sm.constraints(x0, p)
            hdot = c.b - 5.0 * c.h - c.A[:, 0] * u

            def rhs(t, y, u=u, a_l=a_l):
                return plant_rhs(y, u * P.u_max, a_l, P)

            s1 = rk4(rhs, s0, dt)
            s1[1], s1[3] = max(s1[1], 0.0), max(s1[3], 0.0)
            x1 = s1 if env.lead_model else s1[:3]
            if v < dt * ego_accel_bound(P):  # it may stop within the period: the plant then holds it
                hold = (P.f0 + P.f1 * v + P.f2 * v * v) / P.u_max  # the input with v̇ = 0
                hdot = np.minimum(hdot, c.b - 5.0 * c.h - c.A[:, 0] * hold)
            slack = sm.barrier_values(x1, p) - c.h - dt * hdot
            assert np.all(slack >= -1e-9), (lead, s0, u, a_l, slack)
            worst = min(worst, float(slack.min()))
    assert worst < 0.5 * dt * mu


SHORT = {"duration_s": 8.0}


@pytest.mark.parametrize("lead", ["constant", "random"])
@pytest.mark.parametrize("policy", ["random", "max", "bangbang", "adversary"])
def test_shielded_acc_never_violates_under_any_policy(lead, policy):
    from safe_envs.evaluation import make_run_env, run_episode

    env = make_run_env("safe_envs/ACC-v2", shield=True, env_kwargs={"lead_profile": lead, **SHORT})
    for seed in range(3):
        result = run_episode(env, policy, seed=100 + seed)
        assert not result.stats["violated"], (lead, policy, seed, result.stats)


SUB = 10  # sub-steps per period at which the motion between samples is checked


def _near_boundary_periods(
    lead: str, n: int, seed: int, sampled_data: bool = True
) -> tuple[int, float, float]:
    """``n`` random states near the defended set's boundary (least defended ``h`` in ``[0, 0.5]`` m, a
    quarter with the ego nearly stopped), each held for one period at the ends of the rows' admissible
    interval in the box (its vertices where the rows admit them) and at a random admissible input, the
    lead at its acceleration bounds or at a random one. The sample comes from the env's own plant step
    (:func:`~safe_envs.acc.plant.plant_step`); the motion between samples from ``SUB`` RK4 sub-steps of the
    same right-hand side (the speeds clipped at 0, as the plant holds a stopped car).

    Returns the periods checked, the least ``h_{k+1} − (1 − αΔ) h_k`` at the sample and the least
    ``h(t) − (1 − α t) h_k`` at the sub-steps over the defended barriers, or the least reported ``h``
    if smaller (m)."""
    from safe_envs.acc.plant import plant_step

    rng = np.random.default_rng(seed)
    env = ACCEnv(lead_profile=lead, sampled_data=sampled_data)
    sm, true, mu, dt, alpha = env.safety_model, env.true_model, env.sampled_data_mu, env.dt, 5.0
    checked, worst_sample, worst_sub = 0, np.inf, np.inf
    for k in range(n):
        v = rng.uniform(0.0, 0.2) if k % 4 == 0 else rng.uniform(0.0, 40.0)
        v_l = 14.0 if lead == "constant" else rng.uniform(0.0, 30.0)
        p = np.array([-B_LEAD, mu]) if env.lead_model else np.array([v_l])
        a_l = 0.0 if lead == "constant" else rng.choice([*LEAD_ACCEL_RANGE, rng.uniform(*LEAD_ACCEL_RANGE)])

        def state(z):
            return np.array([0.0, v, z, v_l]) if env.lead_model else np.array([0.0, v, z])

        z = rng.uniform(0.0, 0.5) - sm.barrier_values(state(0.0), p).min()  # every barrier is z − g(v, v_L)
        x0 = state(z)
        c = sm.constraints(x0, p)
        lo, hi = float(env.action_space.low[0]), float(env.action_space.high[0])
        for a_row, b_row in zip(c.A[:, 0], c.b, strict=True):
            lo, hi = (max(lo, b_row / a_row), hi) if a_row < 0 else (lo, min(hi, b_row / a_row))
        assert lo <= hi, (lead, x0)  # the rows are feasible near the boundary (full braking meets them)
        for u in (lo, hi, rng.uniform(lo, hi)):
            assert np.all(c.A[:, 0] * u <= c.b + 1e-9)
            force = u * env.action_scale
            s1 = plant_step((0.0, v, z, v_l), dt, force, a_l, P)
            x1 = state(0.0)
            x1[:3] = s1[0], max(s1[1], 0.0), s1[2]
            if env.lead_model:
                x1[3] = max(s1[3], 0.0)
            # defended barriers: the discrete-time property; reported ones (braking ⊇ stopping): h ≥ 0
            worst_sample = min(
                worst_sample,
                float((sm.barrier_values(x1, p) - (1 - alpha * dt) * sm.barrier_values(x0, p)).min()),
                float(true.barrier_values(x1, p).min()),
            )
            y, h0 = np.array([0.0, v, z, v_l]), sm.barrier_values(x0, p)
            for j in range(1, SUB + 1):
                y = rk4(lambda t, s, force=force: plant_rhs(s, force, a_l, P), y, dt / SUB)
                y[1], y[3] = max(y[1], 0.0), max(y[3], 0.0)
                xj = y if env.lead_model else y[:3]
                gap = sm.barrier_values(xj, p) - (1 - alpha * j * dt / SUB) * h0
                worst_sub = min(worst_sub, float(gap.min()), float(true.barrier_values(xj, p).min()))
            checked += 1
    return checked, worst_sample, worst_sub


@pytest.mark.parametrize("lead", ["constant", "random"])
def test_rows_hold_then_h_holds_over_the_whole_period(lead):
    """Rows hold at the sample ⇒ ``h(t) ≥ (1 − α t) h_k ≥ 0`` over the held period (at the next sample
    and at 10 sub-steps), near the boundary, for the ends of the admissible interval and a random
    admissible input: the sampled-data margin covers every input in the box (tolerance 1e-9 m)."""
    checked, worst_sample, worst_sub = _near_boundary_periods(
        lead, 120, 100000 if lead == "constant" else 100001
    )
    assert checked == 360
    assert worst_sample >= -1e-9 and worst_sub >= -1e-9, (worst_sample, worst_sub)


@pytest.mark.parametrize("lead", ["constant", "random"])
def test_without_the_margin_the_same_check_fails(lead):
    """``sampled_data=False`` (``μ = 0``, the continuous-time condition at the sample): the same periods
    end below ``(1 − αΔ) h_k`` (about −1 mm measured): the check above can fail, and the margin is needed."""
    _, worst_sample, _ = _near_boundary_periods(lead, 120, 100000 if lead == "constant" else 100001, False)
    assert worst_sample < -1e-4, worst_sample
