"""Schema v4 (runs.status_reason): a v3 file is migrated, its runs kept; the reason round-trips."""

from __future__ import annotations

from pathlib import Path

import duckdb

from memory import MemoryStore
from memory.records import RunRecord
from memory.schema import CURRENT_VERSION, MIGRATIONS


def test_v3_file_migrates_to_v4_and_the_reason_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "v3.duckdb"
    con = duckdb.connect(str(path))
    for mig in MIGRATIONS[:3]:
        for stmt in mig.statements:
            con.execute(stmt)
        con.execute("INSERT INTO schema_version (version, description) VALUES (?, ?)", [mig.version, mig.description])
    con.execute("INSERT INTO runs (run_id, object_name, condition, seed, status, updated_at, created_at) "
                "VALUES ('old/r000', 'ball', 'none', 1, 'aborted', now()::TIMESTAMP, now()::TIMESTAMP)")
    con.close()
    with MemoryStore.open(path) as m:
        assert m.schema_version == CURRENT_VERSION >= 4
        old = m.get_run("old/r000")
        assert old.status == "aborted" and old.status_reason is None
        m.put_run(RunRecord(run_id="new/r000", object_name="cone", condition="bounds", seed=2))
        assert m.get_run("new/r000").status_reason is None
        m.set_run_status("new/r000", "aborted", reason="set-up failed: no source")
        assert m.get_run("new/r000").status_reason == "set-up failed: no source"
        assert m.query("SELECT status_reason FROM runs WHERE run_id = 'new/r000'")[1] == [("set-up failed: no source",)]
        m.set_run_status("new/r000", "running")  # a new status without a reason clears it
        assert m.get_run("new/r000").status_reason is None
        m.put_run(RunRecord(run_id="new/r001", object_name="cone", condition="none", seed=3, status="aborted",
                            status_reason="job poisoned"))
    with MemoryStore.open(path, read_only=True) as ro:
        assert ro.get_run("new/r001").status_reason == "job poisoned"
