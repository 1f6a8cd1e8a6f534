"""Frozen config dataclass ⇄ argparse: round trip, unknown keys raise, validation is a usage error."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from safe_envs.evaluation import cli
from safe_envs.evaluation.config import build_parser, config_from_dict, config_to_argv, option, parse_config


@dataclass(frozen=True)
class Cfg:
    name: str = option("acc", "a name", choices=("acc", "ttr"))
    steps: int = option(10, "steps")
    rate: float = option(0.5, "a rate")
    out: str | None = option(None, "a directory")
    path: Path = option(Path("runs"), "a path")  # noqa: RUF009 - Path is immutable
    tags: tuple[str, ...] = option(("a", "b"), "tags")
    quick: bool = option(False, "a flag that is off")
    progress: bool = option(True, "a flag that is on")
    kwargs: dict[str, Any] = field(default_factory=dict, metadata={"help": "JSON"})

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")


def test_defaults_and_round_trip():
    assert parse_config(Cfg, []) == Cfg()
    assert config_to_argv(Cfg()) == []
    cfg = Cfg("ttr", 3, 0.1, "x", Path("/tmp/y"), ("c",), True, False, {"duration_s": 2.0, "k": [1]})
    argv = config_to_argv(cfg)
    assert "--quick" in argv and "--no-progress" in argv
    assert parse_config(Cfg, argv) == cfg


def test_unknown_keys_and_bad_values_raise(capsys):
    with pytest.raises(ValueError, match=r"unknown keys \['step'\] for Cfg"):
        config_from_dict(Cfg, {"step": 3})
    assert config_from_dict(Cfg, {"steps": 3}).steps == 3
    for argv in (
        ["--step", "3"],
        ["--name", "quad"],
        ["--kwargs", "[1]"],
        ["--kwargs", "{"],
        ["--steps", "0"],
    ):
        with pytest.raises(SystemExit) as exc:
            parse_config(Cfg, argv)
        assert exc.value.code == 2, argv
    assert "steps must be >= 1" in capsys.readouterr().err
    with pytest.raises(dataclasses.FrozenInstanceError):
        Cfg().steps = 3  # type: ignore[misc]


def test_helper_rejects_what_it_cannot_express():
    with pytest.raises(ValueError, match="immutable"):
        option({}, "mutable")

    @dataclass(frozen=True)
    class Bad:
        values: list[int] = field(default_factory=list)

    with pytest.raises(TypeError, match="'values' has type"):
        build_parser(Bad)
    with pytest.raises(TypeError, match="dataclass type"):
        build_parser(dict)
    with pytest.raises(ValueError, match="cannot be written"):
        config_to_argv(Cfg(path=None))  # type: ignore[arg-type]


def test_eval_config_normalises_and_validates():
    cfg = cli.EvalConfig(envs=["safe_envs/ACC-v1"], policies=["max"])
    assert cfg.envs == ("safe_envs/ACC-v1",) and cfg.policies == ("max",)
    assert len(cli.EvalConfig(envs=("all",)).envs) > 1
    for kwargs, match in (
        ({"envs": ["safe_envs/Nope-v0"]}, "unknown env"),
        ({"policies": ["fast"]}, "unknown policies"),
        ({"shield": ["maybe"]}, "shield must be"),
        ({"seeds": 0}, "seeds must be"),
    ):
        with pytest.raises(ValueError, match=match):
            cli.EvalConfig(**kwargs)
    assert parse_config(cli.EvalConfig, config_to_argv(cfg)) == cfg


def test_eval_config_expands_policy_sets_on_the_command_line():
    cfg = parse_config(cli.EvalConfig, ["--policies", "nominal", "any", "--shield", "on"])
    assert cfg.policies == ("nominal", "random", "max", "min", "bangbang", "adversary")
    assert parse_config(cli.EvalConfig, config_to_argv(cfg)) == cfg  # written back expanded
    assert parse_config(cli.EvalConfig, ["--policies", "all"]).policies == tuple(cli.POLICIES)
    with pytest.raises(SystemExit):
        parse_config(cli.EvalConfig, ["--policies", "anything"])
