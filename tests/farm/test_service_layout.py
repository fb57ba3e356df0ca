"""The layout of the ``coordinator.service`` package (docs/service.md, "Layout"): at run time its
modules import each other in one direction only (imports under ``if TYPE_CHECKING:``, for type
hints, are free), and the package keeps exporting the names the rest of the project imports
from it."""

from __future__ import annotations

import ast
from pathlib import Path

import coordinator.service as service

PKG = Path(service.__file__).resolve().parent

# module -> the sibling modules it may import at run time (directly or lazily)
ALLOWED: dict[str, set[str]] = {
    "objects": set(),
    "recording": set(),
    "proposals": set(),
    "setup": {"objects"},
    "control": {"recording"},
    "loop": {"control", "objects", "proposals", "recording", "setup"},
    "process": {"control", "loop", "objects", "setup"},
}


def _siblings(path: Path) -> tuple[set[str], set[str]]:
    """Sibling modules imported at run time, and under ``if TYPE_CHECKING:`` only."""
    tree = ast.parse(path.read_text())
    typing_only: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            typing_only.update(id(n) for n in ast.walk(node))
    runtime, typing = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("coordinator.service."):
            (typing if id(node) in typing_only else runtime).add(node.module.split(".")[2])
    return runtime, typing


def test_modules_import_each_other_one_way() -> None:
    found = {p.stem for p in PKG.glob("*.py")} - {"__init__"}
    assert found == set(ALLOWED), "a module was added or removed: update ALLOWED and docs/service.md"
    for name in ALLOWED:
        runtime, _ = _siblings(PKG / f"{name}.py")
        assert runtime <= ALLOWED[name], f"{name} imports {sorted(runtime - ALLOWED[name])} at run time"
    # ALLOWED itself has no cycle: every module comes after all it imports
    done: list[str] = []
    while len(done) < len(ALLOWED):
        ready = [m for m in ALLOWED if m not in done and ALLOWED[m] <= set(done)]
        assert ready, f"import cycle among {sorted(set(ALLOWED) - set(done))}"
        done += ready


def test_public_names_are_exported() -> None:
    for name in (
        "Coordinator", "CoordinatorConfig", "CoordinatorService", "ControlItem", "MemoryMetaLearner",
        "MetaLearner", "ObjectResolver", "default_bo_factory", "default_bo_restore", "remember_objects",
    ):
        assert name in service.__all__ and getattr(service, name) is not None
    assert service.Coordinator.__module__ == "coordinator.service.loop"
    assert service.CoordinatorService.__module__ == "coordinator.service.process"
