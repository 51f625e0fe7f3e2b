"""The floors of the package (README, "How it is built"): imports only point downward.

Every module's imports are read with `ast` (function-local ones included) and each
first-party import is checked against the floor it lands on. Also: no cycle between
floors, none between files, and nothing imports the thin re-exports kept for users.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parents[1]
#: folder at the repository's top → the package it installs as (pyproject's package-dir)
PACKAGES = {"cosim": "cosim", "vehicles": "cosim.vehicles", "radio": "cosim.radio",
            "scenarios": "cosim.scenarios"}  # fmt: skip
#: floor → the floors it may import (besides itself); the README lists the same table
_BASE = {"cosim.core", "cosim.mavlink", "cosim.swarm"}
FLOORS: dict[str, set[str]] = {
    "cosim.core": set(),
    "cosim.mavlink": {"cosim.core"},
    "cosim.swarm": {"cosim.core"},
    "cosim.scenarios": {"cosim.core"},
    "cosim.vehicles": _BASE,
    "cosim.radio": _BASE,
    "cosim.sim": _BASE | {"cosim.vehicles", "cosim.radio"},
    "cosim.live": _BASE | {"cosim.vehicles", "cosim.radio", "cosim.sim"},
    "cosim.observe": _BASE | {"cosim.scenarios"},
    "cosim.app": _BASE
    | {"cosim.vehicles", "cosim.radio", "cosim.scenarios", "cosim.sim", "cosim.live",
       "cosim.observe"},
}
#: thin re-exports for users (`cosim.params.Params`, …): outside the floors, imported by none
FACADE = {"cosim", "cosim.__main__", "cosim.params", "cosim.flocking", "cosim.matching",
          "cosim.metrics", "cosim.cli", "cosim.sweep", "cosim.testing"}  # fmt: skip


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    parts[0] = PACKAGES[parts[0]]
    return ".".join(parts)


def modules() -> dict[str, Path]:
    """Every first-party module of the shipped packages."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out[module_name(path)] = path
    return out


def test_pyproject_lists_every_package():
    """The installed distribution holds every package of the tree, under its cosim name."""
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = {module_name(p.parent) for p in modules().values() if p.name == "__init__.py"}
    assert set(cfg["packages"]) == found
    assert cfg["package-dir"] == {v: k for k, v in PACKAGES.items() if k != v}


def test_no_generic_top_level_name_is_imported():
    """The code imports radio/vehicles/scenarios by their cosim names only."""
    old = [
        f"{name} imports {dst}"
        for name, path in modules().items()
        for dst in _raw_imports(path)
        if dst.split(".")[0] in ("radio", "vehicles", "scenarios")
    ]
    assert old == []


def _raw_imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            found.add(node.module)
    return found


def imports_of(path: Path, name: str) -> set[str]:
    """First-party modules a file imports (absolute and relative, anywhere in the file)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    known = modules()
    return {m for m in found if m in known and m != name}


def floor_of(name: str) -> str | None:
    """The floor a module belongs to (None for the façade)."""
    if name in FACADE:
        return None
    best = max((f for f in FLOORS if name == f or name.startswith(f + ".")), key=len, default="")
    if not best:
        raise AssertionError(f"module {name} belongs to no floor: add it to FLOORS or FACADE")
    return best


def import_graph() -> nx.DiGraph:
    g = nx.DiGraph()
    for name, path in modules().items():
        g.add_node(name)
        for target in imports_of(path, name):
            g.add_edge(name, target)
    return g


GRAPH = import_graph()


def test_every_module_sits_on_a_floor():
    for name in GRAPH:
        floor_of(name)  # raises for a module outside the table


@pytest.mark.parametrize("floor", FLOORS)
def test_imports_point_only_downward(floor):
    wrong = []
    for src, dst in GRAPH.edges:
        if floor_of(src) != floor:
            continue
        target = floor_of(dst)
        if target is None:
            wrong.append(f"{src} imports the re-export {dst}")
        elif target != floor and target not in FLOORS[floor]:
            wrong.append(f"{src} imports {dst} (floor {target})")
    assert not wrong, "\n".join(wrong)


def test_no_cycle_between_floors():
    floors = nx.DiGraph()
    floors.add_nodes_from(FLOORS)
    for src, dst in GRAPH.edges:
        a, b = floor_of(src), floor_of(dst)
        if a and b and a != b:
            floors.add_edge(a, b)
    assert list(nx.simple_cycles(floors)) == []


def test_no_cycle_between_files():
    cycles = [c for c in nx.strongly_connected_components(GRAPH) if len(c) > 1]
    assert cycles == []


def test_the_check_sees_a_wrong_import(tmp_path):
    """The walker finds an upward import where one is written (the test can fail)."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from cosim.app.cli import main\n    import cosim.sim.engine\n")
    found = imports_of(bad, "cosim.swarm.bad")
    assert {"cosim.app.cli", "cosim.sim.engine"} <= found
    assert floor_of("cosim.app.cli") not in FLOORS["cosim.swarm"]


def test_user_facing_reexports_are_the_production_functions():
    """The import paths users know stay, and run the one production implementation."""
    import cosim.flocking
    import cosim.matching
    import cosim.metrics
    import cosim.params
    from cosim.core.params import Params
    from cosim.swarm import law, matching, metrics

    assert cosim.params.Params is Params
    assert cosim.flocking.control_input is law.control_input
    assert cosim.flocking.link_strength is law.link_strength
    assert cosim.metrics.fiedler_value is metrics.fiedler_value
    assert cosim.metrics.information_penetration is metrics.information_penetration
    assert cosim.matching.match is matching.match
