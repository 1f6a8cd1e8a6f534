"""Run the code blocks of the Markdown docs as tests (Sybil; collected by the root ``conftest.py``).

Every fenced ``python`` and ``bash`` block of ``README.md``, ``CONTRIBUTING.md`` and ``docs/**/*.md``
is one test. Conventions (``CONTRIBUTING.md``, "Doc tests"):

* A ``python`` block runs standalone, in a fresh namespace, unless the comment ``<!-- continue -->``
  stands before it: then it sees the names the page's previous block left.
* A ``bash`` block runs as one ``bash -euo pipefail`` script; ``python``, ``pip`` and the console
  commands (``safe-envs-evaluate``, ...) are the running interpreter's, ``.venv`` is that
  interpreter's environment, and this checkout is on ``PYTHONPATH`` (``python -m scripts.…`` works).
  Lines starting with ``#`` are comments, so a long command is shown as a comment next to the quick
  form that runs.
* ``<!-- skip: next "reason" -->`` (Sybil's directive) skips the next block; pytest reports the reason.

Both kinds run in a temporary directory per page (shared by the page's blocks, removed afterwards), so
``--out results/...`` never writes into the checkout. BLAS is pinned to one thread.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # sybil is imported where it is used: this module imports without it
    from sybil import Document, Example, Region, Sybil

ROOT = Path(__file__).resolve().parent.parent
#: The Markdown files whose blocks are tests, relative to the repository root.
DOC_PATTERNS = ("README.md", "CONTRIBUTING.md", "docs/*.md", "docs/*/*.md")
#: Wall-clock limit of one ``bash`` block (s): a hung command fails instead of stalling CI.
BASH_TIMEOUT_S = 300
_WORKDIR = "__doc_workdir__"
_CONTINUE = "__doc_continue__"
_PINNED = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def _setup(namespace: dict) -> None:
    workdir = Path(tempfile.mkdtemp(prefix="safe_envs_doc_"))
    (workdir / ".venv").symlink_to(sys.prefix, target_is_directory=True)
    namespace[_WORKDIR] = workdir


def _teardown(namespace: dict) -> None:
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():  # a page's ray.init(): stop it with the page
        ray.shutdown()
    shutil.rmtree(namespace[_WORKDIR], ignore_errors=True)


def _keep(namespace: dict) -> dict:
    return {key: namespace[key] for key in (_WORKDIR,) if key in namespace}


def _python_evaluator():
    from sybil.evaluators.python import PythonEvaluator

    return PythonEvaluator()


def evaluate_python(example: Example) -> None:
    """Run a ``python`` block in the page's directory: fresh names unless ``<!-- continue -->``."""
    __tracebackhide__ = True
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # as for bash blocks
    namespace = example.namespace
    if not namespace.pop(_CONTINUE, False):
        kept = _keep(namespace)
        namespace.clear()
        namespace.update(kept)
    namespace["__name__"] = "__main__"
    cwd = os.getcwd()
    os.chdir(namespace[_WORKDIR])
    try:
        _python_evaluator()(example)
    finally:
        os.chdir(cwd)


def bash_env() -> dict[str, str]:
    """The environment of a ``bash`` block: this interpreter first on ``PATH``, the checkout importable."""
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    env["MPLBACKEND"] = "Agg"
    env.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no telemetry from CI's Ray instances
    for key in _PINNED:
        env.setdefault(key, "1")
    return env


def evaluate_bash(example: Example) -> None:
    """Run a ``bash`` block as one script; fail with its output on a non-zero exit."""
    __tracebackhide__ = True
    try:
        proc = subprocess.run(
            ["bash", "-euo", "pipefail", "-c", str(example.parsed)],
            cwd=example.namespace[_WORKDIR],
            env=bash_env(),
            capture_output=True,
            text=True,
            timeout=BASH_TIMEOUT_S,
            stdin=subprocess.DEVNULL,
        )
    except subprocess.TimeoutExpired as exc:
        raise AssertionError(
            f"{example.path}:{example.line}: bash block ran past {BASH_TIMEOUT_S} s"
        ) from exc
    if proc.returncode != 0:
        tail = (proc.stdout + proc.stderr)[-4000:]
        raise AssertionError(f"{example.path}:{example.line}: bash block exited {proc.returncode}\n{tail}")


def _mark_continue(example: Example) -> None:
    example.namespace[_CONTINUE] = True


def continue_parser(document: Document) -> Iterator[Region]:
    """``<!-- continue -->``: the next ``python`` block keeps the names of the previous one."""
    from sybil import Region
    from sybil.parsers.markdown.lexers import DirectiveInHTMLCommentLexer

    for lexed in DirectiveInHTMLCommentLexer("continue")(document):
        yield Region(lexed.start, lexed.end, None, _mark_continue)


def doc_sybil() -> Sybil:
    """The Sybil instance of the doc tests (one per session)."""
    from sybil import Sybil
    from sybil.parsers.markdown import CodeBlockParser, SkipParser

    return Sybil(
        parsers=[
            CodeBlockParser("python", evaluate_python),
            CodeBlockParser("bash", evaluate_bash),
            SkipParser(),
            continue_parser,
        ],
        path=str(ROOT),
        patterns=list(DOC_PATTERNS),
        setup=_setup,
        teardown=_teardown,
    )
