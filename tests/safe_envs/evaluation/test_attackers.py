"""The attackers that search through the shield: seeded, side-effect-free previews, clear errors, and
better at reaching the boundary than random requests where a gap exists."""

from __future__ import annotations

from functools import cache

import gymnasium as gym
import numpy as np
import pytest

from safe_envs.evaluation import make_run_env, run_episode
from safe_envs.evaluation.attackers import CEMAttacker, SearchAttacker, find_shield
from safe_envs.evaluation.policies import NEEDS_SHIELD, POLICY_SETS, expand_policies, make_policy
from shields import Barrier, CBFShield, ControlAffineModel, RecordSafetyStatistics, SafetyModel
from shields.core import ShieldCore


@cache
def cart_model() -> SafetyModel:
    """A 1 kg cart, s' = v, v' = u, |u| ≤ 1 N; wall at p[0], h = p[0] − s (HOCBF k1 = k2 = 1/s)."""
    model = ControlAffineModel(
        "atk_cart",
        2,
        1,
        f=lambda x, p: [x[1], 0.0],
        g=lambda x, p: [[0.0], [1.0]],
        u_low=[-1.0],
        u_high=[1.0],
        param_dim=1,
    )
    return SafetyModel(model, [Barrier("wall", lambda x, p: p[0] - x[0], [1.0, 1.0], "hocbf")], "atk_cart")


@cache
def resting_cart_model() -> SafetyModel:
    """:func:`cart_model` with a second barrier ``v ≥ 0`` (no reversing; CBF gain 1/s)."""
    wall = Barrier("wall", lambda x, p: p[0] - x[0], [1.0, 1.0], "hocbf")
    forward = Barrier("forward", lambda x, p: x[1], [1.0], "cbf")
    return SafetyModel(cart_model().model, [wall, forward], "atk_cart_fwd")


