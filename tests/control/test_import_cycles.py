"""No import cycle among the pure core's packages (offboard.control, offboard.mission,
offboard.link, frames, geometry, errors): not at module level, and none hidden behind a
function-level import either (every import statement anywhere in a module counts as an edge).
Read from the source with `ast`, so nothing is imported."""

from __future__ import annotations

import ast
from pathlib import Path

import offboard

ROOT = Path(offboard.__file__).resolve().parent.parent
CORE = ("offboard.control", "offboard.mission", "offboard.link")
SINGLE = ("offboard.frames", "offboard.geometry", "offboard.errors")


def _in_core(name: str) -> bool:
    return name in SINGLE or any(name == p or name.startswith(p + ".") for p in CORE)


def _modules() -> dict[str, Path]:
    out = {}
    for path in (ROOT / "offboard").rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        name = ".".join(parts)
        if _in_core(name):
            out[name] = path
    return out


def import_graph() -> dict[str, set[str]]:
    """module -> the core modules it imports anywhere in its source (`from pkg import mod`
    counts as an import of pkg.mod when that is a module)."""
    mods = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets.add(node.module)
                targets.update(f"{node.module}.{a.name}" for a in node.names)
        graph[name] = {t for t in targets if t in mods and t != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_graph_covers_the_core():
    graph = import_graph()
    assert {"offboard.control.params", "offboard.mission.loader", "offboard.link.protocol"} <= set(graph)
    # the edges the checker must see: a module-level import and a function-level one
    assert "offboard.control.attitude" in graph["offboard.control.params"]
    assert "offboard.link.mission_protocol" in graph["offboard.mission.items"]


def test_cycles_are_found():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_in_the_core():
    assert cycles(import_graph()) == []
