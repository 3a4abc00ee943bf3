"""Package boundaries (docs/architecture.md): who may import whom, checked on the real import graph.

``flightcore`` holds the contracts; ``sitl`` and ``companion`` depend on it and never on each other; ``mission``
and ``labtools`` sit on top. The companion's entry point is imported in a fresh interpreter and ``sys.modules`` is
read afterwards, so an import three modules deep counts as much as a direct one.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

PACKAGES = ("flightcore", "sitl", "companion", "mission", "labtools")
MAY_IMPORT = {
    "flightcore": set(),
    "sitl": {"flightcore"},
    "companion": {"flightcore"},
    "labtools": {"flightcore", "sitl"},
    "mission": {"flightcore", "sitl", "companion", "labtools"},
}
"""Top-level package -> the project packages it may import (anything else of ours is a wall crossed)."""
MAX_MODULE_LINES = 400
LONG_MODULE_REASON = "Long module:"
"""A module over MAX_MODULE_LINES says why in its docstring, starting with this."""


def _loaded_after_import(module: str) -> list[str]:
    code = f"import json, sys; import {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


@pytest.mark.parametrize("entry", ["companion.__main__", "companion.daemon", "companion.pipeline"])
def test_companion_loads_no_simulator_module(entry: str) -> None:
    loaded = _loaded_after_import(entry)
    ours = sorted({m.split(".")[0] for m in loaded} & set(PACKAGES))
    assert ours == ["companion", "flightcore"], f"{entry} pulls in {ours}"


def test_sitl_loads_no_companion_module() -> None:
    loaded = _loaded_after_import("sitl.__main__")
    assert not [m for m in loaded if m.split(".")[0] in {"companion", "mission", "labtools"}]


def _imports_of(path: Path) -> set[str]:
    mods: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            mods.add(node.module)
    return mods


def _package_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {p: set() for p in PACKAGES}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            for mod in _imports_of(path):
                top = mod.split(".")[0]
                if top in graph and top != pkg:
                    graph[pkg].add(top)
    return graph


def test_packages_import_only_what_they_may() -> None:
    graph = _package_graph()
    for pkg, deps in graph.items():
        assert deps <= MAY_IMPORT[pkg], f"{pkg} imports {sorted(deps - MAY_IMPORT[pkg])}"


def test_no_cycle_between_top_level_packages() -> None:
    graph = _package_graph()
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            assert state.get(nxt) != 1, f"import cycle: {' -> '.join([*path, node, nxt])}"
            if nxt not in state:
                visit(nxt, [*path, node])
        state[node] = 2

    for pkg in PACKAGES:
        if pkg not in state:
            visit(pkg, [])


def test_long_modules_say_why() -> None:
    long = []
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            text = path.read_text()
            if text.count("\n") > MAX_MODULE_LINES:
                doc = ast.get_docstring(ast.parse(text)) or ""
                if LONG_MODULE_REASON not in doc:
                    long.append(f"{path.relative_to(ROOT)} ({text.count(chr(10))} lines)")
    assert not long, f"over {MAX_MODULE_LINES} lines without a reason: {long}"
