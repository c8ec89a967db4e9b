"""The package's layers hold: no module imports a layer above its own (DESIGN.md §1's table), and no two
modules import each other.

creatures/ (specs, files, motion analysis) is the bottom; kernels/ may import creatures/; optim/ kernels/ and
creatures/; render/ creatures/; the crawlies/ facade and CLI everything. Imports inside functions count too:
they load the same code, just later.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"crawlies": "crawlies", "creatures": "crawlies.creatures", "kernels": "crawlies.kernels",
            "optim": "crawlies.optim", "render": "crawlies.render"}
ALLOWED = {"creatures": {"creatures"}, "kernels": {"kernels", "creatures"}, "optim": {"optim", "kernels", "creatures"},
           "render": {"render", "creatures"}, "crawlies": {"crawlies", "creatures", "kernels", "optim", "render"}}
#: Upward imports not yet removed, each with why it is still there. The test fails when one of them goes away,
#: so that this list stays true. (Empty: the last, compare's best-grid video, is rendered by crawlies.comparison.)
KNOWN: dict[tuple[str, str], str] = {}


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ALLOWED else "crawlies"


def import_edges() -> set[tuple[str, str]]:
    """(importer, imported) pairs of crawlies modules, imports inside functions included."""
    edges = set()
    for folder, package in PACKAGES.items():
        for path in (ROOT / folder).rglob("*.py"):
            module = ".".join([package, *path.relative_to(ROOT / folder).with_suffix("").parts]).removesuffix(
                ".__init__")
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                names = [node.module] if isinstance(node, ast.ImportFrom) and node.module else (
                    [a.name for a in node.names] if isinstance(node, ast.Import) else [])
                edges |= {(module, name) for name in names if name.startswith("crawlies")}
    return edges


def upward_imports() -> set[tuple[str, str]]:
    """(importer, imported) pairs of crawlies modules that cross a layer upward."""
    return {(a, b) for a, b in import_edges() if _layer(b) not in ALLOWED[_layer(a)]}


def import_cycles() -> list[list[str]]:
    """Cycles among the package's modules, leaving out the package facades (``__init__``: they re-export their
    own modules by design); each cycle once, as the list of its modules."""
    facades = {"crawlies", *(f"crawlies.{p}" for p in ALLOWED if p != "crawlies")}
    graph: dict[str, set[str]] = {}
    for a, b in import_edges():
        if a not in facades and b not in facades and a != b:
            graph.setdefault(a, set()).add(b)
    cycles, seen = [], set()
    for start in sorted(graph):
        stack = [(start, [start])]
        while stack:
            node, path = stack.pop()
            for nxt in sorted(graph.get(node, ())):
                if nxt == start and frozenset(path) not in seen:
                    seen.add(frozenset(path))
                    cycles.append(path)
                elif nxt not in path and nxt > start:
                    stack.append((nxt, [*path, nxt]))
    return cycles


def test_no_module_imports_a_layer_above_its_own():
    """Every crawlies module imports only its own layer and those below (apart from any listed exception)."""
    found = upward_imports()
    assert found - set(KNOWN) == set(), sorted(found - set(KNOWN))
    assert set(KNOWN) <= found, f"no longer upward (drop from KNOWN): {sorted(set(KNOWN) - found)}"


def test_no_import_cycles():
    """No module imports (directly or through others) a module that imports it back."""
    assert import_cycles() == []


def test_the_checker_sees_an_upward_import(tmp_path, monkeypatch):
    """A planted kernels -> crawlies.evolve import is reported (the walk reads function bodies too)."""
    fake = tmp_path / "kernels"
    fake.mkdir()
    (fake / "planted.py").write_text("def f():\n    from crawlies.evolve import evolve\n")
    monkeypatch.setattr("test_layers.ROOT", tmp_path)
    monkeypatch.setattr("test_layers.PACKAGES", {"kernels": "crawlies.kernels"})
    assert upward_imports() == {("crawlies.kernels.planted", "crawlies.evolve")}


def test_the_checker_sees_a_cycle(tmp_path, monkeypatch):
    """Two modules importing each other (one inside a function) are a cycle."""
    fake = tmp_path / "creatures"
    fake.mkdir()
    (fake / "a.py").write_text("from crawlies.creatures.b import x\n")
    (fake / "b.py").write_text("def x():\n    from crawlies.creatures.a import y\n")
    monkeypatch.setattr("test_layers.ROOT", tmp_path)
    monkeypatch.setattr("test_layers.PACKAGES", {"creatures": "crawlies.creatures"})
    assert import_cycles() == [["crawlies.creatures.a", "crawlies.creatures.b"]]
