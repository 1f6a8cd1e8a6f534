"""Generic tests run on every registered environment: Gymnasium's and SB3's checkers, determinism, the info contract, hygiene."""

from __future__ import annotations

import importlib
import inspect
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safe_envs
from safe_envs.core import VIOLATION_TOL
from shields import SafetyModel
from tests.compat import skip_without_extras
from tests.safe_envs.fast_kwargs import FAST_KWARGS

ENV_IDS = sorted(safe_envs.ENV_IDS)
REQUIRED_KEYS = ("state_estimate", "nominal_action", "h", "cost", "violation", "success")


def make(env_id: str, **kwargs) -> gym.Env:
    skip_without_extras(env_id)
    return gym.make(env_id, **{**FAST_KWARGS.get(env_id, {}), **kwargs})


def test_every_env_has_fast_kwargs_entry():
    assert set(ENV_IDS) <= set(FAST_KWARGS), set(ENV_IDS) - set(FAST_KWARGS)


def test_register_is_idempotent():
    safe_envs.register_envs()
    safe_envs.register_envs()
    assert all(env_id in gym.registry for env_id in ENV_IDS)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env(env_id):
    env = make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error", category=UserWarning)
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env(env_id):
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = make(env_id)
    sb3_env_checker.check_env(env.unwrapped, warn=True)
    env.close()


def _rollout(env_id: str, seed: int, steps: int = 40):
    env = make(env_id)
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    trace = [obs, info["state_estimate"], info["h"]]
    for k in range(steps):
        a = info["nominal_action"] if k % 2 else env.action_space.sample()
        obs, r, term, trunc, info = env.step(a)
        trace += [obs, np.float64(r), info["state_estimate"], info["h"], np.float64(info["cost"])]
        if term or trunc:
            obs, info = env.reset()
            trace.append(obs)
    env.close()
    return trace


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_equal_seeds_equal_rollouts(env_id):
    a, b = _rollout(env_id, 3), _rollout(env_id, 3)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c = _rollout(env_id, 4)  # another seed draws other random actions (and starts, where seeded)
    assert len(a) != len(c) or any(not np.array_equal(x, y) for x, y in zip(a, c))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_info_contract(env_id):
    env = make(env_id)
    model = env.unwrapped.safety_model
    assert isinstance(model, SafetyModel)
    obs, info = env.reset(seed=0)
    for k in range(5):
        for key in REQUIRED_KEYS:
            assert key in info, f"{env_id}: info lacks {key!r}"
        assert np.shape(info["state_estimate"]) == (model.state_dim,)
        assert np.shape(info["h"]) == (model.n_barriers,)
        assert info["cost"] == float(np.any(np.asarray(info["h"]) < -VIOLATION_TOL))
        assert info["violation"] == (info["cost"] > 0)
        assert env.action_space.contains(np.asarray(info["nominal_action"], env.action_space.dtype))
        if model.param_dim:
            assert np.shape(info["safety_params"]) == (model.param_dim,)
        obs, r, term, trunc, info = env.step(info["nominal_action"])
        assert isinstance(info["success"], bool)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    "bad", ["nan", "inf", "shape", "outside"], ids=["nan", "inf", "wrong-shape", "outside-space"]
)
def test_bad_actions_raise(env_id, bad):
    """NaN, inf and wrong shapes always raise; an out-of-box action raises with ``strict_actions=True``
    (by default it is clipped: tests/safe_envs/test_actions.py)."""
    env = make(env_id, strict_actions=bad == "outside")
    env.reset(seed=0)
    space = env.action_space
    a = np.asarray(space.sample(), dtype=np.float64)
    if bad == "nan":
        a[0] = np.nan
    elif bad == "inf":
        a[0] = np.inf
    elif bad == "shape":
        a = np.zeros(space.shape[0] + 1)
    else:
        a = space.high.astype(np.float64) + 1.0 + np.abs(space.high)
    with pytest.raises(ValueError):
        env.step(a)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_unknown_kwarg_raises(env_id):
    with pytest.raises(TypeError):
        make(env_id, definitely_not_an_argument=1)


def _env_class(env_id: str) -> type:
    module, name = gym.spec(env_id).entry_point.split(":")
    return getattr(importlib.import_module(module), name)


