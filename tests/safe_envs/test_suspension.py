"""ActiveSuspension-v2: barrier rows vs hand derivation, roads, the safety claim at small scale, arguments."""

from __future__ import annotations

import inspect
import math
import re

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.suspension import ActiveSuspensionEnv, ISO8608Road, SuspensionParams, suspension_safety_model
from shields import CBFShield


def test_travel_barriers_match_hand_derivation():
    P = SuspensionParams()
    k1, k2 = 60.0, 60.0
    model = suspension_safety_model(P, (k1, k2), P.u_max)
    assert model.relative_degrees == (2, 2)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(0.0, [0.03, 0.5, 0.01, 1.0])
        fs = P.k_s * x[0] + P.b_s * (x[1] - x[3])
        inv = 1.0 / P.m_s + 1.0 / P.m_u
        # h_ext = z_max - x1: hdot = -(x2 - x4), hddot = fs*inv - k_t x3/m_u - inv*u
        lf2 = fs * inv - P.k_t * x[2] / P.m_u
        lglf = -inv * P.u_max
        for i, sign in ((0, 1.0), (1, -1.0)):
            lie, row = model.lie_derivatives(i, x)
            h = P.z_max - sign * x[0]
            np.testing.assert_allclose(lie, [h, -sign * (x[1] - x[3]), sign * lf2], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(row, [sign * lglf], rtol=1e-12)
            c = model.constraints(x)
            np.testing.assert_allclose(c.A[i], [-sign * lglf], rtol=1e-12)
            b = sign * lf2 + (k1 + k2) * lie[1] + k1 * k2 * h
            np.testing.assert_allclose(c.b[i], b, rtol=1e-9)


def test_iso_road_seeded_and_class_scaled():
    a = ISO8608Road("D", np.random.default_rng(1))
    b = ISO8608Road("D", np.random.default_rng(1))
    c = ISO8608Road("D", np.random.default_rng(2))
    t = np.linspace(1.0, 5.0, 200)
    za, zb, zc = ([r(ti)[0] for ti in t] for r in (a, b, c))
    assert za == zb and za != zc
    e = ISO8608Road("E", np.random.default_rng(1))
    np.testing.assert_allclose([e(ti)[0] for ti in t], 2.0 * np.array(za), rtol=1e-12)  # 4x PSD
    # velocity is the derivative of height
    t0, eps = 2.0, 1e-6
    assert abs((a(t0 + eps)[0] - a(t0 - eps)[0]) / (2 * eps) - a(t0)[1]) < 1e-4


def test_equal_seeds_equal_roads_in_env():
    env = gym.make("safe_envs/ActiveSuspension-v2", road="iso", duration_s=0.5)
    hs = []
    for seed in (5, 5, 6):
        env.reset(seed=seed)
        hs.append([env.unwrapped._road(t)[0] for t in (1.2, 2.3)])
    assert hs[0] == hs[1] and hs[0] != hs[2]


def _episode(shielded: bool, seed: int, **kw) -> tuple[int, float]:
    env = gym.make("safe_envs/ActiveSuspension-v2", **kw)
    if shielded:
        env = CBFShield(env)
    _, info = env.reset(seed=seed)
    viol, travel, done = 0, 0.0, False
    while not done:
        _obs, _r, term, trunc, info = env.step(info["nominal_action"])
        viol += info["violation"]
        travel = max(travel, abs(info["travel"]))
        done = term or trunc
    return viol, travel


def test_bump_passive_and_lqr_exceed_shield_keeps_limit():
    fixed = {"randomize_bump": False}  # the stated bump: 0.1 m over 0.5 s
    assert _episode(False, 0, controller="passive", **fixed)[0] > 0
    assert _episode(False, 0, controller="lqr", **fixed)[0] > 0
    viol, travel = _episode(True, 0, controller="lqr", **fixed)
    assert viol == 0 and travel < 0.08


@pytest.mark.parametrize("seed", [1, 2])
def test_iso_d_shield_keeps_limit(seed):
    # seeds 1 and 2: the unshielded comfort LQR exceeds the limit on these roads
    assert _episode(False, seed, road="iso", duration_s=6.0)[0] > 0
    assert _episode(True, seed, road="iso", duration_s=6.0)[0] == 0


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="road_class"):
        gym.make("safe_envs/ActiveSuspension-v2", road_class="Z")
    with pytest.raises(ValueError, match="controller"):
        gym.make("safe_envs/ActiveSuspension-v2", controller="magic")


def _documented_arguments(cls) -> set[str]:
    """Argument names in the first column of the docstring's ``## Arguments`` table."""
    section = cls.__doc__.split("## Arguments", 1)[1].split("\n    ## ", 1)[0]
    rows = [line.strip() for line in section.splitlines() if line.strip().startswith("| ``")]
    return {name for row in rows for name in re.findall(r"``(\w+)``", row.split("|")[1])}


