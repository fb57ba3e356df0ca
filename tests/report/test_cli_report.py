"""``farm report`` through Typer's CliRunner, on real memory files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bofarm.cli import app
from memory import MemoryStore
from tests.memory.synthetic import fill
from tests.report.synthetic import make_db, sha256

runner = CliRunner()


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "farm.duckdb"
    make_db(path, unfinished=(4,))
    return path


def test_report_writes_the_directory_and_warns_about_incomplete_runs(db: Path, tmp_path: Path) -> None:
    before = sha256(db)
    out = tmp_path / "rep"
    res = runner.invoke(app, ["report", "tiny", "--out", str(out), "--db", str(db)])
    assert res.exit_code == 0, res.output
    assert "report of campaign tiny-0a1b2c (tiny)" in res.output
    assert f"open {out / 'index.html'}" in res.output
    assert "run tiny-0a1b2c/r006 (tgt_a, bounds) is incomplete" in res.output
    assert (out / "index.html").is_file() and (out / "fig6_final_boxplot.png").is_file()
    assert sha256(db) == before


def test_unknown_campaign_exits_2_and_lists_the_known(db: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["report", "paper", "--out", str(tmp_path / "x"), "--db", str(db)])
    assert res.exit_code == 2
    assert "no campaign 'paper'" in res.output and "tiny-0a1b2c" in res.output
    assert not (tmp_path / "x").exists()


def test_missing_memory_file_is_a_clear_error(tmp_path: Path) -> None:
    res = runner.invoke(app, ["report", "c", "--out", str(tmp_path / "x"), "--db", str(tmp_path / "none.duckdb")])
    assert res.exit_code == 2 and "does not exist" in res.output
    assert not (tmp_path / "none.duckdb").exists()  # a read-only open never creates the file


def test_a_memory_written_by_another_writer_without_baseline(tmp_path: Path) -> None:
    """tests/memory/synthetic.fill: no campaign-file layout, conditions default/reduced (no `none`):
    the report still draws every figure, and says there is no test to run."""
    db = tmp_path / "m.duckdb"
    with MemoryStore.open(db) as m:
        fill(m, n_runs=2, n_search=12, n_final=3)
    out = tmp_path / "rep"
    res = runner.invoke(app, ["report", "C1", "--out", str(out), "--db", str(db)])
    assert res.exit_code == 0, res.output
    d = json.loads((out / "report.json").read_text())
    assert d["conditions"] == ["default", "reduced"] and d["tests"] == [] and d["skipped"] == {}
    assert d["budget"]["n_init"] == 10 and d["budget"]["n_infill"] == 2  # phases read from the data
    assert "No test" in (out / "index.html").read_text()
