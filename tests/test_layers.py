"""The package's layers hold: no module imports a layer above its own (DESIGN.md §1's table).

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
#: Upward imports not yet removed, each with why it is still there (issue 29 removes them). The test fails when
#: one of them goes away, so that this list stays true.
KNOWN = {
    ("crawlies.optim.compare_report", "crawlies.render"):
        "compare's best_grid.mp4 is rendered by the harness; the renderer call belongs in crawlies/",
}


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ALLOWED else "crawlies"


def upward_imports() -> set[tuple[str, str]]:
    """(importer, imported) pairs of crawlies modules that cross a layer upward."""
    found = set()
    for folder, package in PACKAGES.items():
        for path in (ROOT / folder).rglob("*.py"):
            module = ".".join([package, *path.relative_to(ROOT / folder).with_suffix("").parts]).removesuffix(
                ".__init__")
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                names = [node.module] if isinstance(node, ast.ImportFrom) and node.module else (
                    [a.name for a in node.names] if isinstance(node, ast.Import) else [])
                for name in names:
                    if name.startswith("crawlies") and _layer(name) not in ALLOWED[_layer(module)]:
                        found.add((module, name))
    return found


def test_no_module_imports_a_layer_above_its_own():
    """Every crawlies module imports only its own layer and those below (apart from the listed exceptions)."""
    found = upward_imports()
    assert found - set(KNOWN) == set(), sorted(found - set(KNOWN))
    assert set(KNOWN) <= found, f"no longer upward (drop from KNOWN): {sorted(set(KNOWN) - found)}"


def test_the_checker_sees_an_upward_import(tmp_path, monkeypatch):
    """A planted kernels -> crawlies.evolve import is reported (the walk reads function bodies too)."""
    fake = tmp_path / "kernels"
    fake.mkdir()
    (fake / "planted.py").write_text("def f():\n    from crawlies.evolve import evolve\n")
    monkeypatch.setattr("test_layers.ROOT", tmp_path)
    monkeypatch.setattr("test_layers.PACKAGES", {"kernels": "crawlies.kernels"})
    assert upward_imports() == {("crawlies.kernels.planted", "crawlies.evolve")}
