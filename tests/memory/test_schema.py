"""Schema versions, migrations, and refusing files that are not ours (never overwriting them)."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

import duckdb
import pytest

from memory import MemoryStore
from memory.schema import CURRENT_VERSION, MIGRATIONS, TABLES, VIEWS
from shared.errors import MemoryStoreError, SchemaVersionError


def _v1_file(path: Path) -> None:
    """A file exactly as the v1 code left it, with one campaign, run and episodic row."""
    con = duckdb.connect(str(path))
    m1 = MIGRATIONS[0]
    assert m1.version == 1
    for stmt in m1.statements:
        con.execute(stmt)
    con.execute("INSERT INTO schema_version VALUES (1, ?, ?)", [m1.description, datetime(2026, 1, 1)])
    con.execute("INSERT INTO campaigns VALUES ('c1', 'old', 'done', '{\"k\": 1}', '2026-01-01')")
    con.execute("INSERT INTO runs VALUES ('r1', 'c1', 'elbow', 'default', 7, 'done', '{\"s\": 2}', '2026-01-02')")
    params = ", ".join(str(float(i)) for i in range(1, 10))
    con.execute(f"INSERT INTO episodic VALUES ('c1', 'r1', 'elbow', 'default', 'final', 30, 0, {params}, "
                "66.5, 5, 'w1', 'ok', NULL, '2026-01-03')")
    con.close()


def test_v1_file_migrates_forward_keeping_data(tmp_path: Path) -> None:
    path = tmp_path / "old.duckdb"
    _v1_file(path)
    with pytest.raises(SchemaVersionError, match="version 1.*Open it writable"):
        MemoryStore.open(path, read_only=True)  # read-only cannot migrate
    with MemoryStore.open(path) as m:
        assert m.schema_version == CURRENT_VERSION
        assert [v for (v,) in m.query("SELECT version FROM schema_version ORDER BY 1")[1]] == \
            [mg.version for mg in MIGRATIONS]
        run = m.get_run("r1")
        assert run.seed == 7 and run.bo_state == {"s": 2} and run.bounds is None
        assert run.created_at == run.updated_at  # back-filled
        camp = m.get_campaign("c1")
        assert camp.priority == 0 and camp.config == {"k": 1}
        (ev,) = m.evaluations("r1")
        assert ev.score == 66.5 and ev.params["p9"] == 9.0 and ev.outcome.attempts == []
        # the views work on migrated rows
        assert m.query("SELECT final_mean FROM final_scores")[1] == [(66.5,)]
        rels = m.relations()
        assert set(TABLES) <= set(rels) and set(VIEWS) <= set(rels)
    with MemoryStore.open(path, read_only=True) as ro:
        assert ro.schema_version == CURRENT_VERSION


def test_newer_version_is_refused_and_file_untouched(tmp_path: Path) -> None:
    path = tmp_path / "new.duckdb"
    MemoryStore.open(path).close()
    con = duckdb.connect(str(path))
    con.execute("INSERT INTO schema_version VALUES (?, 'from the future', now()::TIMESTAMP)", [CURRENT_VERSION + 1])
    con.close()
    before = path.read_bytes()
    with pytest.raises(SchemaVersionError, match=f"version {CURRENT_VERSION + 1}, newer.*upgrade bofarm"):
        MemoryStore.open(path)
    assert path.read_bytes() == before


def test_unknown_version_history_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "odd.duckdb"
    MemoryStore.open(path).close()
    con = duckdb.connect(str(path))
    con.execute("DELETE FROM schema_version WHERE version = 1")
    con.close()
    with pytest.raises(SchemaVersionError, match="not a known migration history"):
        MemoryStore.open(path)


def test_foreign_text_file_is_refused_and_kept(tmp_path: Path) -> None:
    path = tmp_path / "notes.duckdb"
    path.write_text("these are my notes, not a database\n" * 10)
    before = path.read_bytes()
    with pytest.raises(MemoryStoreError, match="not a DuckDB database"):
        MemoryStore.open(path)
    assert path.read_bytes() == before


def test_empty_existing_file_is_initialised(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A 0-byte file (a start that failed on a full disk) holds nothing: it becomes a memory,
    with a warning (issue 17, finding 9; it used to block every start until deleted by hand)."""
    path = tmp_path / "empty.duckdb"
    path.touch()
    with caplog.at_level("WARNING", logger="memory.store"), MemoryStore.open(path) as m:
        assert m.schema_version == CURRENT_VERSION
    assert "is empty (0 bytes, never initialised" in caplog.text and "initialising it" in caplog.text
    with MemoryStore.open(path, read_only=True) as m:
        assert m.list_campaigns() == []


def test_corrupt_duckdb_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "bad.duckdb"
    MemoryStore.open(path).close()
    data = bytearray(path.read_bytes())
    data[4096:] = b"\x00\xff" * ((len(data) - 4096) // 2)  # keep the magic, wreck the rest
    path.write_bytes(bytes(data))
    with pytest.raises(MemoryStoreError):
        MemoryStore.open(path)
    assert path.read_bytes() == bytes(data)


def test_foreign_duckdb_database_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "other.duckdb"
    con = duckdb.connect(str(path))
    con.execute("CREATE TABLE sales (id INTEGER, amount DOUBLE)")
    con.execute("INSERT INTO sales VALUES (1, 9.5)")
    con.close()
    with pytest.raises(MemoryStoreError, match="not a bofarm memory"):
        MemoryStore.open(path)
    con = duckdb.connect(str(path))
    assert con.execute("SELECT * FROM sales").fetchall() == [(1, 9.5)]
    assert con.execute("SELECT count(*) FROM information_schema.tables").fetchone() == (1,)
    con.close()


def test_empty_duckdb_database_is_initialised(tmp_path: Path) -> None:
    """A DuckDB file with no tables (e.g. a crash before the first migration committed)."""
    path = tmp_path / "blank.duckdb"
    duckdb.connect(str(path)).close()
    with MemoryStore.open(path) as m:
        assert m.schema_version == CURRENT_VERSION


def test_missing_paths(tmp_path: Path) -> None:
    with pytest.raises(MemoryStoreError, match="does not exist"):
        MemoryStore.open(tmp_path / "nope.duckdb", read_only=True)
    with pytest.raises(MemoryStoreError, match="directory"):
        MemoryStore.open(tmp_path / "no" / "dir" / "m.duckdb")
    with pytest.raises(MemoryStoreError, match="not a file"):
        MemoryStore.open(tmp_path)
    assert not (tmp_path / "nope.duckdb").exists()
