"""docs/schema.md stays true: every column is documented, every example query runs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from coordinator.meta.bounds import reduce_bounds_for_object
from memory import MemoryStore
from memory.schema import TABLES, VIEWS
from tests.memory.synthetic import fill

DOC = (Path(__file__).resolve().parents[2] / "docs" / "schema.md").read_text()


def _examples() -> list[str]:
    section = DOC.split("## Example queries", 1)[1]
    return re.findall(r"```sql\n(.*?)```", section, flags=re.S)


@pytest.fixture(scope="module")
def filled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("doc") / "m.duckdb"
    with MemoryStore.open(path) as m:
        fill(m, object_name="elbow_a", campaign_id="paper-repro", n_runs=2, fail_every=9)
        r = reduce_bounds_for_object(m, "elbow_a", rng=0, nrepl=200)
        m.put_reduced_bounds(r.to_record())
    return path


def test_every_table_column_and_view_is_documented(tmp_path: Path) -> None:
    with MemoryStore.open(tmp_path / "m.duckdb") as m:
        for table in TABLES:
            section = DOC.split(f"### `{table}`", 1)
            assert len(section) == 2, f"docs/schema.md has no section for table {table}"
            body = section[1].split("\n### ", 1)[0]
            _, cols, _ = m.query(
                f"SELECT column_name FROM information_schema.columns WHERE table_name = '{table}'")
            for (col,) in cols:
                documented = f"`{col}`" in body or (re.fullmatch(r"p\d", col) and "`p1` … `p9`" in body)
                assert documented, f"column {table}.{col} is not documented"
        for view in VIEWS:
            assert f"| `{view}` |" in DOC, f"view {view} is not documented"


def test_example_queries_run_and_answer(filled: Path) -> None:
    examples = _examples()
    assert len(examples) == 6
    with MemoryStore.open(filled, read_only=True) as m:
        results = [m.query(sql) for sql in examples]
    best, finals, summary, curve, failures, bounds = results
    assert len(best[1]) == 1 and best[0][3:] == [f"p{i}" for i in range(1, 10)]
    assert best[1][0][2] == max(r[3] for r in finals[1])  # the best final mean of all runs
    assert len(finals[1]) == 4 and {r[0] for r in finals[1]} == {"default", "reduced"}
    assert all(len(r[4]) == 5 for r in finals[1])
    assert [r[0] for r in summary[1]] == ["default", "reduced"] and all(r[1] == 2 for r in summary[1])
    scored = [r for r in curve[1]]
    assert len(scored) == 30 - 3  # 3 failures (every 9th) are not on the curve
    bsf = [r[3] for r in scored]
    assert bsf == sorted(bsf) and bsf[-1] == max(r[2] for r in scored)
    assert failures[1] == [("w1", "failed", "physics blew up", 4 * 3)]
    assert len(bounds[1]) == 9 and {r[1] for r in bounds[1]} == {f"p{i}" for i in range(1, 10)}
    p1 = next(r for r in bounds[1] if r[1] == "p1")
    assert p1[3] == "raise-lower" and p1[4][1] == 20.0