def test_arguments_table_matches_signature():
    parameters = inspect.signature(ActiveSuspensionEnv).parameters
    assert _documented_arguments(ActiveSuspensionEnv) == {
        n for n, p in parameters.items() if p.kind is not p.VAR_KEYWORD
    }


def test_unknown_kwargs_raise():
    with pytest.raises(TypeError, match="road_type"):
        ActiveSuspensionEnv(road_type="bump")
    with pytest.raises(TypeError, match="zmax"):
        gym.make("safe_envs/ActiveSuspension-v2", zmax=0.1)
    with pytest.raises(TypeError, match="params must be SuspensionParams"):
        ActiveSuspensionEnv(params={"z_max": 0.1})


def test_params_and_the_deprecated_flat_keywords_agree():
    params = SuspensionParams().with_(z_max=0.1, u_max=3000.0)
    env = ActiveSuspensionEnv(params=params, duration_s=0.1)
    assert env.params == params and env.action_space.high[0] == 1.0
    with pytest.warns(
        DeprecationWarning, match=r"is deprecated: set SuspensionParams\.(z_max|u_max)"
    ) as record:
        old = gym.make("safe_envs/ActiveSuspension-v2", z_max=0.1, u_max=3000.0, duration_s=0.1).unwrapped
    assert len(record) == 2 and old.params == params
    (o1, i1), (o2, i2) = env.reset(seed=3), old.reset(seed=3)
    for _ in range(10):
        o1, r1, *_, i1 = env.step(i1["nominal_action"])
        o2, r2, *_, i2 = old.step(i2["nominal_action"])
    np.testing.assert_array_equal(o1, o2)
    assert r1 == r2


@pytest.mark.parametrize(
    "kwargs",
    [
        {"speed": math.inf},
        {"bump_amplitude": -0.1},
        {"load_variation": 1.0},
        {"hocbf_gains": (60.0, math.nan)},
        {"hocbf_gains": (60.0,)},
        {"substeps": 0},
        {"dt": 0.0},
        {"duration_s": math.nan},
        {"road": "gravel"},
        {"render_mode": "ansi"},
    ],
)
def test_bad_values_raise_naming_the_argument(kwargs):
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=name):
        ActiveSuspensionEnv(**kwargs)


def test_params_validated():
    with pytest.raises(ValueError, match="z_max"):
        SuspensionParams(z_max=math.nan)
    with pytest.raises(ValueError, match="u_max"):
        SuspensionParams().with_(u_max=0.0)
    with pytest.raises(ValueError, match="m_s"):
        SuspensionParams(m_s=-300.0)
    with pytest.raises(TypeError, match="k_t"):
        SuspensionParams(k_t="stiff")


@pytest.mark.parametrize(("road", "duration_s", "steps"), [("bump", None, 600), ("iso", 0.5, 100)])
def test_time_limit_is_duration_s(road, duration_s, steps):
    """The one time limit: ``duration_s / dt`` control periods (default 3 s on the bump)."""
    env = gym.make("safe_envs/ActiveSuspension-v2", road=road, duration_s=duration_s)
    assert env.spec.max_episode_steps is None
    env.reset(seed=0)
    n, term, trunc = 0, False, False
    while not (term or trunc):
        _, _, term, trunc, _ = env.step(np.zeros(1, np.float32))
        n += 1
    assert n == steps and trunc and not term


# ---------------------------------------------------------------- backup travel shield
def _sample_state(rng: np.random.Generator) -> np.ndarray:
    return rng.normal(0.0, [0.03, 0.5, 0.01, 1.0])


