"""Frozen config dataclasses ⇄ command lines (CleanRL's explicit ``Args``, in one helper).

Every command and script of the project declares its settings as a frozen dataclass whose fields carry
their help text (:func:`option`); :func:`build_parser` turns the class into an
:class:`argparse.ArgumentParser`, :func:`parse_config` parses a command line into an instance and
:func:`config_to_argv` writes an instance back as a command line (``parse_config(C, config_to_argv(c))
== c``). :func:`config_from_dict` builds an instance from a mapping and raises on unknown keys.

Field types and their options (``field_name`` becomes ``--field-name``):

* ``bool`` — a flag: ``--name`` when the default is ``False`` (help: the field's help, "(default: off)"),
  ``--no-name`` when it is ``True`` (help: the field's ``off`` text, else "do not <help>", then
  "(default: <help>)"), so that the help says what the flag does and what happens without it;
* ``int``, ``float``, ``str``, :class:`~pathlib.Path` (optionally ``| None``) — one value;
* ``tuple[T, ...]`` — one or more values (``nargs="+"``);
* ``dict[str, Any]`` — a JSON object (``--env-kwargs '{"duration_s": 2.0}'``).

Validation belongs in the dataclass's ``__post_init__`` (raise :class:`ValueError` or :class:`TypeError`
naming the field); :func:`parse_config` reports such errors, and those of its optional ``check``
(checks too costly for every instance, e.g. building each env once), as one-line usage errors (exit
status 2), like argparse's own, without a traceback.

Example:
    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Args:
    ...     seeds: int = option(10, "episodes per combination")
    ...     policies: tuple[str, ...] = option(("nominal", "max"), "policies", choices=("nominal", "max"))
    ...     progress: bool = option(True, "show a progress bar", off="hide the progress bar")
    >>> cfg = parse_config(Args, ["--seeds", "3", "--no-progress"])
    >>> cfg
    Args(seeds=3, policies=('nominal', 'max'), progress=False)
    >>> config_to_argv(cfg)
    ['--seeds', '3', '--no-progress']
    >>> config_from_dict(Args, {"seed": 1})
    Traceback (most recent call last):
    ...
    ValueError: unknown keys ['seed'] for Args; allowed: ['seeds', 'policies', 'progress']
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["build_parser", "config_from_dict", "config_to_argv", "option", "parse_config"]

C = TypeVar("C")

_SCALARS: tuple[type, ...] = (int, float, str, Path)


def option(default: Any, help: str, *, choices: Sequence[Any] | None = None, off: str | None = None) -> Any:
    """A dataclass field with an immutable default, its command-line help and its allowed values.

    ``off``: for a ``bool`` whose default is ``True``, the help of its ``--no-<name>`` flag (what
    the flag does, e.g. ``"hide the progress bar"``; default ``"do not <help>"``).
    Mutable defaults take the dataclass way: ``dataclasses.field(default_factory=dict,
    metadata={"help": ...})``.
    """
    if isinstance(default, dict | list | set):
        raise ValueError(f"option default must be immutable, got {default!r}: use field(default_factory=...)")
    if off is not None and default is not True:
        raise ValueError(
            f"off= is the help of a --no-<name> flag, for a bool defaulting to True; got {default!r}"
        )
    metadata = {"help": help, "choices": tuple(choices) if choices is not None else None, "off": off}
    return dataclasses.field(default=default, metadata=metadata)


def _fields(cls: type) -> list[tuple[dataclasses.Field, Any]]:
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"cls must be a dataclass type, got {cls!r}")
    hints = typing.get_type_hints(cls)
    return [(f, hints[f.name]) for f in dataclasses.fields(cls) if f.init]


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def _kind(name: str, tp: Any) -> tuple[str, Any]:
    """``("bool" | "scalar" | "tuple" | "json", element type)`` of a field annotation."""
    tp, _ = _unwrap_optional(tp)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is bool:
        return "bool", bool
    if tp in _SCALARS:
        return "scalar", tp
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis and args[0] in _SCALARS:
        return "tuple", args[0]
    if tp is dict or origin is dict:
        return "json", dict
    raise TypeError(
        f"field {name!r} has type {tp!r}; supported: bool, int, float, str, Path (optionally | None), "
        "tuple[T, ...] of those, dict[str, Any]"
    )


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise TypeError(f"field {f.name!r} needs a default to become a command-line option")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _json_object(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"must be a JSON object: {exc}") from exc
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {text!r}")
    return value


class _Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keep the description's layout (module docstrings) and show every default (flags and help texts
    that already name their default say it in words, not as ``True``/``False``)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.nargs == 0 or "(default" in (action.help or ""):  # flags; a default said in words
            return action.help
        return super()._get_help_string(action)


def _flag_help(help_text: str, default: bool, off: str | None) -> str:
    """The help of a bool's flag: ``--name`` (default off) or ``--no-name`` (default on)."""
    if not default:
        return f"{help_text} (default: off)"
    return f"{off or 'do not ' + help_text} (default: {help_text})"


