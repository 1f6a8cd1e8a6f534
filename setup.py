"""Build hooks: install ``safe_envs_gymnasium_plugin.pth`` into site-packages (the metadata is in
``pyproject.toml``).

The ``.pth`` file holds one line, ``import _safe_envs_gymnasium_plugin``, which Python's ``site`` runs at
start-up; that module registers the ``safe_envs/...`` ids right after ``gymnasium`` is imported (Gymnasium
1.x has no plugin loader; see its docstring). A regular wheel carries the file at its root (``build_py``
below); an editable install (``pip install -e .``) writes it beside setuptools' own editable ``.pth``.
"""

from __future__ import annotations

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.editable_wheel import editable_wheel

PTH_NAME = "safe_envs_gymnasium_plugin.pth"
PTH_TEXT = "import _safe_envs_gymnasium_plugin\n"


class BuildPyWithPth(build_py):
    """``build_py`` that also puts the ``.pth`` at the root of the build (so of the wheel)."""

    def run(self) -> None:
        super().run()
        Path(self.build_lib, PTH_NAME).write_text(PTH_TEXT)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        return [*super().get_outputs(include_bytecode), str(Path(self.build_lib, PTH_NAME))]


class EditableWheelWithPth(editable_wheel):
    """The editable wheel with the ``.pth`` beside setuptools' own (its unpacked root is site-packages)."""

    def _install_namespaces(self, installation_dir, pth_prefix):  # type: ignore[no-untyped-def]
        super()._install_namespaces(installation_dir, pth_prefix)
        Path(installation_dir, PTH_NAME).write_text(PTH_TEXT)


setup(cmdclass={"build_py": BuildPyWithPth, "editable_wheel": EditableWheelWithPth})
