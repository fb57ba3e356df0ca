"""docs/api.md "## Bounds reducer": its examples run and print what the doc says."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

from memory import MemoryStore
from tests.memory.synthetic import fill

DOC = (Path(__file__).resolve().parents[2] / "docs" / "api.md").read_text()
SECTION = DOC.split("## Bounds reducer", 1)[1].split("\n## ", 1)[0]


def test_synthetic_example_prints_the_documented_output() -> None:
    code, memory_code = re.findall(r"```python\n(.*?)```", SECTION, flags=re.S)
    (expected,) = re.findall(r"```text\n(.*?)```", SECTION, flags=re.S)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(compile(code, "docs/api.md", "exec"), {})
    assert buf.getvalue() == expected


def test_memory_example_runs(tmp_path: Path) -> None:
    _, memory_code = re.findall(r"```python\n(.*?)```", SECTION, flags=re.S)
    db_path = tmp_path / "farm.duckdb"
    with MemoryStore.open(db_path) as m:
        fill(m, object_name="elbow_a", n_runs=2, conditions=("default",))
    ns: dict[str, object] = {"db_path": db_path}
    exec(compile(memory_code, "docs/api.md", "exec"), ns)
    with MemoryStore.open(db_path, read_only=True) as m:
        rec = m.latest_reduced_bounds("elbow_a")
    assert rec is not None and rec.bounds_id == ns["bounds_id"] and rec.n_total == 60
