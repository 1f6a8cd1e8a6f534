"""Env parameters, given once: a frozen ``params=`` dataclass plus the few flat knobs that are swept.

Every env with a parameter dataclass takes ``params=`` (all physical, scenario and controller values,
validated on construction) and keeps as flat keywords only the knobs that scripts and docs sweep and the
env mechanics (``duration_s``, ``dt``, ``normalize_action``, ``strict_actions``, ``nominal_info``,
``render_mode``). A changed parameter set is a validated copy:

* :func:`replace_nested` (also the ``with_`` method of :class:`ParamsMixin`): ``dataclasses.replace`` that
  reaches into nested parameter groups (``vehicle={"drag": 0.5}`` or ``"vehicle.drag": 0.5``) and names
  unknown fields;
* :func:`resolve_params`: the constructors' one path from ``params=``, the flat knobs kept, and the
  *deprecated* flat keywords of earlier versions to the parameters in use. A deprecated keyword still
  works, with a :class:`DeprecationWarning` that names the ``params`` field to set instead; a keyword that
  is neither raises :class:`TypeError` naming it.

Example:
    >>> from dataclasses import dataclass, field
    >>> @dataclass(frozen=True)
    ... class Wind(ParamsMixin):
    ...     mean_kmh: float = 5.0
    >>> @dataclass(frozen=True)
    ... class Params(ParamsMixin):
    ...     wind: Wind = field(default_factory=Wind)
    ...     drag: float = 0.3
    >>> Params().with_(drag=0.5, wind={"mean_kmh": 8.0})
    Params(wind=Wind(mean_kmh=8.0), drag=0.5)
    >>> Params().with_(**{"wind.mean_kmh": 2.0}).wind.mean_kmh
    2.0
    >>> Params().with_(wnd=1.0)
    Traceback (most recent call last):
    ...
    TypeError: Params got unknown parameters ['wnd']; allowed: ['drag', 'wind']
"""

from __future__ import annotations

import dataclasses
import inspect
import warnings
from collections.abc import Mapping
from typing import Any, TypeVar

__all__ = ["ParamsMixin", "replace_nested", "resolve_params"]

P = TypeVar("P")


def replace_nested(params: P, changes: Mapping[str, Any], *, where: str | None = None) -> P:
    """A copy of the (frozen) dataclass ``params`` with ``changes``, validated by its ``__post_init__``.

    Args:
        params: a dataclass instance (an env's parameter set).
        changes: field name → new value. For a field that is itself a dataclass, the value may be a
            mapping of that group's changes (applied recursively); a dotted name ``"group.field"`` does the
            same.
        where: the name used in error messages (default: the class name; nested groups add ``.group``).

    Raises:
        TypeError: ``params`` is not a dataclass instance, or a name is not a field (the message lists the
            allowed ones).
        ValueError, TypeError: a new value is invalid (from the dataclass's validation).
    """
    if not dataclasses.is_dataclass(params) or isinstance(params, type):
        raise TypeError(f"params must be a dataclass instance, got {params!r} ({type(params).__name__})")
    where = type(params).__name__ if where is None else where
    names = [f.name for f in dataclasses.fields(params)]
    grouped: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        head, dot, rest = str(key).partition(".")
        if dot:
            nested.setdefault(head, {})[rest] = value
        else:
            grouped[head] = value
    unknown = sorted((set(grouped) | set(nested)) - set(names))
    if unknown:
        raise TypeError(f"{where} got unknown parameters {unknown}; allowed: {sorted(names)}")
    direct: dict[str, Any] = {}
    for name in names:
        current = getattr(params, name)
        group = dataclasses.is_dataclass(current) and not isinstance(current, type)
        sub: dict[str, Any] = dict(nested.get(name, {}))
        if name in grouped:
            value = grouped[name]
            if group and isinstance(value, Mapping):
                sub = {**value, **sub}
            elif name in nested:
                raise TypeError(f"{where}: {name} given both as a value and as '{name}.…' changes")
            else:
                direct[name] = value
                continue
        if sub:
            if not group:
                raise TypeError(f"{where}.{name} is not a parameter group, got changes {sorted(sub)}")
            direct[name] = replace_nested(current, sub, where=f"{where}.{name}")
    return dataclasses.replace(params, **direct)


class ParamsMixin:
    """Adds :meth:`with_` to a frozen parameter dataclass."""

    def with_(self: P, **changes: Any) -> P:
        """A validated copy with ``changes`` (:func:`replace_nested`: nested groups as mappings or dotted
        names; unknown names raise ``TypeError``)."""
        return replace_nested(self, changes)


def resolve_params(
    owner: type,
    cls: type[P],
    params: P | None,
    deprecated: Mapping[str, Any],
    paths: Mapping[str, str],
    overrides: Mapping[str, Any] | None = None,
    *,
    stacklevel: int = 3,
) -> P:
    """The parameters an env constructor uses: ``params`` (or ``cls()``), then the flat knobs it kept, then
    its deprecated flat keywords.

    Args:
        owner: the env class (named in the messages; its ``__init__`` lists the arguments it takes).
        cls: the parameter dataclass.
        params: the ``params=`` argument (``None``: ``cls()``).
        deprecated: the constructor's extra keywords (its ``**kwargs``): each must be a key of ``paths``; it
            replaces that field, with a :class:`DeprecationWarning`.
        paths: deprecated flat keyword → the dotted field of ``cls`` it sets (``"vehicle.drag"``).
        overrides: kept flat knobs that set a field: dotted field → value (``None`` values are skipped: the
            value in ``params``).
        stacklevel: of the warning (3: the caller of the constructor).

    Raises:
        TypeError: ``params`` is not a ``cls``; a keyword of ``deprecated`` is not one of ``paths`` (the
            message names it and lists the constructor's arguments).
    """
    name = owner.__name__
    if params is None:
        params = cls()
    elif not isinstance(params, cls):
        raise TypeError(f"{name}: params must be {cls.__name__} or None, got {type(params).__name__}")
    unknown = sorted(set(deprecated) - set(paths))
    if unknown:
        taken = [p for p in inspect.signature(owner.__init__).parameters if p != "self"]  # type: ignore[misc]
        taken = [p for p in taken if p not in ("args", "kwargs", "deprecated")]
        raise TypeError(f"{name} got unexpected keyword arguments {unknown}; it takes {taken}")
    changes = {path: value for path, value in (overrides or {}).items() if value is not None}
    for key in sorted(deprecated):
        path = paths[key]
        example = f"**{{{path!r}: ...}}" if "." in path else f"{path}=..."
        warnings.warn(
            f"{name}({key}=...) is deprecated: set {cls.__name__}.{path} instead, e.g. "
            f"params={cls.__name__}().with_({example})",
            DeprecationWarning,
            stacklevel=stacklevel,
        )
        changes[path] = deprecated[key]
    return replace_nested(params, changes) if changes else params
