"""The package's floors, read from its imports (issue 11 item 6; docs/design.md "Layout").

Every ``import`` and ``from ... import`` of ``vm3ac_ref`` and ``tabular``,
at any depth (an import inside a function is still an import: a deferred
import that closes a loop is a loop), is read with :mod:`ast`, so nothing is
imported to build the graph.  The tests then assert:

- the graph has no circle (a circle is reported with the files that form it);
- the numerical floor (``nn``, ``optim``, ``distributions``, ``flat`` and the
  array checks they share) imports nothing but itself: no RL module;
- ``config`` is a leaf, and ``algorithms`` (the registry) sits above every
  algorithm module it lists;
- a porter's ``golden.format`` / ``golden.compare`` import nothing of the
  algorithms;
- ``tabular`` and ``vm3ac_ref`` never import each other.

Then a subprocess imports each floor module and checks, from ``sys.modules``,
that the imports seen by parsing are the ones Python actually runs.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("vm3ac_ref", "tabular")
NUMERICAL = {
    "vm3ac_ref.nn",
    "vm3ac_ref.optim",
    "vm3ac_ref.distributions",
    "vm3ac_ref.flat",
    "vm3ac_ref._checks",
}
LEAVES = (
    "vm3ac_ref.config",
    "vm3ac_ref.io",
    "vm3ac_ref.records",
    "vm3ac_ref.seeding",
    "vm3ac_ref.coordination",  # the coordination metrics: numpy/scipy only (issue 22)
)
ALGORITHM_MODULES = ("vm3ac_ref.update", "vm3ac_ref.maddpg", "vm3ac_ref.maven")
PORTER = {"vm3ac_ref.golden.format", "vm3ac_ref.golden.compare", "vm3ac_ref.golden.tolerance"}
PORTER_MAY_IMPORT = PORTER | {"vm3ac_ref.io"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _imported_names(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Every dotted name that ``path`` imports, relative imports resolved."""
    is_package = path.name == "__init__.py"
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                here = name.split(".") if is_package else name.split(".")[:-1]
                here = here[: len(here) - (node.level - 1)]
                base = ".".join([*here, *([node.module] if node.module else [])])
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                names.add(sub if sub in modules else base)
    return names


def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports (a dotted name maps to its longest module)."""
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        targets = set()
        for imported in _imported_names(name, path, modules):
            while imported and imported not in modules:
                imported = imported.rpartition(".")[0]
            if imported and imported != name:
                targets.add(imported)
        graph[name] = targets
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm)."""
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


def reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for w in graph[todo.pop()]:
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return seen


GRAPH = import_graph()


def test_the_graph_reader_finds_a_circle_and_relative_imports():
    # The checker itself must be able to fail: a hand-made loop is found, a chain is not.
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []
    # and the parsed graph holds edges we know exist
    assert "vm3ac_ref.nn" in GRAPH["vm3ac_ref.losses"]
    assert "vm3ac_ref.config" in GRAPH["vm3ac_ref.algorithms"]


def test_the_package_has_no_import_circle():
    assert circles(GRAPH) == [], "import circles (each line one loop of modules)"


def test_the_numerical_floor_imports_no_rl_module():
    for name in sorted(NUMERICAL):
        assert GRAPH[name] <= NUMERICAL, f"{name} imports {sorted(GRAPH[name] - NUMERICAL)}"


@pytest.mark.parametrize("name", LEAVES)
def test_low_modules_are_leaves(name):
    allowed = NUMERICAL  # a leaf may use the shared array checks, nothing with RL in it
    assert GRAPH[name] <= allowed, f"{name} imports {sorted(GRAPH[name] - allowed)}"


def test_the_registry_sits_above_every_algorithm_and_no_algorithm_reads_it():
    below = reachable(GRAPH, "vm3ac_ref.algorithms")
    for name in ALGORITHM_MODULES:
        assert name in below
        assert "vm3ac_ref.algorithms" not in reachable(GRAPH, name)


def test_a_porters_compare_imports_nothing_of_the_algorithms():
    for name in sorted(PORTER):
        assert reachable(GRAPH, name) <= PORTER_MAY_IMPORT, name


def test_tabular_and_vm3ac_ref_never_import_each_other():
    for name, targets in GRAPH.items():
        top = name.split(".")[0]
        assert all(t.split(".")[0] == top for t in targets), (name, sorted(targets))


def test_the_parsed_graph_agrees_with_what_python_imports():
    # Import the numerical floor and the porter's modules in a fresh interpreter:
    # the package modules loaded must be exactly the ones the parsed graph reaches.
    names = sorted(NUMERICAL | PORTER)
    code = (
        "import importlib, sys, json; "
        f"[importlib.import_module(n) for n in {names!r}]; "
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
        f"{PACKAGES!r})))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True, cwd=ROOT
    ).stdout
    loaded = set(__import__("json").loads(out))
    expected = set(names)
    for name in names:
        expected |= reachable(GRAPH, name)
    parents = {n.rpartition(".")[0] for n in expected if "." in n}  # packages Python loads first
    assert loaded == expected | parents
