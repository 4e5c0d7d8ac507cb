"""The house rules of the tree, checked from the sources' import statements (no import is executed):

- plant/ and tcu_stub/ are ECUs: they import only the contract (dbc/), never each other or hil/;
- dbc/ imports nothing of the project but itself;
- the bus layer (hil/can/) imports no model;
- no module-level import cycle between the project's modules (a cycle makes the import order matter, and
  mypyc compiles a cycle as one unit).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dbc", "plant", "tcu_stub", "hil")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, top_level_only: bool) -> set[str]:
    """The project modules `path` imports (top_level_only: at module level, not inside functions)."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    if top_level_only:  # an `if TYPE_CHECKING:` block still counts: mypy and mypyc read it
        nodes = [n for stmt in tree.body for n in ([stmt] + (stmt.body if isinstance(stmt, ast.If) else []))]
    found: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return {m for m in found if m.split(".")[0] in PACKAGES}


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The module a dotted import name refers to (`pkg.mod.Name` -> `pkg.mod`)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


@pytest.mark.parametrize(
    "package, allowed",
    [("plant", {"plant", "dbc"}), ("tcu_stub", {"tcu_stub", "dbc"}), ("dbc", {"dbc"})],
)
def test_an_ecu_imports_only_the_contract(package, allowed):
    bad = {
        f"{mod} imports {imp}"
        for mod, path in MODULES.items()
        if mod.split(".")[0] == package
        for imp in _imports(path, top_level_only=False)
        if imp.split(".")[0] not in allowed
    }
    assert not bad, sorted(bad)


def test_the_bus_layer_imports_no_model():
    bad = {
        f"{mod} imports {imp}"
        for mod, path in MODULES.items()
        if mod.startswith("hil.can")
        for imp in _imports(path, top_level_only=False)
        if imp.split(".")[0] in ("plant", "tcu_stub")
    }
    assert not bad, sorted(bad)


def test_no_module_level_import_cycle():
    graph = {
        mod: {r for imp in _imports(path, top_level_only=True) if (r := _resolve(imp)) and r != mod}
        for mod, path in MODULES.items()
    }
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    cycles: list[list[str]] = []

    def visit(mod: str, path: list[str]) -> None:
        state[mod] = 1
        for nxt in sorted(graph.get(mod, ())):
            if state.get(nxt) == 1:
                cycles.append(path[path.index(nxt) :] + [nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[mod] = 2

    for mod in sorted(graph):
        if mod not in state:
            visit(mod, [mod])
    # a package's __init__ importing its own submodule is not a cycle of rooms
    cycles = [c for c in cycles if not all(m.startswith(c[0]) or c[0].startswith(m) for m in c)]
    assert not cycles, [" -> ".join(c) for c in cycles]


def test_the_checks_see_the_tree():
    """The rules above read real modules: the graph has the packages and a known import edge in it."""
    assert {"plant.model", "tcu_stub.tcu", "hil.can.virtual_hub", "dbc.values"} <= set(MODULES)
    assert "dbc.values" in {_resolve(i) for i in _imports(MODULES["plant.faults"], top_level_only=True)}