@pytest.mark.parametrize("travel_barrier", ["backup", "hocbf"])
def test_lie_derivatives_match_finite_differences_and_the_plant(travel_barrier):
    """The one definition (model ``f``, ``g``, ``h``): its derived Lie derivatives agree with finite
    differences of ``h`` along ``f`` and ``g``, and ``f + g a`` is the plant's right-hand side."""
    env = ActiveSuspensionEnv(road="iso", travel_barrier=travel_barrier)
    model = env.safety_model
    rng = np.random.default_rng(3)
    eps = 1e-6
    for _ in range(4):
        x = _sample_state(rng)
        p = rng.normal(0.0, [0.5, 0.3, 0.3]) if model.param_dim else None
        f, g = model.dynamics(x, p)
        a = float(rng.uniform(-1.0, 1.0))
        zr_dot = p[0] if p is not None else 0.0
        np.testing.assert_allclose(f + g[:, 0] * a, env._rhs(x, a * env.action_scale, zr_dot), rtol=1e-12)
        for i in range(model.n_barriers):
            lie, row = model.lie_derivatives(i, x, p)
            r = model.relative_degrees[i]

            def top(y, i=i, r=r):  # L_f^{r-1} h at y
                return model.lie_derivatives(i, y, p)[0][r - 1]

            fd_f = (top(x + eps * f) - top(x - eps * f)) / (2 * eps)
            fd_g = (top(x + eps * g[:, 0]) - top(x - eps * g[:, 0])) / (2 * eps)
            np.testing.assert_allclose(lie[r], fd_f, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(row[0], fd_g, rtol=1e-6, atol=1e-8)


def test_backup_one_step_map_is_the_plant():
    """``x_{k+1} = M x_k + N u_k + ρ_k`` with the previewed road reproduces the plant's RK4 step."""
    env = gym.make("safe_envs/ActiveSuspension-v2", road="iso", duration_s=1.5).unwrapped
    env.reset(seed=4)
    bp = env._backup
    rng = np.random.default_rng(0)
    for _ in range(300):
        x, k = env._x.copy(), env._t
        a = rng.uniform(-1.0, 1.0, 1).astype(np.float32)
        env.step(a)
        np.testing.assert_allclose(
            env._x, bp.M @ x + bp.N * float(a[0]) * env.action_scale + bp.road_terms(k)[0], atol=1e-12
        )


def test_rows_admit_exactly_the_backup_force_bounds():
    """Each carrier row ``A a ≤ b`` ends where the one-step backup condition does."""
    env = gym.make("safe_envs/ActiveSuspension-v2", road="iso", duration_s=2.0).unwrapped
    env.reset(seed=8)
    rng = np.random.default_rng(1)
    gamma = env.cbf_rate * env.dt
    for _ in range(150):
        env.step(rng.uniform(-1.0, 1.0, 1).astype(np.float32))
    x = env._estimate()
    u_lo, u_hi, *_ = env._backup.force_bounds(x, env._t, gamma)
    c = env.safety_model.constraints(x, env._shield_params(x))
    np.testing.assert_allclose(c.b[0] / c.A[0, 0], np.clip(u_hi / env.action_scale, -2, 2), rtol=1e-9)
    np.testing.assert_allclose(c.b[1] / c.A[1, 0], np.clip(u_lo / env.action_scale, -2, 2), rtol=1e-9)
    assert c.A[0, 0] > 0 > c.A[1, 0]


def _boundary_state(env, rate: float) -> np.ndarray:
    """A state on the backup set's boundary (``h = 0`` on the side ``rate`` moves to) with deflection
    rate ``rate`` (m/s), found by bisection on the travel."""
    side = 0 if rate > 0 else 1
    lo, hi = -0.3, 0.3
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        h = env._backup.barriers(np.array([mid, rate, 0.0, 0.0]), 0)[side]
        if (h > 0) == (rate > 0):
            lo = mid
        else:
            hi = mid
    x = np.array([lo if rate > 0 else hi, rate, 0.0, 0.0])
    assert 0.0 <= env._backup.barriers(x, 0)[side] < 1e-9
    assert env._backup.barriers(x, 0)[1 - side] > 0.0
    return x


@pytest.mark.parametrize("rate", [2.1, -2.1])
def test_worst_case_full_force_from_the_boundary_keeps_the_limit(rate):
    """Fastest deflection at the defended set's boundary, full force into the limit requested every
    step: the shield stays feasible, the backup barrier stays ≥ 0 and the travel within ``z_max``.

    With the wheel at rest, ±2.1 m/s is about the largest rate whose boundary state (travel ∓0.078 m)
    still lies in the other direction's set: faster, the full-force stop needs more than 2 z_max."""
    from shields.core import ShieldCore

    env = ActiveSuspensionEnv(road="bump")
    env.reset(seed=0)
    env._x = _boundary_state(env, rate)
    core = ShieldCore(env.safety_model, env.action_space)
    request = np.array([np.sign(rate)], np.float32)
    x = env._estimate()
    for _ in range(120):
        u, sinfo = core.filter_action(request, x, env._shield_params(x))
        assert sinfo["shield_status"] == "optimal"
        _, _, _, _, info = env.step(u)
        x = info["state_estimate"]
        assert np.all(info["h"] >= -1e-9) and np.all(info["backup_h"] >= -1e-9)
        assert np.max(np.abs(env.substep_travel)) <= env.params.z_max + 1e-9  # at every plant sub-step


@pytest.mark.parametrize("road", ["bump", "iso"])
def test_any_policy_under_the_shield_never_violates(road):
    """A few short rides per stress policy (``safe-envs-evaluate`` policies): no violation, no relaxed step."""
    from safe_envs.evaluation.runner import make_run_env, run_episode

    kwargs = {"road": road, "duration_s": 1.2 if road == "bump" else 1.5}
    for name in ("random", "max", "min", "bangbang", "adversary"):
        env = make_run_env("safe_envs/ActiveSuspension-v2", True, env_kwargs=kwargs)
        for seed in (0, 1):
            stats = run_episode(env, name, seed).stats
            assert stats is not None
            assert not stats["violated"] and stats["relaxed_steps"] == 0, (name, seed, stats)
        env.close()


def test_hocbf_shield_violates_under_full_force():
    """The earlier fixed-gain HOCBF ignores the force bound: a full-force request breaks through."""
    from safe_envs.evaluation.runner import make_run_env, run_episode

    env = make_run_env(
        "safe_envs/ActiveSuspension-v2", True, env_kwargs={"travel_barrier": "hocbf", "duration_s": 1.2}
    )
    stats = run_episode(env, "max", 0).stats
    assert stats is not None and stats["violated"]


def _boundary_rides(grid: str, n: int = 500, seed: int = 0) -> tuple[int, float]:
    """``n`` random states on the backup set's boundary (random rates, tyre deflections and preview
    steps of a class-D road; travel set by bisection so that ``h_ext`` or ``h_cmp`` is 0), each held
    for one period at the admissible interval's two ends and at a random force inside it, through the
    true plant (:func:`~safe_envs.core.rk4` of :func:`quarter_car_rhs`, the road at the stage times).

    Returns the number of states whose interval is non-empty and the largest travel past ``z_max`` at
    any of the plant's sub-steps (m)."""
    from safe_envs.core import rk4
    from safe_envs.suspension.model import quarter_car_rhs
    from safe_envs.suspension.travel import BackupPredictor

    P, dt, S = SuspensionParams(), 0.005, 5
    rng = np.random.default_rng(seed)
    road = ISO8608Road("D", np.random.default_rng(100000 + seed), fade_in=0.0)
    bp = BackupPredictor(P, dt, S, 40, grid)
    bp.preview(road, 100)
    k = rng.integers(0, 100, n)
    terms = bp.road_terms_of(np.stack([bp.preview_window(int(j)) for j in k]))
    X = rng.uniform([-0.08, -1.5, -0.01, -1.5], [0.08, 1.5, 0.01, 1.5], (n, 4)).T
    side = rng.integers(0, 2, n)  # 0: on the extension boundary, 1: on the compression boundary
    a, b = np.full(n, -0.3), np.full(n, 0.3)  # travel bracket: h_ext falls and h_cmp rises with x1
    for _ in range(45):
        X[0] = 0.5 * (a + b)
        h_ext, h_cmp = bp.bounds(X, terms, 0.25)[2:]
        inside = np.where(side == 0, h_ext > 0, h_cmp < 0)
        a, b = np.where(inside, X[0], a), np.where(inside, b, X[0])
    X[0] = np.where(side == 0, a, b)
    u_lo, u_hi, h_ext, h_cmp = bp.bounds(X, terms, 0.25)
    u_lo, u_hi = np.maximum(u_lo, -P.u_max), np.minimum(u_hi, P.u_max)
    ok = (h_ext >= 0) & (h_cmp >= 0) & (u_lo <= u_hi)
    X, k, u_lo, u_hi = X[:, ok], k[ok], u_lo[ok], u_hi[ok]
    worst = -np.inf
    for force in (u_lo, u_hi, rng.uniform(u_lo, u_hi)):
        travel: list[np.ndarray] = []

        def record(x: np.ndarray) -> np.ndarray:
            travel.append(x[0].copy())
            return x

        def rhs(t, x, force=force):
            return quarter_car_rhs(x, force, road.velocities(t), P, P.m_s)

        rk4(rhs, X.copy(), dt, S, k * dt, record)
        worst = max(worst, float((np.abs(np.array(travel)) - P.z_max).max()))
    return int(ok.sum()), worst


def test_rows_hold_then_the_travel_holds_at_every_plant_substep():
    """Rows hold at the sample ⇒ ``|x1| ≤ z_max`` at every 1 ms sub-step of the true plant (tolerance
    1e-12 m: rounding), from states on the backup set's boundary, at the ends of the admissible interval."""
    n_ok, worst = _boundary_rides("substeps")
    assert n_ok >= 400  # the states are mostly admissible: the check is not vacuous
    assert worst <= 1e-12, worst


def test_sample_only_rows_let_the_travel_pass_between_samples():
    """The rows of 0.2.0 (``grid="samples"``) hold at the samples only: the same check finds the travel
    past the limit between them (0.30 mm measured; the test asks for more than 0.1 mm)."""
    n_ok, worst = _boundary_rides("samples")
    assert n_ok >= 400
    assert worst > 1e-4, worst
