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


TRANSFER = DOC.split("## Transfer BO", 1)[1].split("\n## ", 1)[0]


def test_transfer_example_runs_and_trusts_the_sibling() -> None:
    """docs/api.md "## Transfer BO": the example runs, ends near the optimum, trusts the sibling
    over the stranger, and prints the lines the doc shows (values are checked as claims, not
    digit for digit: they move whenever the BO engine's numerics do)."""
    (code,) = re.findall(r"```python\n(.*?)```", TRANSFER, flags=re.S)
    (shown,) = re.findall(r"```text\n(.*?)```", TRANSFER, flags=re.S)
    buf = io.StringIO()
    ns: dict[str, object] = {}
    with contextlib.redirect_stdout(buf):
        exec(compile(code, "docs/api.md", "exec"), ns)
    run = ns["run"]
    best = run.result.best_params  # type: ignore[attr-defined]
    assert (best["x"] - 0.5) ** 2 / 0.1 + (best["y"] - 3.0) ** 2 / 0.3 < 0.5  # p > 0.95·e^-0.5
    trust = run.trust  # type: ignore[attr-defined]
    sib = sum(t["weights"]["sibling"] for t in trust) / len(trust)
    stranger = sum(t["weights"]["stranger"] for t in trust) / len(trust)
    assert sib > 0.1 > stranger
    lines = buf.getvalue().splitlines()
    assert len(lines) == 3 + len(trust) and all(line.startswith(("infill", "final")) for line in lines[3:])
    shown_lines = [s for s in shown.splitlines() if s != "..."]
    assert [s.split(":")[0] for s in lines[:3]] == [s.split(":")[0] for s in shown_lines[:3]]
