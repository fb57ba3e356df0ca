"""``farm export`` and ``farm bounds`` through Typer's CliRunner, on real memory files."""

from __future__ import annotations

import json
from pathlib import Path

import duckdb
import pytest
from typer.testing import CliRunner

from bofarm.cli import app
from memory import MemoryStore
from tests.memory.synthetic import fill

runner = CliRunner()


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "farm.duckdb"
    with MemoryStore.open(path) as m:
        fill(m, n_runs=2, conditions=("default", "reduced"))
    return path


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_export_views_and_tables(db: Path, tmp_path: Path, fmt: str) -> None:
    out = tmp_path / f"fs.{fmt}"
    res = runner.invoke(app, ["export", "final_scores", "--db", str(db), "--out", str(out), "--format", fmt])
    assert res.exit_code == 0, res.output
    assert "wrote 4 rows" in res.output
    reader = "read_parquet" if fmt == "parquet" else "read_csv_auto"
    con = duckdb.connect()
    rows = con.execute(f"SELECT condition, count(*) FROM {reader}(?) GROUP BY 1 ORDER BY 1", [str(out)]).fetchall()
    assert rows == [("default", 2), ("reduced", 2)]
    out2 = tmp_path / f"ep.{fmt}"
    res = runner.invoke(app, ["export", "episodic", "--db", str(db), "-o", str(out2), "-f", fmt])
    assert res.exit_code == 0 and "wrote 140 rows" in res.output
    assert con.execute(f"SELECT count(*), sum(p1 IS NOT NULL::INT) FROM {reader}(?)", [str(out2)]).fetchall() == [(140, 140)]


def test_export_refusals(db: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["export", "no_such_view", "--db", str(db), "--out", str(tmp_path / "x.parquet")])
    assert res.exit_code == 2 and "no table or view 'no_such_view'" in res.output
    target = tmp_path / "keep.csv"
    target.write_text("precious")
    res = runner.invoke(app, ["export", "runs", "--db", str(db), "--out", str(target), "-f", "csv"])
    assert res.exit_code == 2 and "exists" in res.output and target.read_text() == "precious"
    res = runner.invoke(app, ["export", "runs", "--db", str(db), "--out", str(target), "-f", "csv", "--force"])
    assert res.exit_code == 0 and target.read_text().startswith("run_id")
    res = runner.invoke(app, ["export", "runs", "--db", str(tmp_path / "missing.duckdb"), "--out", str(tmp_path / "y")])
    assert res.exit_code == 2 and "does not exist" in res.output


def test_bounds_table_and_store(db: Path) -> None:
    res = runner.invoke(app, ["bounds", "src", "--db", str(db)])
    assert res.exit_code == 0, res.output
    assert "N = 120, n = 42" in res.output
    assert "raise-lower" in res.output and "lower-upper" in res.output
    assert "p1*" in res.output and "stored as bounds_id" in res.output
    with MemoryStore.open(db, read_only=True) as m:
        rec = m.latest_reduced_bounds("src")
    assert rec is not None and rec.n_total == 120 and rec.bounds["p1"][0] > -20


def test_bounds_json_no_store_and_seed(db: Path) -> None:
    with MemoryStore.open(db, read_only=True) as m:
        before = m.query("SELECT count(*) FROM reduced_bounds")[1]
    res = runner.invoke(app, ["bounds", "src", "--db", str(db), "--json", "--no-store", "--seed", "3", "--nrepl", "500"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert data["bounds_id"] is None and "p1" in data["changed"]
    assert data["provenance"]["thresholds"]["nrepl"] == 500 and data["provenance"]["N"] == 120
    assert data["reduced_bounds"]["p1"][1] == 20.0
    res2 = runner.invoke(app, ["bounds", "src", "--db", str(db), "--json", "--no-store", "--seed", "3", "--nrepl", "500"])
    assert json.loads(res2.output) == data  # seeded: the same answer
    with MemoryStore.open(db, read_only=True) as m:
        assert m.query("SELECT count(*) FROM reduced_bounds")[1] == before


def test_bounds_errors(db: Path) -> None:
    res = runner.invoke(app, ["bounds", "ghost", "--db", str(db), "--no-store"])
    assert res.exit_code == 2 and "no scored search iterations" in res.output and "at least 12" in res.output
    res = runner.invoke(app, ["bounds", "src", "--db", str(db), "--no-store", "--hard-limit", "p1"])
    assert res.exit_code == 2 and "NAME=LO:HI" in res.output


def test_bounds_bounding_box_variant(db: Path) -> None:
    res = runner.invoke(app, ["bounds", "target", "--db", str(db), "--bbox-from", "src", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert data["method"] == "bbox" and data["n_points"] == 4 and data["bounds_id"] is not None
    with MemoryStore.open(db, read_only=True) as m:
        rec = m.latest_reduced_bounds("target", method="bbox")
        _, pts, _ = m.query("SELECT run_id, max(score) FROM search_iterations GROUP BY run_id")
    assert rec is not None and rec.provenance["source_objects"] == ["src"] and len(pts) == 4
    res = runner.invoke(app, ["bounds", "target", "--db", str(db), "--bbox-from", "src", "--no-store", "--slack", "0.2"])
    assert res.exit_code == 0 and "Bounding box for target from src" in res.output
    res = runner.invoke(app, ["bounds", "target", "--db", str(db), "--bbox-from", "ghost", "--no-store"])
    assert res.exit_code == 2 and "none of the objects" in res.output
