"""The import rules of docs/architecture.md, enforced two ways.

Statically: no module of a package names a forbidden package in any import statement, even a
lazy one inside a function. Dynamically: importing every module of the package in a fresh
interpreter loads none of the forbidden libraries (this catches transitive imports).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package -> top-level names it must never import (directly or lazily)
RULES: dict[str, set[str]] = {
    "shared": {"coordinator", "worker", "memory", "bofarm", "torch", "duckdb", "pybullet"},
    "worker": {"coordinator", "memory", "bofarm", "torch", "duckdb"},
    "memory": {"coordinator", "worker", "bofarm", "zenoh", "pybullet", "torch"},
}


def _modules(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg).rglob("*.py"))


def _imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("pkg", sorted(RULES))
def test_static_import_rules(pkg: str) -> None:
    violations = []
    for path in _modules(pkg):
        bad = _imported_roots(path) & RULES[pkg]
        if bad:
            violations.append(f"{path.relative_to(ROOT)} imports {sorted(bad)}")
    assert not violations, "import rule broken:\n" + "\n".join(violations)


def _module_names(pkg: str) -> list[str]:
    names = []
    for path in _modules(pkg):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if parts[-1] == "__main__":
            continue
        names.append(".".join(parts))
    return names


@pytest.mark.parametrize("pkg", sorted(RULES))
def test_dynamic_import_rules(pkg: str) -> None:
    forbidden = sorted(RULES[pkg] & {"torch", "duckdb", "pybullet", "zenoh"})
    code = (
        "import importlib, json, sys\n"
        f"for m in {_module_names(pkg)!r}:\n"
        "    importlib.import_module(m)\n"
        f"print(json.dumps(sorted(n for n in {forbidden!r} if n in sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert loaded == [], f"importing {pkg} loaded {loaded}"


def test_rule_checker_catches_a_violation(tmp_path: Path) -> None:
    bad = tmp_path / "m.py"
    bad.write_text("def f():\n    import torch\n    from duckdb import connect\n")
    assert {"torch", "duckdb"} <= _imported_roots(bad)
