"""Frozen config dataclass ⇄ argparse: round trip, unknown keys raise, validation is a usage error."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from safe_envs.evaluation.config import build_parser, config_from_dict, config_to_argv, option, parse_config
from safe_envs.tools import cli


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
    cfg = cli.EvalConfig(envs=["safe_envs/ACC-v2"], policies=["max"])
    assert cfg.envs == ("safe_envs/ACC-v2",) and cfg.policies == ("max",)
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
    assert parse_config(cli.EvalConfig, ["--policies", "all", "--shield", "on"]).policies == tuple(
        cli.POLICIES
    )
    with pytest.raises(SystemExit):  # the attackers in 'all' search through the shield: no shield-off rows
        parse_config(cli.EvalConfig, ["--policies", "all"])
    with pytest.raises(SystemExit):
        parse_config(cli.EvalConfig, ["--policies", "anything"])


def _help_of(parser, flag: str) -> str:
    action = next(a for a in parser._actions if flag in a.option_strings)
    return parser._get_formatter()._get_help_string(action) % vars(action)


def test_flag_help_says_what_the_flag_does_and_the_default_state():
    @dataclass(frozen=True)
    class Flags:
        quick: bool = option(False, "a short run")
        progress: bool = option(True, "show a progress bar", off="hide the progress bar")
        figures: bool = option(True, "save the figures")
        steps: int = option(10, "steps")

    parser = build_parser(Flags)
    assert _help_of(parser, "--quick") == "a short run (default: off)"
    assert _help_of(parser, "--no-progress") == "hide the progress bar (default: show a progress bar)"
    assert _help_of(parser, "--no-figures") == "do not save the figures (default: save the figures)"
    assert _help_of(parser, "--steps") == "steps (default: 10)"  # values keep argparse's default
    text = parser.format_help()
    assert "turn off" not in text and "(default: True)" not in text and "(default: False)" not in text
    with pytest.raises(ValueError, match="off="):
        option(False, "a flag", off="no")


def _run_cli(main, argv, capsys) -> str:
    """Run a console entry point in-process: it must exit with status 2 and one error line on stderr."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2, argv
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    return lines[0]


def test_evaluate_refuses_a_shielded_id_naming_its_base_id(capsys):
    line = _run_cli(cli.evaluate_main, ["--envs", "safe_envs/ACCShielded-v2", "--no-progress"], capsys)
    assert "safe_envs/ACCShielded-v2 is a shielded twin, pass its base id safe_envs/ACC-v2" in line


def test_evaluate_names_unknown_env_arguments_and_lists_the_allowed_ones(capsys):
    argv = ["--env-kwargs", '{"duraton_s": 1.0}', "--no-progress"]
    line = _run_cli(cli.evaluate_main, argv, capsys)
    assert "safe_envs/ACC-v2 takes no arguments ['duraton_s']" in line
    assert "'duration_s'" in line and "'strict_actions'" in line
    line = _run_cli(cli.evaluate_main, ["--env-kwargs", '{"duration_s": -1.0}', "--no-progress"], capsys)
    assert "safe_envs/ACC-v2 refuses them: duration_s must be a positive number" in line


def test_evaluate_lists_the_solvers_for_an_unknown_one(capsys):
    line = _run_cli(cli.evaluate_main, ["--solver", "nosuch", "--no-progress"], capsys)
    assert "unknown solver 'nosuch'" in line and "installed here: auto, native" in line


def test_bench_and_fuzz_check_their_ids_and_solver_alike(capsys):
    from safe_envs.tools.fuzz import fuzz_main

    line = _run_cli(cli.bench_main, ["--envs", "safe_envs/QuadrotorVIOShielded-v2"], capsys)
    assert "pass its base id safe_envs/QuadrotorVIO-v2" in line
    assert "unknown env ids ['nosuch']" in _run_cli(cli.bench_main, ["--envs", "nosuch"], capsys)
    line = _run_cli(fuzz_main, ["--envs", "safe_envs/ACCShielded-v2", "--no-progress"], capsys)
    assert "pass its base id safe_envs/ACC-v2" in line
    assert "unknown solver 'nosuch'" in _run_cli(fuzz_main, ["--solver", "nosuch"], capsys)


def test_make_run_env_refuses_a_shielded_twin():
    from safe_envs.evaluation.runner import make_run_env

    with pytest.raises(ValueError, match="pass its base id safe_envs/ACC-v2"):
        make_run_env("safe_envs/ACCShielded-v2", shield=False)