def _table_arguments(doc: str) -> set[str]:
    """The names in the first column of the first table of the ``## Arguments`` section."""
    section = doc.split("## Arguments", 1)[1].split("\n## ", 1)[0]
    names: set[str] = set()
    for line in section.splitlines():
        if line.startswith("|") and not line.startswith("|---"):
            names |= set(re.findall(r"``(\w+)``", line.split("|")[1]))
        elif names and not line.startswith("|"):
            break  # the table ended (a later table lists params fields)
    return names


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_arguments_table_matches_signature(env_id):
    """Every constructor argument is documented in the docstring's Arguments table, and nothing else."""
    cls = _env_class(env_id)
    doc = inspect.getdoc(cls) or ""
    assert "## Arguments" in doc, f"{cls.__name__} docstring has no Arguments section"
    params = inspect.signature(cls.__init__).parameters
    catch_all = [name for name, p in params.items() if p.kind is p.VAR_KEYWORD]
    # no **kwargs catch-all: only the deprecated flat keywords, listed (safe_envs.core.resolve_params)
    assert catch_all in ([], ["deprecated"]), catch_all
    if catch_all:
        deprecated = cls.deprecated_kwargs
        assert deprecated and all(re.search(rf"``(\w+\.)?{name}``", doc) for name in deprecated)
    signature = {name for name in params if name != "self"} - set(catch_all)
    table = _table_arguments(doc)
    assert signature == table, (
        f"undocumented: {sorted(signature - table)}, stale: {sorted(table - signature)}"
    )


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_non_finite_float_arguments_raise(env_id):
    """A NaN for any float-valued argument is refused at construction, naming the argument."""
    params = inspect.signature(_env_class(env_id).__init__).parameters
    # a float default, or a float annotation (a kept flat knob whose None means the value in params=)
    floats = [n for n, p in params.items() if type(p.default) is float or "float" in str(p.annotation)]
    assert floats
    for name in floats:
        with pytest.raises((ValueError, TypeError), match=name):
            make(env_id, **{name: float("nan")})


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_time_limit_has_one_source(env_id):
    """Episode length comes from the env's ``duration_s`` alone, not from the registry."""
    assert gym.spec(env_id).max_episode_steps is None


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("bad", [True, "0.5", 0.5 + 0.5j, np.datetime64("2026-01-01")], ids=str)
def test_non_numeric_actions_raise(env_id, bad):
    env = make(env_id)
    env.reset(seed=0)
    action = np.full(env.action_space.shape, bad)
    with pytest.raises(TypeError, match="numeric"):
        env.step(action)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_step_before_reset_and_after_close_raise(env_id):
    env = make(env_id).unwrapped
    action = np.zeros(env.action_space.shape, env.action_space.dtype)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(action)
    env.reset(seed=0)
    env.close()
    with pytest.raises(gym.error.ClosedEnvironmentError):
        env.step(action)


def test_a_diverged_true_state_is_a_violation_not_an_error():
    """NaN in the true state gives NaN barrier values, which count as a violation (never hidden)."""
    env = make("safe_envs/ACC-v2").unwrapped
    env.reset(seed=0)
    env._x = np.array([0.0, np.nan, 50.0])
    h = env._barriers()
    assert np.isnan(h).all()
    from safe_envs.core import is_violation

    assert is_violation(h)


@pytest.mark.parametrize("env_id", ["safe_envs/ACC-v2", "safe_envs/ActiveSuspension-v2"])
def test_step_after_the_episode_ended_raises(env_id):
    """Stepping past truncation used to raise IndexError (ACC); now Gymnasium's ResetNeeded, for every env."""
    env = make(env_id, duration_s=0.1).unwrapped
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, env.action_space.dtype)
    done = False
    while not done:
        *_, term, trunc, _ = env.step(action)
        done = term or trunc
    with pytest.raises(gym.error.ResetNeeded):
        env.step(action)


def test_string_flags_are_not_truthy():
    with pytest.raises(TypeError, match="randomize_start"):
        make("safe_envs/ACC-v2", randomize_start="no")


@pytest.mark.parametrize(
    "old, version, new",
    [
        ("ACC", 0, 2),
        ("ACC", 1, 2),
        ("ACCSwitching", None, 1),
        ("ActiveSuspension", 0, 2),
        ("ActiveSuspension", 1, 2),
        ("TractorTrailerTurn", 0, 2),
        ("TractorTrailerTurn", 1, 2),
        ("TractorTrailerClutter", 1, 2),
        ("TractorTrailerCourse", 1, 2),
        ("QuadrotorVIO", 0, 2),
        ("QuadrotorVIO", 1, 2),
    ],
)
def test_a_changed_env_bumped_its_version_and_the_old_id_says_which_to_use(old, version, new):
    """Each bump (the env docstrings' Version History: v0 → v1 in 0.2.0 for the shield models, → v2 in
    0.4.0 for the RL-ready defaults and the derived sampled-data models): the old id is gone, and asking
    for it names the new id instead of silently giving other behaviour."""
    version = new - 1 if version is None else version
    with warnings.catch_warnings(), pytest.raises(gym.error.DeprecatedEnv, match=f"{old}-v{new}"):
        warnings.simplefilter("ignore")  # Gymnasium also warns that the old version is out of date
        gym.make(f"safe_envs/{old}-v{version}")
