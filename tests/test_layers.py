"""The import graph keeps the layers of docs/architecture.md: no cycle, no upward import.

Read from the code itself: every ``import`` and ``from ... import`` of every
module, function-local ones included, ``if TYPE_CHECKING:`` blocks excluded
(they never run).  A layer may import its own layer and the ones below it,
never one above; a few rules say more (the learner never imports pluggy).
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"casml_core": "casml", "backends": "casml.backends", "plugins": "casml.plugins"}
FOLDERS["schemas"] = "casml.schemas"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("casml", "casml._compat", "casml.errors", "casml.utils"),
    ("casml.registry", "casml.learner", "casml.policies"),
    ("casml.metrics", "casml.datasets", "casml.sources", "casml.backends", "casml.envs"),
    ("casml.plugins", "casml.hooks"),
    ("casml.schemas",),
    ("casml.planning",),
    ("casml.reports",),
    ("casml.experiments",),
    ("casml.runs", "casml.__main__"),
    ("casml.testing",),
)
"""Bottom to top: foundation, learner, data and robots, plugins and their machinery,
configs, planning, report drawing, experiment kinds, the application, the checks."""

DEPRECATED_ALIASES = {
    # casml 0.1's names, resolved on first use with a DeprecationWarning
    ("casml.backends", "casml.testing.backends"),
}
"""Upward imports that only serve an old name for one release."""

FORBIDDEN_EXTERNAL = {
    "casml.learner": ("pluggy", "mujoco", "pybullet", "rerun", "gymnasium"),
    "casml.registry": ("pluggy",),
    "casml.utils": ("pluggy", "mujoco", "pybullet", "rerun"),
    "casml.errors": ("pluggy",),
}
"""Third-party packages a part of casml never imports (at any depth of its own code)."""


def _modules() -> dict[str, Path]:
    found = {}
    for folder, prefix in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            found[".".join([prefix, *parts])] = path
    return found


MODULES = _modules()


def _imported(name: str, path: Path) -> Iterator[str]:
    """Every module name an import statement of ``path`` reaches, TYPE_CHECKING excluded."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def visit(nodes: list[ast.stmt]) -> Iterator[str]:
        for node in nodes:
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                yield from visit(node.orelse)
                continue
            if isinstance(node, ast.Import):
                yield from (alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                yield module
                yield from (f"{module}.{alias.name}" for alias in node.names)
            for field in ("body", "orelse", "finalbody", "handlers"):
                children = getattr(node, field, None)
                if isinstance(children, list):
                    yield from visit([c for c in children if isinstance(c, ast.stmt)])
            for handler in getattr(node, "handlers", []) or []:
                yield from visit(handler.body)

    yield from visit(tree.body)


def _resolve(target: str) -> str | None:
    """The casml module an imported name belongs to (its longest known prefix)."""
    parts = target.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in MODULES:
            return candidate
        parts.pop()
    return None


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for name, path in MODULES.items():
        deps = {_resolve(t) for t in _imported(name, path) if t.split(".")[0] == "casml"}
        graph[name] = {d for d in deps if d is not None and d != name}
    return graph


GRAPH = _graph()


def _layer(module: str) -> int:
    best = (-1, -1)
    for index, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best[1]:
                best = (index, len(prefix))
    assert best[0] >= 0, f"{module} belongs to no layer of LAYERS: add it"
    return best[0]


def test_every_module_has_a_layer():
    for module in MODULES:
        _layer(module)


def test_no_import_cycle():
    """Tarjan's strongly connected components: every one must be a single module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH[v]:
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in GRAPH:
        if v not in index:
            connect(v)
    assert not cycles, f"import cycles: {cycles}"


def test_no_layer_imports_a_layer_above_it():
    upward = [
        f"{a} (layer {_layer(a)}) imports {b} (layer {_layer(b)})"
        for a, deps in sorted(GRAPH.items())
        for b in sorted(deps)
        if b != "casml" and _layer(b) > _layer(a) and (a, b) not in DEPRECATED_ALIASES
    ]
    assert not upward, "\n".join(upward)


@pytest.mark.parametrize("part", sorted(FORBIDDEN_EXTERNAL))
def test_forbidden_third_party_imports(part: str):
    banned = FORBIDDEN_EXTERNAL[part]
    found = [
        f"{name} imports {target}"
        for name, path in MODULES.items()
        if name == part or name.startswith(part + ".")
        for target in _imported(name, path)
        if target.split(".")[0] in banned
    ]
    assert not found, "\n".join(found)


def test_the_checker_sees_function_local_imports_and_skips_type_checking():
    """The graph is only as good as its reader: a known local import is in it."""
    assert "casml.learner.model_state" in GRAPH["casml.learner.model"]  # inside get_state
    assert "casml.learner.model" not in GRAPH["casml.learner.model_state"]  # TYPE_CHECKING only
