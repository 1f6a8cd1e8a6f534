"""The fast single step equals the generic one bit for bit: the ACC plant on Python floats against
``rk4(plant_rhs)`` on arrays, :class:`ActionCheck` against ``check_action``, whole ACC episodes (bare
and shielded, the options the golden traces do not cover) against the array path they replaced, and
the shield's skipped identity hook against the hook path. Also a smoke test of ``step_times``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.acc import ACCEnv, ACCParams, ACCSwitchingEnv, plant_rhs
from safe_envs.acc.plant import lead_acceleration, plant_step
from safe_envs.core import check_action, clip_action, rk4
from safe_envs.core.validation import ActionCheck
from safe_envs.tools.step_bench import step_times
from shields import CBFShield

SEED = 100000


@pytest.mark.parametrize("lead_max", [None, 2.94])
def test_plant_step_on_floats_equals_rk4_of_plant_rhs(lead_max):
    rng = np.random.default_rng(SEED)
    road, ms, fs, dt = ACCParams(), 1.2, 0.9, 0.02
    for _ in range(300):
        s = (rng.uniform(0, 500), rng.uniform(-0.5, 40), rng.uniform(-5, 150), rng.uniform(-0.5, 30))
        s = tuple(0.0 if abs(c) < 0.3 else float(c) for c in s)  # standing cars: the clamped branches
        force, a_lead = float(rng.uniform(-6000, 6000)), float(rng.choice([0.0, rng.uniform(-4, 2)]))
        ref = rk4(lambda t, y: plant_rhs(y, force, a_lead, road, lead_max, ms, fs), np.array(s), dt)
        fast = plant_step(s, dt, force, a_lead, road, lead_max, ms, fs)
        staged = plant_step(
            s, dt, force, a_lead, ACCParams(mass=1.0), None, ms, fs, lambda y: (road, lead_max)
        )
        assert fast == staged == tuple(ref.tolist())
        assert all(type(c) is float for c in fast)
        assert (
            lead_acceleration(s[3], a_lead, lead_max)
            == lead_acceleration(np.array([s[3]]), a_lead, lead_max)[0]
        )


def _actions(space, rng):
    lo, hi = space.low.astype(float), space.high.astype(float)
    yield from (lo, hi, (lo + hi) / 2, lo - 1e-7 * (hi - lo), hi + 1e-7 * (hi - lo))  # ties, within tol
    yield from (hi + 1e-3 * (hi - lo), lo - 1.0, np.full(space.shape, np.nan), np.full(space.shape, np.inf))
    yield np.zeros(space.shape[0] + 1)
    yield [0.0] * space.shape[0]
    yield np.zeros(space.shape, dtype=np.int64)
    yield np.zeros(space.shape, dtype=bool)
    for _ in range(50):
        yield rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo))


@pytest.mark.parametrize(
    "space",
    [
        gym.spaces.Box(-1.0, 1.0, (1,), np.float32),
        gym.spaces.Box(-4855.95, 4855.95, (1,), np.float32),
        gym.spaces.Box(np.array([-1.0, 0.0, -2.5]), np.array([1.0, 3.0, 2.5]), dtype=np.float64),
    ],
)
def test_action_check_equals_check_action(space):
    check, rng = ActionCheck(space), np.random.default_rng(SEED)
    for raw in _actions(space, rng):
        for action in (raw, np.asarray(raw, dtype=np.float32)) if isinstance(raw, np.ndarray) else (raw,):
            try:
                expected = check_action(space, action)
            except (TypeError, ValueError) as exc:
                with pytest.raises(type(exc)) as got:
                    check(action)
                assert str(got.value) == str(exc)
                continue
            got = check(action)
            assert got.dtype == expected.dtype and got.shape == expected.shape
            np.testing.assert_array_equal(got, expected, strict=True)
            assert np.array_equal(np.signbit(got), np.signbit(expected))


class _GenericACC(ACCEnv):
    """ACCEnv with the array path of the previous release: rk4 over plant_rhs on 4-vectors, check_action,
    np.clip on the observation, NumPy scalars in the reward and the observation."""

    def _check_action(self, action):
        return clip_action(self.action_space, action, strict=self.strict_actions)

    def _apply_action(self, action):
        force = self._applied_force(float(action[0]) * self.action_scale)
        lead = self.state.lead  # every event searched (the env itself keeps a pointer to the current one)
        on = (lead.start[0] <= self._t) & (self._t < lead.end[0]) if lead is not None else None
        a_lead = 0.0 if lead is None else float(lead.accel[0][on].sum())

        def rhs(t, y):
            road, lead_max = self._road_at(float(y[0])), self._lead_accel_max(y)
            return plant_rhs(y, force, a_lead, road, lead_max, self.mass_scale, self.friction_scale)

        s = rk4(rhs, np.concatenate([self._x, [self._v_lead]]), self.dt)
        s[1] = max(s[1], 0.0)
        s[3] = max(s[3], 0.0)
        self._x, self._v_lead = s[:3], float(s[3])
        self._a_lead = float(lead_acceleration(self._v_lead, a_lead, self._lead_accel_max(s)))

    def _observe(self, estimate):
        obs = np.asarray(self._observation(estimate), dtype=np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _observation(self, estimate):
        return np.array([estimate[1], estimate[2], self._v_lead], dtype=np.float32)


class _HookShield(CBFShield):
    """A shield whose (identity) hook is overridden: the core takes the hook path with copied rows."""

    def adjust_constraints(self, A, b, x, p):
        return A, b


CASES = {
    "noise_jerk": {"lead_profile": "random", "state_noise_std": 0.1, "lead_jerk_bound": 2.0},
    "newton_random": {"lead_profile": "random", "normalize_action": False, "randomize_start": True},
    "constant_no_margin": {"sampled_data": False, "friction_scale": 1.3, "randomize_start": True},
}


def _rollout(env, steps, seed):
    rng = np.random.default_rng(seed)
    out = []
    obs, info = env.reset(seed=seed)
    high = env.action_space.high
    for k in range(steps):
        action = (
            info["nominal_action"] if k % 3 == 0 else (rng.uniform(-1.2, 1.2, 1) * high).astype(np.float32)
        )
        if not isinstance(env, CBFShield):
            action = np.clip(action, -high, high)
        obs, reward, terminated, truncated, info = env.step(action)
        out.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            obs, info = env.reset()
    return out


def _same(a, b):
    for (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob, strict=True)
        assert (ra, ta, ua) == (rb, tb, ub) and type(ra) is type(rb)
        assert ia.keys() == ib.keys()
        for key, va in ia.items():
            if key == "shield_solve_time_s":
                continue
            vb = ib[key]
            assert type(va) is type(vb), key
            if isinstance(va, np.ndarray):
                np.testing.assert_array_equal(va, vb, strict=True, err_msg=key)
            else:
                assert va == vb, key


@pytest.mark.parametrize("shield", [False, True])
@pytest.mark.parametrize("case", sorted(CASES))
def test_fast_acc_episodes_equal_the_array_path(case, shield):
    kwargs = {**CASES[case], "duration_s": 4.0}
    fast: gym.Env = ACCEnv(**kwargs)
    generic: gym.Env = _GenericACC(**kwargs)
    if shield:
        fast, generic = CBFShield(fast, record_time=False), _HookShield(generic, record_time=False)
        assert fast.core.adjust_rows is None and generic.core.adjust_rows is not None
    _same(_rollout(fast, 300, SEED + 1), _rollout(generic, 300, SEED + 1))


def test_switching_road_asks_its_hooks_at_every_stage():
    """A subclass that overrides the road hooks (the switching road) gets the staged RK4 with them."""
    kwargs = {"lead_profile": "random", "duration_s": 3.0, "ice_segments": ((5.0, 40.0),)}
    assert not ACCSwitchingEnv.uniform_road and ACCEnv.uniform_road

    class GenericSwitching(ACCSwitchingEnv):
        _apply_action = _GenericACC._apply_action
        _check_action = _GenericACC._check_action

    _same(
        _rollout(CBFShield(ACCSwitchingEnv(**kwargs), record_time=False), 150, SEED + 2),
        _rollout(_HookShield(GenericSwitching(**kwargs), record_time=False), 150, SEED + 2),
    )


def test_step_times_reports_every_env_bare_and_shielded():
    rows = step_times(["safe_envs/ACC-v2"], steps=5, repeats=2, seed=SEED)
    assert [(r["env_id"], r["shielded"]) for r in rows] == [
        ("Pendulum-v1", False),
        ("safe_envs/ACC-v2", False),
        ("safe_envs/ACC-v2", True),
    ]
    assert rows[0]["ratio"] == 1.0 and all(
        r["us_per_step"] > 0 and r["us_min"] <= r["us_per_step"] for r in rows
    )
    with pytest.raises(ValueError, match="steps and repeats"):
        step_times(["safe_envs/ACC-v2"], steps=0)