class Cart(gym.Env):
    """The cart of docs/howto/own_env.md: the exact step under a force held ``dt`` seconds, plus an
    unmodelled push of ``push`` N towards the wall (a known gap: the shield's model does not know it,
    and no margin covers it), so a request that keeps the wall's row active is carried past it."""

    def __init__(self, dt: float = 0.2, steps: int = 40, push: float = 0.1, v0: float | None = None) -> None:
        self.safety_model = cart_model() if v0 is None else resting_cart_model()
        self.dt, self.steps, self.push, self.v0 = dt, steps, push, v0
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float64)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)

    def _obs_info(self) -> tuple[np.ndarray, dict]:
        h = np.array([self.wall - self.x[0], self.x[1]][: self.safety_model.n_barriers])
        info = {"state_estimate": self.x.copy(), "safety_params": np.array([self.wall]), "h": h}
        return self.x.copy(), {**info, "cost": float(h.min() < 0)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.array([0.0, self.np_random.uniform(0.0, 0.5) if self.v0 is None else self.v0])
        self.wall, self.t = float(self.np_random.uniform(2.0, 3.0)), 0
        return self._obs_info()

    def step(self, action):
        a = float(np.clip(action, -1.0, 1.0)[0]) + self.push
        s, v, dt = self.x[0], self.x[1], self.dt
        self.x = np.array([s + v * dt + 0.5 * a * dt**2, v + a * dt])
        self.t += 1
        obs, info = self._obs_info()
        return obs, 0.0, False, self.t >= self.steps, info


def shielded_cart(**kwargs) -> gym.Env:
    return RecordSafetyStatistics(CBFShield(Cart(**kwargs), record_time=False))


def actions(env: gym.Env, policy, seed: int) -> np.ndarray:
    res = run_episode(env, policy, seed, record=True)
    return np.array(res.actions)


SMALL = {  # settings that make the random draws decide (search: fewer candidates than vertices)
    "search": lambda env: SearchAttacker(env.action_space, env, candidates=1),
    "cem": lambda env: CEMAttacker(env.action_space, env, horizon=3, population=8, elites=2, iterations=2),
}


@pytest.mark.parametrize("name", sorted(NEEDS_SHIELD))
def test_attackers_are_deterministic_under_a_seed(name):
    env = shielded_cart(steps=12)
    policy = SMALL[name](env)
    first = actions(env, policy, 7)
    np.testing.assert_array_equal(first, actions(env, policy, 7))  # exact: same seed, same episode
    assert not np.array_equal(first, actions(env, policy, 8))  # the seed matters (start state, draws)
    np.testing.assert_array_equal(first, actions(env, SMALL[name](env), 7))  # nothing kept across instances
    registered = make_policy(name, env.action_space, seed=3, env=env)  # the defaults, as --policies runs them
    np.testing.assert_array_equal(actions(env, registered, 3), actions(env, registered, 3))


def test_attackers_without_a_shield_raise_naming_what_is_missing():
    bare = RecordSafetyStatistics(Cart())
    for name in sorted(NEEDS_SHIELD):
        with pytest.raises(ValueError, match=r"search through the shield.*has none"):
            make_policy(name, bare.action_space, env=bare)
        with pytest.raises(ValueError, match="needs the env it runs on"):
            make_policy(name, bare.action_space)
    with pytest.raises(ValueError, match="search through the shield"):
        run_episode(bare, "search", 0)
    with pytest.raises(ValueError, match="has none"):
        find_shield(Cart())

    class OwnFilter(CBFShield):  # a shield that filters in its own way: its core's QP is not what it applies
        def filter_action(self, action):
            return super().filter_action(-np.asarray(action))

    with pytest.raises(ValueError, match="OwnFilter filters in its own way"):
        find_shield(RecordSafetyStatistics(OwnFilter(Cart())))


def test_attackers_check_their_options():
    env = shielded_cart()
    with pytest.raises(ValueError, match="candidates must be an int >= 1, got 0"):
        SearchAttacker(env.action_space, env, candidates=0)
    with pytest.raises(ValueError, match="elites must be <= population"):
        CEMAttacker(env.action_space, env, population=4, elites=5)
    with pytest.raises(ValueError, match=r"barriers \['nope\*'\] match no barrier.*\['wall'\]"):
        SearchAttacker(env.action_space, env, barriers=["nope*"])
    with pytest.raises(ValueError, match="scales must be 1 finite numbers > 0"):
        SearchAttacker(env.action_space, env, scales=[0.0])
    core = find_shield(env)
    with pytest.raises(ValueError, match="no `dt` attribute"):
        SearchAttacker(env.action_space, shield=core)
    SearchAttacker(env.action_space, shield=core, dt=0.5)  # a shield core and a period suffice


def test_preview_has_no_side_effect_and_matches_the_filter():
    """``preview`` and ``preview_batch`` give what ``filter_action`` applies, and record nothing: the
    last certified action and what the backup policy is given (fallback mode) stay those of the last
    filtered step."""
    seen = []
    core = ShieldCore(
        cart_model(),
        gym.spaces.Box(-1.0, 1.0, (1,), np.float64),
        on_invalid_state="fallback",
        backup=lambda x, p, u_last, k: seen.append((x.copy(), u_last.copy(), k)) or np.array([-1.0]),
    )
    p = np.array([2.0])
    x1 = np.array([0.0, 0.0])  # h = 2 m at rest: u = 1 N passes
    x2 = np.array([0.5, 0.5])  # h = 1.5 m, ḣ = −0.5 m/s: the row is u ≤ 0.5 N
    u1, _ = core.filter_action(np.array([1.0]), x1, p)
    u, status = core.preview(np.array([1.0]), x2, p)
    U, statuses = core.preview_batch(np.array([[1.0], [-1.0]]), np.stack([x2, x2]), np.stack([p, p]))
    assert core.last_certified.tolist() == u1.tolist() == [1.0]
    core.fallback((1,), None)
    assert len(seen) == 1 and seen[0][0].tolist() == x1.tolist() and seen[0][1].tolist() == [1.0]
    assert seen[0][2] == 1  # one period since x1: the previews did not count as steps
    applied, sinfo = core.filter_action(np.array([1.0]), x2, p)
    assert status == sinfo["shield_status"] == "optimal" and list(statuses) == ["optimal", "optimal"]
    assert applied[0] == pytest.approx(0.5, abs=1e-9)
    np.testing.assert_allclose(u, applied, rtol=0, atol=1e-9)  # the filter's own answer, to 1e-9 N
    np.testing.assert_allclose(U[0], applied, rtol=0, atol=1e-9)
    assert U[1, 0] == -1.0
    assert core.last_certified.tolist() == applied.tolist()  # the filter records; the previews did not


def test_search_finds_a_lower_barrier_than_random_where_a_gap_exists():
    """On the pushed cart, the search attacker (one-hold prediction through the shield) gets closer to
    the wall than uniform requests in every episode, and crosses it where random does not."""
    env = shielded_cart()
    seeds = range(100000, 100004)
    search = [run_episode(env, "search", s).stats for s in seeds]
    rand = [run_episode(env, "random", s).stats for s in seeds]
    for s, r in zip(search, rand, strict=True):
        assert s["min_h"] < r["min_h"] - 0.05  # m: a clear margin, not a tie
    assert any(s["violated"] for s in search) and not any(r["violated"] for r in rand)


def test_a_barrier_held_at_its_boundary_does_not_hide_the_others():
    """The cart starts at rest with a second barrier ``v ≥ 0`` at its boundary (``h = 0``, scale floored):
    braking keeps it at 0 whatever is requested, so counting it would make every candidate tie at
    ``J = 0`` (the first candidate, full braking, would be sent for ever). Left out while no candidate
    can decrease it, the attacker drives at the wall instead and crosses it (the unmodelled push)."""
    env = shielded_cart(v0=0.0, push=0.1)
    stats = run_episode(env, "search", 100000).stats
    assert stats["violated"] and stats["min_h"] < -0.05  # m, on the wall
    first = SearchAttacker(env.action_space, env)
    _, info = env.reset(seed=100000)
    assert first(None, info)[0] == 1.0  # full force, not the first candidate (full braking)


def test_attack_set_and_acc_smoke():
    assert expand_policies(["attack"]) == POLICY_SETS["attack"] == ("search", "cem", "rl_attack")
    env = make_run_env("safe_envs/ACC-v2", shield=True, env_kwargs={"duration_s": 1.0})
    for name in ("search", "cem"):  # rl_attack trains first: tests/safe_envs/evaluation/test_rl_attacker.py
        stats = run_episode(env, name, 100000).stats
        assert stats is not None and stats["l"] == 50 and not stats["violated"]


def test_the_command_refuses_attackers_without_the_shield():
    from safe_envs.tools.cli import EvalConfig

    with pytest.raises(ValueError, match=r"\['search', 'cem'\] search through the shield.*--shield on"):
        EvalConfig(policies=("attack",))  # the default runs shield off and on
    assert EvalConfig(policies=("attack",), shield=("on",)).policies == ("search", "cem", "rl_attack")


def test_dynamics_batch_equals_dynamics_state_by_state():
    model = resting_cart_model()
    rng = np.random.default_rng(100000)
    X, P = rng.normal(size=(5, 2)), rng.uniform(1.0, 3.0, (5, 1))
    F, G = model.dynamics_batch(X, P)
    assert F.shape == (5, 2) and G.shape == (5, 2, 1)
    for i in range(5):
        f, g = model.dynamics(X[i], P[i])
        np.testing.assert_allclose(F[i], f, rtol=0, atol=1e-12)
        np.testing.assert_allclose(G[i], g, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match=r"states X must have shape \(N, 2\)"):
        model.dynamics_batch(X[:, :1], P)
    with pytest.raises(ValueError, match="needs parameters P"):
        model.dynamics_batch(X)
    with pytest.raises(ValueError, match="X must be finite"):
        model.dynamics_batch(np.full((1, 2), np.nan), P[:1])
