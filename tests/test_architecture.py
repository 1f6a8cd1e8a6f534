"""The packages' structure, read from their source (AST, nothing imported): no module reaches into another
object's or module's private names, and no two modules import each other, directly or around a cycle.

Scanned: every ``.py`` file of ``safe_envs/``, ``shields/`` and ``agents/``.

(a) Private access: an attribute ``obj._name`` (not a dunder) where ``obj`` is anything but ``self``,
``cls`` or ``super()``; ``getattr``/``setattr``/``hasattr``/``delattr`` with a literal private name on
such an object; ``from m import _name``; and any import of or from a module whose dotted path has a
private component (``numpy._core.umath``) by a module outside the package that holds it (a package's
private module, ``shields/_compat.py``, is the package's own to use). A private name is the owner's to change: a reader in another
module breaks silently when it does (the Python convention, PEP 8 "Descriptive: naming styles").

(b) Import cycles: the graph of module → module imports, top-level and function-level alike (a lazy import
still ties the two modules' designs together), without the ``if TYPE_CHECKING:`` blocks (annotations
only; never executed). ``from pkg import name`` is an edge to ``pkg.name`` where that is a module of the
packages, else to ``pkg``; a package's ``__init__`` is the module ``pkg``. Cycles are reported as paths.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("safe_envs", "shields", "agents")

#: Private names reached from outside their module that are allowed, with the reason. Keys are
#: ``(path relative to the repository, the access as written)``.
ALLOWED: dict[tuple[str, str], str] = {}

#: The ACC family's accesses, removed on the acc_state branch (safe_envs/acc/*: ACCEnv's explicit state).
#: The lead deletes this set (and its use below) once that branch is merged.
PENDING_ACC: set[tuple[str, str]] = set()

_REFLECTION = {"getattr", "setattr", "hasattr", "delattr"}


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _foreign_private_module(name: str, importer: str) -> bool:
    """Whether module ``name`` has a private component and ``importer`` is outside the package above it."""
    parts = name.split(".")
    for k, part in enumerate(parts):
        if _private(part):
            owner = ".".join(parts[:k])
            return not (owner and (importer == owner or importer.startswith(owner + ".")))
    return False


def _sources() -> dict[str, Path]:
    """Module name → file, for every module of the packages."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _own(node: ast.expr) -> bool:
    """``self``, ``cls`` or ``super()``: the object's own names."""
    if isinstance(node, ast.Name):
        return node.id in ("self", "cls")
    return isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "super"


def _absolute(module: str, path: Path, node: ast.ImportFrom) -> str:
    """The absolute module of ``from [.]*x import …`` written in ``module`` (file ``path``)."""
    if not node.level:
        return node.module or ""
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    base = package[: len(package) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


@cache
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"))


def private_accesses(module: str, path: Path) -> Iterator[tuple[int, str]]:
    """``(line, the access as written)`` of every reach into another object's or module's private names."""
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Attribute) and _private(node.attr) and not _own(node.value):
            yield node.lineno, ast.unparse(node)
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in _REFLECTION
            and len(node.args) >= 2
            and isinstance(node.args[1], ast.Constant)
            and isinstance(node.args[1].value, str)
            and _private(node.args[1].value)
            and not _own(node.args[0])
        ):
            yield node.lineno, ast.unparse(node)
        elif isinstance(node, ast.ImportFrom):
            source = _absolute(module, path, node)
            if _foreign_private_module(source, module):
                yield node.lineno, f"from {source} import ..."
            for alias in node.names:
                if _private(alias.name):
                    yield node.lineno, f"from {source} import {alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if _foreign_private_module(alias.name, module):
                    yield node.lineno, f"import {alias.name}"


def _type_checking_only(tree: ast.Module) -> set[int]:
    """``id`` of every node inside an ``if TYPE_CHECKING:`` body."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else getattr(test, "attr", None)
            if name == "TYPE_CHECKING":
                for child in node.body:
                    skip.update(id(n) for n in ast.walk(child))
    return skip


def import_graph(sources: dict[str, Path]) -> dict[str, set[str]]:
    """Module → the modules of the packages it imports (module docstring, (b))."""

    def owner(name: str) -> str | None:
        while name and name not in sources:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in sources}
    for module, path in sources.items():
        tree = _tree(path)
        skip = _type_checking_only(tree)
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _absolute(module, path, node)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in sources else base for a in node.names]
            for target in targets:
                found = owner(target)
                if found is not None and found != module:
                    graph[module].add(found)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a path ``a → … → a``) through each strongly connected component of more than one module
    (Tarjan's algorithm, iteratively), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = set()
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.add(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    components.append(comp)
    out = []
    for comp in components:  # a shortest path back to the component's first module, inside it
        start = min(comp)
        paths = {start: [start]}
        frontier = [start]
        cycle: list[str] | None = None
        while frontier and cycle is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v] & comp):
                    if w == start:
                        cycle = [*paths[v], start]
                        break
                    if w not in paths:
                        paths[w] = [*paths[v], w]
                        nxt.append(w)
                if cycle is not None:
                    break
            frontier = nxt
        out.append(cycle or sorted(comp))
    return sorted(out)


def test_no_private_access_across_modules():
    sources = _sources()
    found = {
        (str(path.relative_to(ROOT)), access): line
        for module, path in sources.items()
        for line, access in private_accesses(module, path)
    }
    bad = sorted(
        f"{p}:{line}: {a}" for (p, a), line in found.items() if (p, a) not in ALLOWED.keys() | PENDING_ACC
    )
    assert not bad, "private names reached from outside their owner:\n" + "\n".join(bad)


def test_allow_lists_name_only_accesses_that_exist():
    """A stale entry would silently allow the access again later."""
    sources = _sources()
    found = {
        (str(path.relative_to(ROOT)), access)
        for module, path in sources.items()
        for _, access in private_accesses(module, path)
    }
    assert set(ALLOWED) <= found, sorted(set(ALLOWED) - found)


def test_no_import_cycle_among_the_packages_modules():
    found = cycles(import_graph(_sources()))
    assert not found, "import cycles:\n" + "\n".join(" -> ".join(c) for c in found)


def test_the_scanners_find_what_they_look_for(tmp_path):
    """The scanners on small sources with one of each: they can fail."""
    src = tmp_path / "probe.py"
    text = (
        "import numpy._core.umath\n"
        "from probe._own import x\n"
        "from m import _y\n"
        "from numpy._core.umath import clip\n"
        "def f(self, other):\n"
        "    self._a = other._b\n"
        "    getattr(other, '_c')\n"
        "    super()._d()\n"
        "    cls = type(other); cls._e\n"
        "    other.__dict__\n"
    )
    src.write_text(text, encoding="utf-8")
    hits = sorted(a for _, a in private_accesses("probe", src))
    assert hits == [
        "from m import _y",
        "from numpy._core.umath import ...",
        "getattr(other, '_c')",
        "import numpy._core.umath",
        "other._b",
    ]
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(graph) == [["a", "b", "c", "a"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
