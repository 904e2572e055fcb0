"""The package's structure: the Allan library loads without the ingest subsystem, and no module imports
itself back through others (imports at module level and inside functions both count)."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "workflow" / "allanflow"
INGEST_MODULES = {
    "ingest", "tables", "timebase", "_ingest_kernels", "timing", "csvformats", "rosbag", "record",
    "imudecode", "mcapfast", "ros1fast", "bagwrite",
}  # fmt: skip


def test_importing_the_allan_library_loads_no_ingest_module():
    code = "import json, sys, allanflow.allan; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = {name.split(".", 1)[1] for name in json.loads(out.stdout) if name.startswith("allanflow.")}
    assert "allan" in loaded and "_kernels" in loaded  # the probe imported what it should
    assert not loaded & INGEST_MODULES, f"allanflow.allan loads ingest modules {sorted(loaded & INGEST_MODULES)}"


def imports_of(path: Path, modules: set[str]) -> set[str]:
    """The package modules ``path`` imports anywhere in its text (``from allanflow import X`` names a
    module when X is one, else the package's ``__init__``)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[1] for a in node.names if a.name.startswith("allanflow.")}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "allanflow":
                found |= {a.name if a.name in modules else "__init__" for a in node.names}
            elif node.module.startswith("allanflow."):
                found.add(node.module.split(".")[1])
        elif isinstance(node, ast.ImportFrom):  # relative: from . import x, from .x import y
            base = node.module.split(".")[0] if node.module else None
            found |= {base} if base else {a.name if a.name in modules else "__init__" for a in node.names}
    return found - {path.stem}


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    modules = {p.stem for p in package.glob("*.py")}
    return {p.stem: imports_of(p, modules) & modules for p in package.glob("*.py")}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a path that comes back to its start) per strongly connected group of modules."""
    return [_path_back(graph, group) for group in cycle_groups(graph)]


def cycle_groups(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected groups of more than one module (each module in one reaches every other)."""
    groups, index, low, stack, on_stack = [], {}, {}, [], set()

    def visit(node: str) -> None:  # Tarjan's algorithm
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in sorted(graph.get(node, ())):
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            group = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                group.add(member)
                if member == node:
                    break
            if len(group) > 1:
                groups.append(group)

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return groups


def _path_back(graph: dict[str, set[str]], group: set[str]) -> list[str]:
    """A shortest import path from the group's first module (by name) back to itself, inside the group."""
    start = min(group)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for succ in sorted(graph[node] & group):
                if succ == start:
                    return paths[node] + [start]
                if succ not in paths:
                    paths[succ] = paths[node] + [succ]
                    following.append(succ)
        frontier = following
    raise AssertionError(f"no cycle through {start} in {sorted(group)}")


def test_cycle_finder_finds_a_cycle_and_its_path():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"e2"}, "e2": set()}
    assert cycles(graph) == [["a", "b", "c", "a"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_import_graph_sees_function_level_and_from_imports(tmp_path):
    (tmp_path / "one.py").write_text("from allanflow import two\n")
    (tmp_path / "two.py").write_text("def f():\n    from allanflow.three import x\n")
    (tmp_path / "three.py").write_text("import allanflow.one\nfrom allanflow import AXES\n")
    (tmp_path / "__init__.py").write_text("")
    graph = import_graph(tmp_path)
    assert graph == {"one": {"two"}, "two": {"three"}, "three": {"one", "__init__"}, "__init__": set()}
    assert cycles(graph) == [["one", "two", "three", "one"]]


def test_no_import_cycle_in_the_package():
    graph = import_graph()
    groups = cycle_groups(graph)
    found = [" -> ".join(_path_back(graph, g)) + f" (group {sorted(g)})" for g in groups]
    assert not found, "import cycle(s): " + "; ".join(found)


def test_no_ingest_module_is_in_a_cycle():
    graph = import_graph()
    assert not [_path_back(graph, g) for g in cycle_groups(graph) if g & INGEST_MODULES]
