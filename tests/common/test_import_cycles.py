"""No import circles in any package: the module import graph, read from the source with :mod:`ast`.

Every import counts, wherever it stands: at module level, inside a function (a lazy import) or under
``if TYPE_CHECKING:`` (a circle a type checker must untangle is still a circle for the reader). An edge
goes to the module an import names: ``from progvlm.cloud import outcomes`` is an edge to
``progvlm.cloud.outcomes``, ``from progvlm.cloud import Planner`` one to the package ``progvlm.cloud``.
A parent package's ``__init__`` is not an implied edge: every submodule import runs it, so counting it
would make each re-exporting ``__init__`` a circle.
"""

from __future__ import annotations

import ast
import graphlib
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = {name: REPO / folder
            for name, folder in tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"].items()}
"""Every top-level package the project installs (``progvlm.<name>`` -> its folder)."""


def modules(packages: dict[str, Path]) -> dict[str, Path]:
    """Every module of ``packages``: dotted name -> file (a package is its ``__init__.py``)."""
    out: dict[str, Path] = {}
    for name, root in packages.items():
        for path in sorted(root.rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join((name, *parts))] = path
    return out


def _resolve(name: str, known: dict[str, Path]) -> str | None:
    """The longest known module that ``name`` is or lies inside (``a.b.C`` -> ``a.b``)."""
    while name:
        if name in known:
            return name
        name = name.rpartition(".")[0]
    return None


def import_graph(packages: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the modules of ``packages`` it imports."""
    known = modules(packages)
    graph: dict[str, set[str]] = {m: set() for m in known}
    for mod, path in known.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = mod.split(".")
                    anchor = anchor[: len(anchor) - node.level + (1 if is_pkg else 0)]
                    base = ".".join([*anchor, base] if base else anchor)
                targets = [f"{base}.{a.name}" for a in node.names]
            for t in targets:
                dep = _resolve(t, known)
                if dep is not None and dep != mod:
                    graph[mod].add(dep)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle as ``[a, b, ..., a]``, or None."""
    try:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as exc:
        cycle: list[str] = list(reversed(exc.args[1]))  # graphlib lists it against the import direction
        return cycle
    return None


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Import circles until none is left, each found after cutting one edge of the ones before."""
    graph = {m: set(deps) for m, deps in graph.items()}
    out: list[list[str]] = []
    while (cycle := find_cycle(graph)) is not None:
        out.append(cycle)
        graph[cycle[0]].discard(cycle[1])
    return out


def test_no_package_has_an_import_cycle() -> None:
    assert {"progvlm.common", "progvlm.edge", "progvlm.cloud", "progvlm.sim"} <= set(PACKAGES)
    graph = import_graph(PACKAGES)
    assert len(graph) > 50, f"found only {len(graph)} modules under {REPO}"
    cycles = find_cycles(graph)
    assert not cycles, "import circles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_graph_sees_lazy_type_checking_and_relative_imports(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from pkg.a import A\n")
    (pkg / "a.py").write_text("class A:\n    def b(self):\n        from pkg import b\n        return b\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .c import C\n")
    (pkg / "c.py").write_text("import pkg.a\n")
    graph = import_graph({"pkg": pkg})
    assert graph == {"pkg": {"pkg.a"}, "pkg.a": {"pkg.b"}, "pkg.b": {"pkg.c"}, "pkg.c": {"pkg.a"}}
    cycle = find_cycle(graph)
    assert cycle is not None and cycle[0] == cycle[-1] and set(cycle) == {"pkg.a", "pkg.b", "pkg.c"}
    (pkg / "c.py").write_text("import json\n")
    assert find_cycle(import_graph({"pkg": pkg})) is None


@pytest.mark.parametrize(("importer", "imported"), [("progvlm.cloud.planner", "progvlm.cloud.goals"),
                                                    ("progvlm.cloud.vlm.faults", "progvlm.cloud.vlm.base")])
def test_the_graph_holds_known_edges(importer: str, imported: str) -> None:
    assert imported in import_graph(PACKAGES)[importer]
