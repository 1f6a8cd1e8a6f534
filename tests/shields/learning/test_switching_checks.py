"""SwitchingGPShield is the shield core plus the switching cone filter, so it makes every check of the
core; VectorSwitchingGPShield is the same filter on the vector core.

Each test reproduces a symptom of the switching shield before it used the core (it bypassed it: own
box, own kwargs check, own ``shield_*`` dict, no invalid-state path, no vector version), and failed
there: str, bool, complex and datetime actions and bool/complex/object estimates were accepted; after a
corrupted info it raised *after* the env had stepped; a request ≥ 1e16 gave full brake where the answer
is +1, labelled ``optimal``; rows that overflow at a finite state did not take the invalid-data path;
there was no ``on_invalid_state``, no ``record_time``, no preview and no vector shield.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from scripts.switching_gp import make_mogp_shield
from shields.core import SHIELD_INFO_KEYS, InvalidStateError
from shields.learning.shields.switching import SwitchingGPShield, VectorSwitchingGPShield
from tests.shields.test_fallback_rows import HugeState
from tests.shields.test_integrity import corrupt

ACC = "safe_envs/ACC-v2"
KW = {"dt": 0.2, "duration_s": 4.0}
FULL = np.ones(1, dtype=np.float32)
SWITCHING_KEYS = ("shield_soft_slack", "shield_region", "shield_sigma")


class CorruptInfo(gym.Wrapper):
    """Corrupts ``info["state_estimate"]`` of every step from step ``start`` on: ``"bool"`` (the
    estimate as bools), ``"complex"``, ``"object"`` (one entry ``None``), ``"nan"``, ``"missing"``."""

    HOW = {"complex": "complex", "object": "entry_none", "nan": np.nan, "missing": "drop"}

    def __init__(self, env, key, how, start=0):
        super().__init__(env)
        self.key, self.how, self.start, self.t = key, how, start, 0

    def _bad(self, info):
        if self.how == "bool":
            return dict(info, **{self.key: np.asarray(info[self.key]).astype(bool)})
        return corrupt(info, self.key, self.HOW[self.how])

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.t = 0
        return obs, (self._bad(info) if self.start == 0 else info)

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        self.t += 1
        return obs, r, term, trunc, (self._bad(info) if self.t >= self.start else info)


def _acc(env: gym.Env | None = None, **kw) -> SwitchingGPShield:
    env = gym.make(ACC, **KW) if env is None else env
    return SwitchingGPShield(env, env.unwrapped.safety_model, region=lambda x, p: 0, record=False, **kw)


@pytest.mark.parametrize(
    "action",
    [
        "0.5",
        np.full(1, "0.5"),
        np.ones(1, dtype=bool),
        True,
        np.zeros(1, dtype=complex),
        np.zeros(1, dtype="datetime64[s]"),
        np.array([None], dtype=object),
    ],
    ids=["str", "str_array", "bool_array", "bool", "complex", "datetime", "object"],
)
def test_non_numeric_actions_raise_type_error_before_the_env_steps(action):
    env = _acc()
    env.reset(seed=0)
    before = env.unwrapped.step_index
    with pytest.raises(TypeError, match="numeric real"):
        env.step(action)
    assert env.unwrapped.step_index == before


@pytest.mark.parametrize(
    "action", [np.array([np.nan]), np.array([np.inf]), np.zeros(2)], ids=["nan", "inf", "shape"]
)
def test_non_finite_or_misshaped_actions_raise_value_error(action):
    env = _acc()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must"):
        env.step(action)


@pytest.mark.parametrize("how", ["bool", "complex", "object", "nan", "missing"])
def test_invalid_estimates_take_the_invalid_state_path(how):
    """bool, complex and object estimates were read as floats and filtered as ``optimal``."""
    env = _acc(CorruptInfo(gym.make(ACC, **KW), "state_estimate", how, start=1))
    env.reset(seed=0)
    env.step(FULL)  # filtered at the (valid) reset state; the info it returns is corrupted
    before = env.unwrapped.step_index
    with pytest.raises(InvalidStateError, match="state_estimate"):
        env.step(FULL)
    assert env.unwrapped.step_index == before  # refused before the env stepped
    fb = _acc(CorruptInfo(gym.make(ACC, **KW), "state_estimate", how, start=1), on_invalid_state="fallback")
    fb.reset(seed=0)
    fb.step(FULL)
    with pytest.warns(RuntimeWarning, match="fallback"):
        info = fb.step(FULL)[4]
    assert info["shield_status"] == "invalid_input"
    np.testing.assert_array_equal(info["shield_applied"], fb.action_space.low)  # ACC's backup: full brake
    assert info["shield_region"] == -1 and np.isnan(info["shield_sigma"]).all()


def test_a_corrupted_info_does_not_raise_after_the_env_stepped():
    """It used to raise from the transition record *after* ``env.step``; now the step returns, the
    corrupted info is not recorded, and the next call refuses it before stepping the env."""
    inner = CorruptInfo(gym.make(ACC, **KW), "state_estimate", "nan", start=1)
    env = SwitchingGPShield(inner, inner.unwrapped.safety_model, region=lambda x, p: 0, record=True)
    env.reset(seed=0)
    info = env.step(FULL)[4]
    assert info["shield_status"] == "optimal" and env.unwrapped.step_index == 2
    with pytest.raises(
        ValueError, match="no transitions"
    ):  # the transition to an invalid state is not recorded
        env.dataset()
    with pytest.raises(InvalidStateError):
        env.step(FULL)
    assert env.unwrapped.step_index == 2


def _switching_applied(request: float, seed: int = 3) -> tuple[float, str]:
    env = make_mogp_shield(gym.make("safe_envs/ACCSwitching-v1", duration_s=1.0), learn=False)
    env.reset(seed=seed)
    info = env.step(np.array([request]))[4]
    return float(info["shield_applied"][0]), str(info["shield_status"])


@pytest.mark.parametrize("big", [1e16, 1e300, np.finfo(float).max])
def test_huge_requests_with_a_soft_clf_row_are_filtered_as_the_box_face(big):
    """With the soft CLF row (the learning script's shield), a request ≥ 1e16 gave full brake labelled
    ``optimal`` (the grid's cost ``(u − u_req)²`` lost every digit); now the request is saturated to the
    request box first, so the answer is that of its face (1 + 1024, as in the QP), here +1."""
    u_face, st_face = _switching_applied(1025.0)
    u_one, _ = _switching_applied(1.0)
    assert st_face == "optimal" and u_face == u_one == 1.0  # far from the lead at the reset state
    assert _switching_applied(big) == (u_face, st_face)
    assert _switching_applied(-big) == _switching_applied(-1025.0)


@pytest.mark.parametrize("big", [1e16, 1e300, np.finfo(float).max])
def test_huge_requests_without_soft_rows_are_filtered_as_the_box_face(big):
    """Hard rows only (closed form): the answer to ±big is that of ±1 (a regression test)."""

    def applied(request: float) -> tuple[np.ndarray, str]:
        env = _acc()
        env.reset(seed=0)
        info = env.step(np.array([request]))[4]
        return info["shield_applied"], info["shield_status"]

    u_one, st_one = applied(1.0)
    assert st_one == "optimal" and u_one[0] == 1.0
    u_big, st_big = applied(big)
    assert st_big == "optimal"
    np.testing.assert_array_equal(u_big, u_one)
    u_neg, st_neg = applied(-big)
    assert st_neg == "optimal" and u_neg[0] == -1.0


@pytest.mark.parametrize("mode", ["raise", "fallback"])
def test_overflowing_rows_take_the_invalid_data_path(mode):
    """A finite but huge speed estimate (1e160 m/s): the rows overflow (rows_finite)."""
    env = _acc(HugeState(gym.make(ACC, **KW)), **({} if mode == "raise" else {"on_invalid_state": mode}))
    env.reset(seed=0)
    if mode == "raise":
        with pytest.raises(InvalidStateError, match="not finite or overflow"):
            env.step(FULL)
        return
    with pytest.warns(RuntimeWarning, match="not finite or overflow"):
        info = env.step(FULL)[4]
    assert info["shield_status"] == "invalid_input"
    np.testing.assert_array_equal(info["shield_applied"], env.action_space.low)


def test_last_certified_fallback_by_name_and_declared_actions():
    env = _acc(
        CorruptInfo(gym.make(ACC, **KW), "state_estimate", "nan", start=2),
        on_invalid_state="fallback",
        fallback_action="last_certified",
    )
    env.reset(seed=0)
    env.step(np.array([0.25], dtype=np.float32))
    last = env.step(np.array([0.5], dtype=np.float32))[4]["shield_applied"]  # certified at step 1's state
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        info = env.step(FULL)[4]
    assert info["shield_status"] == "invalid_input"
    np.testing.assert_array_equal(info["shield_applied"], last)
    with pytest.raises(ValueError, match="fallback_action"):
        _acc(on_invalid_state="fallback", fallback_action="brake")
    with pytest.raises(TypeError, match="unknown keyword"):
        _acc(solver_typo=1)


def test_the_core_info_keys_and_record_time():
    env = _acc(record_time=False)
    _, _ = env.reset(seed=0)
    info = env.step(FULL)[4]
    assert set(SHIELD_INFO_KEYS + SWITCHING_KEYS) <= set(info)
    assert info["shield_solve_time_s"] == 0.0 and info["shield_region"] == 0
    assert info["shield_h"].shape == (env.safety_model.n_barriers,)


def test_preview_is_pure():
    env = _acc(on_invalid_state="fallback")
    _, info = env.reset(seed=0)
    x, p = info["state_estimate"], info["safety_params"]
    before = env.core.last_certified.copy()
    u, status = env.core.preview(np.array([0.3]), x, p)
    np.testing.assert_array_equal(env.core.last_certified, before)
    u2, info2 = env.filter_action(np.array([0.3]))
    np.testing.assert_array_equal(u, u2)
    assert status == info2["shield_status"]


# ------------------------------------------------------------------ the vector version
def _pair(n: int = 3, huge: int = -1, **kw):
    """A vector shield over ``n`` ACCSwitching-v1 sub-envs and ``n`` single shields with the same layout."""
    env_kw = {"duration_s": 2.0, "ice_segments": ((20.0, 60.0),)}

    def make(i):
        return lambda: (
            HugeState(gym.make("safe_envs/ACCSwitching-v1", **env_kw))
            if i == huge
            else gym.make("safe_envs/ACCSwitching-v1", **env_kw)
        )

    singles = [make_mogp_shield(make(i)(), learn=False) for i in range(n)]
    f = singles[0].cone_filter
    venv = VectorSwitchingGPShield(
        gym.vector.SyncVectorEnv([make(i) for i in range(n)]),
        singles[0].safety_model,
        None,
        region=f.region,
        step_regions=f.step_regions,
        soft=f.soft,
        active=f.active,
        boxes=f.boxes,
        beta=f.beta,
        soft_penalty=f.conic.soft_penalty,
        margin=f.margin,
        **kw,
    )
    return venv, singles


def test_vector_switching_shield_equals_single_shields_step_by_step():
    venv, singles = _pair()
    venv.reset(seed=10)
    for i, s in enumerate(singles):
        s.reset(seed=10 + i)
    rng = np.random.default_rng(100000)
    for _ in range(15):
        req = rng.uniform(-1.5, 1.5, (3, 1)).astype(np.float32)
        _, _, _, _, vinfo = venv.step(req)
        for i, s in enumerate(singles):
            info = s.step(req[i])[4]
            np.testing.assert_allclose(vinfo["shield_applied"][i], info["shield_applied"], atol=1e-6)
            assert vinfo["shield_status"][i] == info["shield_status"]
            assert vinfo["shield_region"][i] == info["shield_region"]
            np.testing.assert_allclose(vinfo["shield_h"][i], info["shield_h"], atol=1e-9)


def test_vector_switching_shield_overflow_and_fallback_per_sub_env():
    venv, _ = _pair(huge=1)
    venv.reset(seed=0)
    with pytest.raises(InvalidStateError, match=r"sub-envs \[1\]"):
        venv.step(np.ones((3, 1), dtype=np.float32))
    fb, _ = _pair(huge=1, on_invalid_state="fallback")
    fb.reset(seed=0)
    with pytest.warns(RuntimeWarning):
        u, info = fb.filter_actions(np.full((3, 1), 0.5, dtype=np.float32))
    assert info["shield_status"].tolist() == ["optimal", "invalid_input", "optimal"]
    assert u[1, 0] == -1.0 and info["shield_region"][1] == -1
    assert info["shield_sigma"].shape == (3, fb.safety_model.n_barriers)
