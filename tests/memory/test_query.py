"""Read-only queries: one SELECT only (DuckDB's parser decides), bounded results."""

from __future__ import annotations

from pathlib import Path

import pytest

from memory import MemoryStore
from shared.errors import ReadOnlyQueryError
from tests.memory.synthetic import fill


@pytest.fixture(scope="module")
def filled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("q") / "m.duckdb"
    with MemoryStore.open(path) as m:
        fill(m, n_runs=1)
    return path


@pytest.mark.parametrize("sql", [
    "SELECT count(*) FROM episodic",
    "  select count(*) from episodic;  ",
    "WITH t AS (SELECT score FROM episodic) SELECT count(*) FROM t",
    "FROM episodic SELECT count(*)",
])
def test_select_forms_are_accepted(filled: Path, sql: str) -> None:
    with MemoryStore.open(filled, read_only=True) as m:
        cols, rows, truncated = m.query(sql)
    assert rows == [(2 * 35,)] and not truncated and len(cols) == 1


@pytest.mark.parametrize("sql,kind", [
    ("DELETE FROM episodic", "DELETE"),
    ("INSERT INTO campaigns VALUES ('x', 'y', 'z', NULL, now(), 0, now())", "INSERT"),
    ("UPDATE runs SET status = 'x'", "UPDATE"),
    ("DROP TABLE episodic", "DROP"),
    ("CREATE TABLE t (a INT)", "CREATE"),
    ("COPY episodic TO '/tmp/x.csv'", "COPY"),
    ("ATTACH ':memory:' AS other", "ATTACH"),
    ("PRAGMA database_size", "PRAGMA"),
    ("SET threads = 1", "SET"),
    ("CHECKPOINT", ""),
])
def test_writes_and_commands_are_refused(filled: Path, sql: str, kind: str) -> None:
    with MemoryStore.open(filled) as m:  # even on a writable store
        with pytest.raises(ReadOnlyQueryError, match=f"only read-only SELECT.*{kind}"):
            m.query(sql)
        assert m.query("SELECT count(*) FROM episodic")[1] == [(70,)]
        assert m.query("SELECT count(*) FROM runs")[1] == [(2,)]


def test_several_statements_are_refused(filled: Path) -> None:
    with MemoryStore.open(filled) as m:
        with pytest.raises(ReadOnlyQueryError, match="exactly one statement; got 2"):
            m.query("SELECT 1; DELETE FROM episodic")
        with pytest.raises(ReadOnlyQueryError, match="exactly one statement; got 0"):
            m.query("  ;")
        assert m.query("SELECT count(*) FROM episodic")[1] == [(70,)]


def test_parse_and_runtime_errors(filled: Path) -> None:
    with MemoryStore.open(filled, read_only=True) as m:
        with pytest.raises(ReadOnlyQueryError, match="does not parse"):
            m.query("SELEC oops")
        with pytest.raises(ReadOnlyQueryError, match="failed"):
            m.query("SELECT no_such_column FROM episodic")


def test_results_are_bounded(filled: Path) -> None:
    with MemoryStore.open(filled, read_only=True) as m:
        cols, rows, truncated = m.query("SELECT * FROM episodic ORDER BY run_id, iteration", limit=7)
        assert len(rows) == 7 and truncated and "p1" in cols
        _, rows, truncated = m.query("SELECT * FROM range(1000000000)", limit=3)  # never materialised
        assert rows == [(0,), (1,), (2,)] and truncated
        _, rows, truncated = m.query("SELECT 1", limit=1)
        assert rows == [(1,)] and not truncated
        for bad in (0, -1, 10**9, 1.5):
            with pytest.raises(ReadOnlyQueryError, match="limit"):
                m.query("SELECT 1", limit=bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("sql,match", [
    ("SELECT * FROM read_text('/etc/hostname')", "read_text"),
    ("SELECT * FROM read_csv('/etc/passwd')", "read_csv"),
    ("SELECT * FROM glob('/*')", "glob"),
    ("FROM '/etc/hostname'", "files and URLs"),
    ("SELECT count(*) FROM episodic WHERE run_id IN (SELECT * FROM read_text('/etc/hostname'))", "read_text"),
    ("SELECT * FROM (SELECT * FROM 'data.parquet') t", "files and URLs"),
    ("SELECT * FROM other.main.episodic", "outside the memory"),
])
def test_queries_cannot_read_files_or_other_catalogs(filled: Path, sql: str, match: str) -> None:
    with MemoryStore.open(filled, read_only=True) as m:
        with pytest.raises(ReadOnlyQueryError, match=match):
            m.query(sql)


@pytest.mark.parametrize("sql", [
    "SELECT e.run_id, r.status FROM episodic e JOIN runs r USING (run_id) LIMIT 1",
    "WITH best AS (SELECT * FROM learning_curve) SELECT count(*) FROM best",
    "SELECT count(*) FROM information_schema.columns WHERE table_name = 'episodic'",
    "SELECT count(*) FROM duckdb_tables()",
    "SELECT * FROM range(3)",
    "SELECT x FROM unnest([1, 2]) AS t(x)",
    "SELECT count(*) FROM main.EPISODIC",
])
def test_ordinary_queries_pass_the_source_check(filled: Path, sql: str) -> None:
    with MemoryStore.open(filled, read_only=True) as m:
        cols, rows, _ = m.query(sql)
    assert cols and rows


def test_stateful_functions_are_refused(filled: Path) -> None:
    with MemoryStore.open(filled) as m:
        with pytest.raises(ReadOnlyQueryError, match="nextval"):
            m.query("SELECT nextval('reduced_bounds_id')")
        with pytest.raises(ReadOnlyQueryError, match="setseed"):
            m.query("SELECT setseed(0.5)")