def build_parser(cls: type, description: str | None = None) -> argparse.ArgumentParser:
    """An :class:`argparse.ArgumentParser` with one option per field of the dataclass ``cls``.

    Options must be spelled out (no abbreviations): an unknown or misspelt key is an error.
    """
    parser = argparse.ArgumentParser(description=description, formatter_class=_Formatter, allow_abbrev=False)
    for f, tp in _fields(cls):
        kind, elem = _kind(f.name, tp)
        default = _default(f)
        help_text = f.metadata.get("help", "")
        choices = f.metadata.get("choices")
        if kind == "bool":
            flag = _flag(("no_" if default else "") + f.name)
            action = "store_false" if default else "store_true"
            text = _flag_help(help_text, default, f.metadata.get("off"))
            parser.add_argument(flag, dest=f.name, action=action, default=default, help=text)
        elif kind == "scalar":
            parser.add_argument(
                _flag(f.name), dest=f.name, type=elem, default=default, choices=choices, help=help_text
            )
        elif kind == "tuple":
            parser.add_argument(
                _flag(f.name),
                dest=f.name,
                type=elem,
                nargs="+",
                default=default,
                choices=choices,
                help=help_text,
            )
        else:
            parser.add_argument(
                _flag(f.name), dest=f.name, type=_json_object, default=default, help=help_text
            )
    return parser


def _from_namespace(cls: type[C], ns: argparse.Namespace) -> C:
    values = {}
    for f, tp in _fields(cls):
        value = getattr(ns, f.name)
        if _kind(f.name, tp)[0] == "tuple" and value is not None:
            value = tuple(value)
        values[f.name] = value
    return cls(**values)


def parse_config(
    cls: type[C],
    argv: Sequence[str] | None = None,
    description: str | None = None,
    check: Callable[[C], None] | None = None,
) -> C:
    """Parse ``argv`` (default ``sys.argv[1:]``) into an instance of the dataclass ``cls``.

    Unknown options, bad values, and the :class:`ValueError`/:class:`TypeError` of the dataclass's own
    validation or of ``check(cfg)`` (further checks of the command, run once on the parsed instance)
    all exit with argparse's one-line usage error (status 2), without a traceback.
    """
    parser = build_parser(cls, description)
    ns = parser.parse_args(argv)
    try:
        cfg = _from_namespace(cls, ns)
        if check is not None:
            check(cfg)
    except (ValueError, TypeError) as exc:
        parser.error(" ".join(str(exc).split()))  # one line
        raise  # pragma: no cover - parser.error exits
    return cfg


def config_from_dict(cls: type[C], values: Mapping[str, Any]) -> C:
    """An instance of ``cls`` from a mapping; unknown keys raise :class:`ValueError`."""
    names = [f.name for f, _ in _fields(cls)]
    unknown = [k for k in values if k not in names]
    if unknown:
        raise ValueError(f"unknown keys {unknown} for {cls.__name__}; allowed: {names}")
    return cls(**values)


def config_to_argv(cfg: Any) -> list[str]:
    """The command line that :func:`parse_config` turns back into ``cfg`` (defaults are left out)."""
    argv: list[str] = []
    for f, tp in _fields(type(cfg)):
        kind, _ = _kind(f.name, tp)
        value, default = getattr(cfg, f.name), _default(f)
        if value == default:
            continue
        if value is None:
            raise ValueError(f"{f.name}=None cannot be written as an option (its default is {default!r})")
        if kind == "bool":
            argv.append(_flag(("no_" if default else "") + f.name))
        elif kind == "tuple":
            argv += [_flag(f.name), *(str(v) for v in value)]
        elif kind == "json":
            argv += [_flag(f.name), json.dumps(value)]
        else:
            argv += [_flag(f.name), str(value)]
    return argv
