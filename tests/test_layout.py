"""The package's shape, checked from its source text (independent of importing it): no import
cycles between modules (function-level imports included: a cycle hidden inside a function is
still a cycle), no module over 700 lines, a package root holding only what every part uses, and
every function-level import saying why it is not at the top."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("offboard", "sitl")
MAX_LINES = 700
#: what the `offboard` package root may hold besides its sub-packages
ROOT_MODULES = {
    "__init__.py",
    "frames.py",
    "geometry.py",
    "errors.py",
    "cli.py",
    "state.py",
    "mission_item.py",
    "jit.py",  # the one compiler switch, used by the law (offboard.control) and the plant (sitl)
}
#: package -> the packages it must never import (at any level): the link knows no control law,
#: missions know no wire; a type both sides use lives below both (the package root)
FORBIDDEN = {
    "offboard.link": ("offboard.control",),
    "offboard.mission": ("offboard.link",),
}
#: a function-level import is allowed when its line (or the comment line above it) says why:
#: an optional dependency or the start-up time
REASONS = ("lazy", "optional")


def _modules() -> dict[str, Path]:
    mods: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


def _resolve(name: str, mods: dict[str, Path]) -> str | None:
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the project modules it imports anywhere in its text."""
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                deps.update(r for a in node.names if (r := _resolve(a.name, mods)))
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    r = full if full in mods else _resolve(node.module, mods)
                    if r:
                        deps.add(r)
        deps.discard(name)
        graph[name] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            advanced = False
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    advanced = True
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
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
    return found


def test_cycle_finder_sees_a_cycle() -> None:
    """The checker itself: a -> b -> c -> a is one cycle, d (imported by a) is outside it."""
    graph = {"a": {"b", "d"}, "b": {"c"}, "c": {"a"}, "d": set()}
    assert cycles(graph) == [["a", "b", "c"]]


def test_no_import_cycles() -> None:
    """No module imports (at any level) a module that imports it back, directly or around."""
    assert cycles(import_graph(_modules())) == []


def test_no_module_over_700_lines() -> None:
    """Every module of offboard/ and sitl/ is at most 700 lines."""
    sizes = {name: len(path.read_text().splitlines()) for name, path in _modules().items()}
    assert {n: s for n, s in sizes.items() if s > MAX_LINES} == {}


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def forbidden_imports(graph: dict[str, set[str]]) -> list[str]:
    """'importer -> imported' for each import that crosses a FORBIDDEN line."""
    return sorted(
        f"{mod} -> {dep}"
        for mod, deps in graph.items()
        for pkg, banned in FORBIDDEN.items()
        if _in(mod, pkg)
        for dep in deps
        if any(_in(dep, b) for b in banned)
    )


def test_forbidden_import_finder_sees_one() -> None:
    """The checker itself, on a made-up graph: a link module importing a control module (and a
    mission module importing the link) is reported; the link importing the root's state is not."""
    graph = {
        "offboard.link.telemetry": {"offboard.control.types", "offboard.state"},
        "offboard.mission.items": {"offboard.link.mission_protocol", "offboard.mission_item"},
        "offboard.daemon.core": {"offboard.link.protocol", "offboard.control.position"},
    }
    assert forbidden_imports(graph) == [
        "offboard.link.telemetry -> offboard.control.types",
        "offboard.mission.items -> offboard.link.mission_protocol",
    ]


def test_link_knows_no_law_and_missions_know_no_wire() -> None:
    """No module of offboard/link imports offboard/control, and none of offboard/mission imports
    offboard/link, at any level (function-level and TYPE_CHECKING imports included), read from
    the source text."""
    assert forbidden_imports(import_graph(_modules())) == []


def test_package_root_holds_only_the_shared_modules() -> None:
    """offboard/ itself holds frames, geometry, errors, cli and the two shared types (state,
    mission_item); everything else is in a sub-package."""
    extra = {p.name for p in (ROOT / "offboard").glob("*.py")} - ROOT_MODULES
    assert extra == set()


def test_function_level_imports_say_why() -> None:
    """An import inside a function names its reason (an optional dependency, or start-up time:
    'optional' / 'lazy') on its line or in a comment just above."""
    unexplained = []
    for name, path in _modules().items():
        lines = path.read_text().splitlines()
        for node in ast.walk(ast.parse("\n".join(lines))):
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for sub in ast.walk(node):
                if isinstance(sub, ast.Import | ast.ImportFrom):
                    # the import's own line, or a comment within the three lines above it
                    # (over a `try:` or a sibling import of the same optional package)
                    near = [lines[sub.lineno - 1]] + [
                        ln for ln in lines[max(0, sub.lineno - 4) : sub.lineno - 1] if "#" in ln
                    ]
                    if not any(r in ln.lower() for ln in near for r in REASONS):
                        unexplained.append(f"{name}:{sub.lineno}")
    assert unexplained == []
