"""The live-copy examples of docs/schema.md ("Live copy"), run as written against a live copy."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from memory import MemoryStore
from memory.live import LiveCopy
from tests.memory import synthetic

ROOT = Path(__file__).resolve().parents[2]


def block(name: str) -> str:
    doc = (ROOT / "docs" / "schema.md").read_text()
    m = re.search(rf"<!-- live:{name}:begin -->\n```python\n(.*?)```\n<!-- live:{name}:end -->", doc, re.S)
    assert m, f"the live:{name} block is missing from docs/schema.md"
    return m.group(1)


@pytest.fixture
def live_dir(tmp_path: Path) -> Path:
    with MemoryStore.open(tmp_path / "farm.duckdb") as mem:
        synthetic.fill(mem, n_runs=2)
        mem.sandbox()
        lc = LiveCopy(mem)
        lc.refresh()
        lc.close()
    return tmp_path


def run(code: str, cwd: Path) -> str:
    res = subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=120,  # noqa: S603
                         check=False)
    assert res.returncode == 0, res.stderr
    return res.stdout


def test_duckdb_example(live_dir: Path) -> None:
    out = run(block("duckdb") + "\nprint('curve rows', len(curve))\n", live_dir)
    assert "C1" in out and "reduced" in out and "curve rows 120" in out


def test_pandas_example(live_dir: Path) -> None:
    out = run(block("pandas"), live_dir)
    assert "C1/src/default/0" in out or "run_id" in out
