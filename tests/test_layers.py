"""Imports only downwards: every module of navmem stands on a floor and imports nothing above it.

The walk reads every ``import`` and ``from ... import`` in every file under ``src/navmem`` with
``ast`` -- at module level, inside functions (lazy imports), under ``if TYPE_CHECKING:`` -- so a
type-only or lazy import counts as much as an eager one: each is a dependency a reader must
follow, and each can close a cycle. Relative imports are resolved against the importing module.

``FLOORS`` is the rule itself; ``docs/design.md`` quotes it. A module's floor is that of the
longest entry that names it or a package above it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

# floor -> the modules and packages standing on it (a package covers its submodules). A module may
# import its own floor and those below; packages on one floor may import each other one way only
# (the cycle tests). The worker engine stands beside data/: data generation runs on it, as
# evaluation does, and it needs nothing above sim/.
FLOORS: dict[int, tuple[str, ...]] = {
    1: ("navmem", "navmem.errors", "navmem.files", "navmem.jsonfile", "navmem.config"),
    2: ("navmem.scene",),
    3: ("navmem.episode",),
    4: ("navmem.sim",),
    5: ("navmem.tasks",),
    6: ("navmem.policies",),
    7: ("navmem.agents", "navmem.client"),
    8: ("navmem.data", "navmem.workers"),
    9: ("navmem.interop",),
    10: ("navmem.eval", "navmem.train", "navmem.serve", "navmem.bench"),
    11: ("navmem.cli", "navmem.envs"),
}

_FLOOR_OF = {name: floor for floor, names in FLOORS.items() for name in names}


def module_name(path: Path) -> str:
    """The dotted name of a source file (a package's ``__init__.py`` names the package)."""
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    """Every navmem module by dotted name."""
    return {module_name(p): p for p in sorted((SRC / "navmem").rglob("*.py"))}


def floor_of(name: str) -> int | None:
    """The floor of a module: that of the longest FLOORS entry equal to it or a package above it.

    ``navmem`` stands for its own ``__init__`` only, so a new top-level module must be placed.
    """
    parts = name.split(".")
    for n in range(len(parts), 1, -1):
        floor = _FLOOR_OF.get(".".join(parts[:n]))
        if floor is not None:
            return floor
    return _FLOOR_OF.get(name)  # "navmem" itself: its __init__, not every module below it


def imported_modules(name: str, path: Path, known: set[str]) -> set[str]:
    """The navmem modules a file imports, anywhere in it, relative imports resolved.

    ``from pkg import x`` counts as an import of ``pkg.x`` where that is a module, else of ``pkg``.
    """
    is_package = path.name == "__init__.py"
    package = name if is_package else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                if node.level > 1:
                    base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                found.add(sub if sub in known else target)
    result = set()
    for target in found:
        if not (target == "navmem" or target.startswith("navmem.")):
            continue
        # the longest known module the dotted name starts with (``navmem.a.b.func`` -> ``navmem.a.b``)
        parts = target.split(".")
        for n in range(len(parts), 0, -1):
            candidate = ".".join(parts[:n])
            if candidate in known:
                if candidate != name:
                    result.add(candidate)
                break
    return result


def import_graph() -> dict[str, set[str]]:
    """Module -> the navmem modules it imports (lazy and type-only imports included)."""
    mods = modules()
    known = set(mods)
    return {name: imported_modules(name, path, known) for name, path in mods.items()}


def package_of(name: str) -> str:
    """The top-level part of navmem a module belongs to (``navmem.sim.env`` -> ``navmem.sim``)."""
    return ".".join(name.split(".")[:2])


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of a directed graph as a closed list of nodes, or None when it has none."""
    white, grey, black = 0, 1, 2
    colour = dict.fromkeys(graph, white)
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        colour[node] = grey
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if colour.get(nxt, black) == grey:
                return stack[stack.index(nxt):] + [nxt]
            if colour.get(nxt) == white:
                cycle = visit(nxt)
                if cycle:
                    return cycle
        stack.pop()
        colour[node] = black
        return None

    for node in sorted(graph):
        if colour[node] == white:
            cycle = visit(node)
            if cycle:
                return cycle
    return None


def test_every_module_has_a_floor():
    unplaced = sorted(name for name in modules() if floor_of(name) is None)
    assert not unplaced, "modules on no floor (add them to FLOORS):\n" + "\n".join(unplaced)


def test_imports_only_downwards():
    offenders = []
    for name, targets in sorted(import_graph().items()):
        low = floor_of(name)
        for target in sorted(targets):
            high = floor_of(target)
            if low is not None and high is not None and high > low:
                offenders.append(f"{name} -> {target} (floor {low} -> {high})")
    assert not offenders, f"{len(offenders)} upward imports:\n" + "\n".join(offenders)


def test_no_cycle_between_packages():
    graph: dict[str, set[str]] = {}
    for name, targets in import_graph().items():
        edges = graph.setdefault(package_of(name), set())
        edges.update(package_of(t) for t in targets if package_of(t) != package_of(name))
    cycle = find_cycle(graph)
    assert cycle is None, "cycle between packages: " + " -> ".join(cycle)


def test_no_cycle_between_modules():
    cycle = find_cycle(import_graph())
    assert cycle is None, "cycle between modules: " + " -> ".join(cycle)


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("from . import b", {"navmem.p.b"}),
        ("from .b import f", {"navmem.p.b"}),
        ("from .. import errors", {"navmem.errors"}),
        ("def f():\n    import navmem.q.c\n", {"navmem.q.c"}),
        ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from navmem.q import c\n",
         {"navmem.q.c"}),
        ("from navmem.q import Thing", {"navmem.q"}),
    ],
)
def test_the_walk_sees_every_kind_of_import(tmp_path, source, expected):
    path = tmp_path / "a.py"
    path.write_text(source)
    known = {"navmem", "navmem.errors", "navmem.p", "navmem.p.a", "navmem.p.b", "navmem.q", "navmem.q.c"}
    assert imported_modules("navmem.p.a", path, known) == expected


def test_find_cycle_finds_one_and_only_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
