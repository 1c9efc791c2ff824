"""The layers depend one way (docs/architecture.md): modules import no circle, gaze/ and bml/
know nothing of each other, of realizer/ or of server/, and only server/ does I/O."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("gaze", "bml", "realizer", "server")
# Modules that open sockets, run event loops or start processes: server/ only.
IO_MODULES = {
    "asyncio",
    "socket",
    "websockets",
    "selectors",
    "subprocess",
    "http",
    "urllib.request",
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every module `path` imports, TYPE_CHECKING and function-level imports included,
    relative ones resolved."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.add(module)
            # `from . import feedback` imports a module, not a name.
            found.update(f"{module}.{alias.name}" for alias in node.names)
    return found


def _graph() -> dict[str, set[str]]:
    files = [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]
    modules = {_module_name(p): p for p in files}
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        graph[module] = {m for m in _imports(path) if m in modules and m != module}
    return graph


GRAPH = _graph()


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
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
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_graph_sees_the_imports_it_should() -> None:
    # The checks below would pass vacuously on an empty or a wrongly resolved graph.
    assert "realizer.world" in GRAPH and "gaze.engine" in GRAPH
    assert "realizer.director" in GRAPH["realizer.world"]
    assert "realizer.blocks" in GRAPH["realizer.characters"]
    assert "gaze.quat" in GRAPH["gaze.engine"]


def test_a_circle_is_found_when_there_is_one() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_no_module_imports_a_circle() -> None:
    assert _cycles(GRAPH) == []


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("gaze", ("bml", "realizer", "server")),
        ("bml", ("gaze", "realizer", "server")),
        ("realizer", ("server",)),
    ],
)
def test_layers_depend_one_way(package: str, forbidden: tuple[str, ...]) -> None:
    wrong = {
        (module, target)
        for module, targets in GRAPH.items()
        if module.split(".")[0] == package
        for target in targets
        if target.split(".")[0] in forbidden
    }
    assert wrong == set()


@pytest.mark.parametrize("package", ["gaze", "bml", "realizer"])
def test_only_the_server_does_io(package: str) -> None:
    wrong = {
        (str(path.relative_to(ROOT)), module)
        for path in sorted((ROOT / package).rglob("*.py"))
        for module in _imports(path)
        if any(module == m or module.startswith(m + ".") for m in IO_MODULES)
    }
    assert wrong == set()
