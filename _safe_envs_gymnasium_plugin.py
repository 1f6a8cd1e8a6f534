"""Registers the ``safe_envs/...`` ids right after ``import gymnasium``, so they resolve with no import.

Gymnasium 0.26–0.29 call every ``gymnasium.envs`` entry point when ``gymnasium`` is imported (its plugin
loader); safe-envs declares one, :func:`register_envs` here (``pyproject.toml``). Gymnasium 1.0 removed
that loader, so an id such as ``safe_envs/ACCShielded-v2`` passed to a tool that only takes an id (CleanRL's ``--env-id``, rl-zoo3's
``--env``) would fail with ``NamespaceNotFound`` unless the program imported ``safe_envs`` first.

This module closes that gap for every Gymnasium version. The installed ``safe_envs_gymnasium_plugin.pth``
(one line, ``import _safe_envs_gymnasium_plugin``, written by ``setup.py`` into site-packages) imports it at
interpreter start. It imports nothing heavy itself: it puts one finder first in :data:`sys.meta_path`, which
answers only for the top-level name ``gymnasium``, lets the normal finders locate it, and wraps the loader
so that once ``gymnasium`` has executed, :func:`safe_envs.registration.register_envs` runs (it imports only
``gymnasium.envs.registration``; the envs and shields load when an id is made). The finder removes itself
at that first import, so a program that never imports ``gymnasium`` pays one string comparison per import
and nothing else.

A failure to register never breaks ``import gymnasium``: it warns, and ``import safe_envs`` still
registers. ``SAFE_ENVS_NO_GYMNASIUM_HOOK=1`` turns the hook off (the 0.29 entry point stays).
"""

from __future__ import annotations

import os
import sys

TYPE_CHECKING = False  # typing costs ~10 ms to import: every interpreter start in the venv would pay it

if TYPE_CHECKING:  # nothing but os and sys at start-up: both are loaded before site runs .pth files
    import types
    from collections.abc import Sequence
    from importlib.abc import Loader
    from importlib.machinery import ModuleSpec
    from typing import Any

__all__ = ["install", "register_envs"]

_DISABLE = "SAFE_ENVS_NO_GYMNASIUM_HOOK"


def register_envs() -> None:
    """Register the ids unless ``safe_envs`` is imported or being imported (its ``__init__`` registers
    them; it imports gymnasium, so this runs in the middle of that import); never raises.

    The target of the ``gymnasium.envs`` entry point (Gymnasium 0.29's plugin loader, which lets an
    exception from a plugin break ``import gymnasium``) and of the 1.x hook below.
    """
    if "safe_envs" in sys.modules:
        return
    try:
        from safe_envs.registration import register_envs as register_ids

        register_ids()
    except Exception as exc:  # never let the hook break ``import gymnasium``
        import warnings

        warnings.warn(
            f"safe-envs could not register its ids when gymnasium was imported ({exc!r}); "
            "`import safe_envs` registers them",
            RuntimeWarning,
            stacklevel=2,
        )


class _RegisteringLoader:
    """Gymnasium's own loader, plus one call of the registration after the module has executed."""

    def __init__(self, loader: Loader) -> None:
        self._loader = loader

    def create_module(self, spec: ModuleSpec) -> types.ModuleType | None:
        return self._loader.create_module(spec)

    def exec_module(self, module: types.ModuleType) -> None:
        self._loader.exec_module(module)
        # gymnasium's module keeps its real loader (importlib.resources, reload and pickling read it)
        module.__loader__ = self._loader
        if module.__spec__ is not None:
            module.__spec__.loader = self._loader
        register_envs()

    def __getattr__(self, name: str) -> Any:  # get_resource_reader, is_package, get_code, …
        return getattr(self._loader, name)


class _GymnasiumFinder:
    """Answers only for ``gymnasium``, once: the spec the other finders give, with the loader wrapped."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None = None, target: types.ModuleType | None = None
    ) -> ModuleSpec | None:
        if fullname != "gymnasium":
            return None
        _uninstall()
        for finder in sys.meta_path:
            find = getattr(finder, "find_spec", None)
            spec = find(fullname, path, target) if find is not None else None
            if spec is not None:
                if spec.loader is not None and hasattr(spec.loader, "exec_module"):
                    spec.loader = _RegisteringLoader(spec.loader)
                return spec
        return None


def _uninstall() -> None:
    sys.meta_path[:] = [f for f in sys.meta_path if not isinstance(f, _GymnasiumFinder)]


def install() -> None:
    """Register the ids after ``gymnasium`` is imported (now, if it already is); idempotent."""
    if os.environ.get(_DISABLE, "") not in ("", "0"):
        return
    if "gymnasium" in sys.modules:
        register_envs()
        return
    if not any(isinstance(f, _GymnasiumFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _GymnasiumFinder())


install()
