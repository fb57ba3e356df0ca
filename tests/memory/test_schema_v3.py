"""Schema v3 (runs.setup): a v2 file is migrated, its runs kept; the set-up round-trips."""

from __future__ import annotations

from pathlib import Path

import duckdb

from memory import MemoryStore
from memory.records import RunRecord
from memory.schema import MIGRATIONS


def test_v2_file_migrates_to_v3_and_setup_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "v2.duckdb"
    con = duckdb.connect(str(path))
    for mig in MIGRATIONS[:2]:
        for stmt in mig.statements:
            con.execute(stmt)
        con.execute("INSERT INTO schema_version (version, description) VALUES (?, ?)", [mig.version, mig.description])
    con.execute("INSERT INTO runs (run_id, object_name, condition, seed, status, updated_at, created_at) "
                "VALUES ('old/r000', 'ball', 'none', 1, 'done', now()::TIMESTAMP, now()::TIMESTAMP)")
    con.close()
    with MemoryStore.open(path) as m:
        assert m.schema_version >= 3  # then migrated on to the current version
        assert m.get_run("old/r000").setup is None and m.get_run("old/r000").status == "done"
        setup = {"condition": "bounds", "source": "ball", "distance": 0.5, "bounds_id": 2, "seed_points": [{"p1": 1.5}]}
        m.put_run(RunRecord(run_id="new/r000", object_name="cone", condition="bounds", seed=2, setup=setup))
        assert m.get_run("new/r000").setup == setup
        assert m.query("SELECT setup->>'source' FROM runs WHERE run_id = 'new/r000'")[1] == [("ball",)]
    with MemoryStore.open(path, read_only=True) as ro:
        assert ro.get_run("new/r000").setup == setup
