"""The shared parameter path of the env constructors (:mod:`safe_envs.core.params`)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import pytest

from safe_envs.core import ParamsMixin, check_positive, replace_nested, resolve_params


@dataclass(frozen=True)
class Inner(ParamsMixin):
    rate: float = 1.0

    def __post_init__(self) -> None:
        check_positive("rate", self.rate)


@dataclass(frozen=True)
class Outer(ParamsMixin):
    inner: Inner = field(default_factory=Inner)
    gain: float = 2.0


class Env:
    def __init__(self, speed: float = 1.0, params: Outer | None = None, **deprecated: Any) -> None:
        self.params = resolve_params(Env, Outer, params, deprecated, {"rate": "inner.rate", "gain": "gain"})


def test_replace_nested_mapping_dotted_and_validation():
    assert replace_nested(Outer(), {"inner": {"rate": 3.0}}) == Outer(inner=Inner(3.0))
    assert Outer().with_(**{"inner.rate": 3.0}, gain=1.0) == Outer(inner=Inner(3.0), gain=1.0)
    assert Outer().with_(inner=Inner(4.0)).inner.rate == 4.0  # a whole group is a value too
    with pytest.raises(ValueError, match="rate"):
        Outer().with_(inner={"rate": -1.0})
    with pytest.raises(
        TypeError, match=r"Outer\.inner got unknown parameters \['rat'\]; allowed: \['rate'\]"
    ):
        Outer().with_(**{"inner.rat": 1.0})
    with pytest.raises(TypeError, match=r"Outer\.gain is not a parameter group"):
        Outer().with_(**{"gain.x": 1.0})
    with pytest.raises(TypeError, match="dataclass instance"):
        replace_nested({"gain": 1.0}, {"gain": 2.0})


def test_resolve_params_warns_for_deprecated_and_names_unknown_keywords():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert Env().params == Outer()  # nothing deprecated: no warning
    with pytest.warns(DeprecationWarning, match=r"Env\(rate=\.\.\.\) is deprecated: set Outer\.inner\.rate"):
        env = Env(rate=5.0)
    assert env.params == Outer(inner=Inner(5.0))
    with pytest.raises(
        TypeError, match=r"Env got unexpected keyword arguments \['sped'\]; it takes \['speed', 'params'\]"
    ):
        Env(sped=2.0)
    with pytest.raises(TypeError, match="params must be Outer or None, got dict"):
        Env(params={"gain": 1.0})


def test_evaluation_commands_check_env_kwargs_against_kept_and_deprecated_keywords():
    from safe_envs.evaluation.runner import check_env_kwargs, env_arguments

    names = env_arguments("safe_envs/QuadrotorVIO-v2")
    assert names is not None and {"ideal", "nominal_detour_speed", "params", "drag"} <= set(names)
    assert "deprecated" not in names
    check_env_kwargs(["safe_envs/ActiveSuspension-v2"], {"road": "iso", "z_max": 0.1})  # deprecated: allowed
    with pytest.raises(ValueError, match=r"safe_envs/ActiveSuspension-v2 takes no arguments \['zmax'\]"):
        check_env_kwargs(["safe_envs/ActiveSuspension-v2"], {"zmax": 0.1})
