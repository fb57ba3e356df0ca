"""The live copy and online backups (memory.live): a consistent, read-only copy of the memory any
DuckDB client can open, replaced atomically, and backups taken while another process holds the
file. Real DuckDB files; the "held" case holds the file in a real child process."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import duckdb
import pytest

from memory import MemoryStore, ReducedBoundsRecord
from memory.live import LiveCopy, backup, live_path, open_readable, write_snapshot
from shared.errors import MemoryLockedError, MemoryStoreError
from tests.memory import synthetic

ROOT = Path(__file__).resolve().parents[2]


def filled(path: Path) -> Path:
    with MemoryStore.open(path) as mem:
        synthetic.add_object(mem, "src")
        synthetic.fill(mem, n_runs=2, fail_every=7)
        mem.put_reduced_bounds(ReducedBoundsRecord(
            object_name="src", method="paper", bounds={"p1": (0.0, 1.0)}, source_bounds={"p1": (-1.0, 1.0)},
            source_runs=["C1/src/default/0"], n_total=10, n_best=3, provenance={"x": 1}, code_version="t"))
    return path


def differences(a: Path, b: Path) -> dict[str, int]:
    """Rows of each table (and view) in one file and not the other, both ways (EXCEPT ALL)."""
    c = duckdb.connect(str(a), read_only=True)
    try:
        c.execute(f"ATTACH '{b}' AS other (READ_ONLY)")
        names = [r[0] for r in c.execute(
            "SELECT table_name FROM information_schema.tables WHERE table_catalog = current_database()").fetchall()]
        out = {}
        for t in names:
            n = 0
            for x, y in (("main", "other"), ("other", "main")):
                n += c.execute(f"SELECT count(*) FROM (SELECT * FROM {x}.{t} EXCEPT ALL SELECT * FROM {y}.{t})"
                               ).fetchall()[0][0]
            out[t] = n
        return out
    finally:
        c.close()


def differences_open(mem: MemoryStore, other: Path) -> dict[str, int]:
    """:func:`differences` between an open (unsandboxed) store and a file, on the store's connection."""
    c = mem._conn
    c.execute(f"ATTACH '{other}' AS other (READ_ONLY)")
    try:
        names = [r[0] for r in c.execute(
            "SELECT table_name FROM information_schema.tables WHERE table_catalog = current_database()").fetchall()]
        out = {}
        for t in names:
            out[t] = sum(c.execute(f"SELECT count(*) FROM (SELECT * FROM {x}.{t} EXCEPT ALL SELECT * FROM {y}.{t})"
                                   ).fetchall()[0][0] for x, y in (("main", "other"), ("other", "main")))
        return out
    finally:
        c.execute("DETACH other")


def test_live_path_is_beside_the_memory() -> None:
    assert live_path("/x/farm.duckdb") == Path("/x/farm.live.duckdb")


def test_a_snapshot_is_the_same_memory_and_opens_as_one(tmp_path: Path) -> None:
    src = filled(tmp_path / "farm.duckdb")
    os.chmod(src, 0o600)
    with MemoryStore.open(src) as mem:
        mem.sandbox()  # as in the coordinator: no file access from the memory's own database
        info = write_snapshot(mem, tmp_path / "copy.duckdb")
    assert info.rows["episodic"] > 100 and info.rows["schema_version"] == 4 and info.rows["reduced_bounds"] == 1
    diff = differences(src, tmp_path / "copy.duckdb")
    assert set(diff) >= {"episodic", "runs", "assets", "objects", "final_scores", "learning_curve", "best_params"}
    assert all(n == 0 for n in diff.values()), diff
    assert os.stat(tmp_path / "copy.duckdb").st_mode & 0o777 == 0o600  # no wider than the memory
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy.duckdb", "farm.duckdb"]  # no temp file left
    with MemoryStore.open(tmp_path / "copy.duckdb") as copy:  # a memory: it opens, and it can be written on
        assert copy.schema_version == 4
        new_id = copy.put_reduced_bounds(ReducedBoundsRecord(
            object_name="src", method="paper", bounds={"p1": (0.0, 1.0)}, source_bounds={"p1": (-1.0, 1.0)},
            source_runs=[], n_total=10, n_best=3, provenance={}, code_version="t"))
        assert new_id == 2  # the sequence goes on after the source's


def test_a_snapshot_refuses_the_memory_itself_and_a_missing_directory(tmp_path: Path) -> None:
    src = filled(tmp_path / "farm.duckdb")
    with MemoryStore.open(src) as mem:
        with pytest.raises(MemoryStoreError, match="memory file itself"):
            write_snapshot(mem, src)
        with pytest.raises(MemoryStoreError, match="does not exist"):
            write_snapshot(mem, tmp_path / "nowhere" / "x.duckdb")


def test_readers_never_see_half_a_copy_while_it_is_rewritten(tmp_path: Path) -> None:
    src = filled(tmp_path / "farm.duckdb")
    live = live_path(src)
    seen: list[int] = []
    errors: list[str] = []
    stop = threading.Event()

    def reader() -> None:
        while not stop.is_set():
            try:
                c = duckdb.connect(str(live), read_only=True)
                try:
                    seen.append(c.execute("SELECT count(*) FROM episodic").fetchall()[0][0])
                finally:
                    c.close()
            except duckdb.Error as e:
                errors.append(str(e))

    with MemoryStore.open(src) as mem:
        write_snapshot(mem, live)
        t = threading.Thread(target=reader)
        t.start()
        try:
            for _ in range(15):
                write_snapshot(mem, live)
        finally:
            stop.set()
            t.join()
    assert not errors, errors[:3]
    assert seen and set(seen) == {seen[0]}


def test_live_copy_refreshes_only_when_the_memory_changed(tmp_path: Path) -> None:
    src = filled(tmp_path / "farm.duckdb")
    with MemoryStore.open(src) as mem:
        lc = LiveCopy(mem, interval_s=60)
        assert lc.refresh() is not None and lc.snapshots == 1
        assert lc.refresh() is None  # nothing changed
        mem.set_campaign_status("C1", "paused")
        assert lc.refresh() is not None and lc.snapshots == 2
        lc.close()
    c = duckdb.connect(str(lc.path), read_only=True)
    assert c.execute("SELECT status FROM campaigns").fetchall() == [("paused",)]
    c.close()


def test_live_copy_thread_writes_a_first_copy_and_a_last_one_at_close(tmp_path: Path) -> None:
    src = filled(tmp_path / "farm.duckdb")
    with MemoryStore.open(src) as mem:
        lc = LiveCopy(mem, interval_s=30).start()
        for _ in range(600):
            if lc.snapshots:
                break
            threading.Event().wait(0.05)
        assert lc.snapshots == 1
        mem.set_campaign_status("C1", "done")  # the next refresh is 30 s away: close writes it
        lc.close()
        assert lc.snapshots == 2
    with MemoryStore.open(lc.path, read_only=True) as copy:
        assert copy.get_campaign("C1").status == "done"


def test_a_failing_live_copy_never_reaches_the_writer(tmp_path: Path) -> None:
    src = filled(tmp_path / "farm.duckdb")
    gone = tmp_path / "gone"
    gone.mkdir()
    with MemoryStore.open(src) as mem:
        lc = LiveCopy(mem, gone / "farm.live.duckdb", interval_s=0.05).start()
        for _ in range(600):  # the first copy, then its directory vanishes: every refresh fails
            if lc.snapshots:
                break
            threading.Event().wait(0.05)
        shutil.rmtree(gone)
        for _ in range(600):
            if lc.error:
                break
            threading.Event().wait(0.05)
        assert lc.error and ("does not exist" in lc.error or "No such file" in lc.error)
        mem.set_campaign_status("C1", "paused")  # the memory is written as before
        gone.mkdir()
        for _ in range(600):
            if lc.error is None and lc.path.exists():
                break
            threading.Event().wait(0.05)
        lc.close()
        assert lc.error is None and lc.path.exists()


HOLDER = textwrap.dedent(
    """
    import sys
    from memory import MemoryStore
    from memory.live import LiveCopy
    with MemoryStore.open(sys.argv[1]) as m:
        if sys.argv[2] == "live":
            LiveCopy(m).refresh()
        print("holding", flush=True)
        sys.stdin.read()
    """
)


def hold(path: Path, live: bool) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen([sys.executable, "-c", HOLDER, str(path), "live" if live else "no"],  # noqa: S603
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT, env=env)
    assert child.stdout is not None and child.stdout.readline().strip() == "holding"
    return child


def release(child: subprocess.Popen[str]) -> None:
    if child.stdin is not None:
        child.stdin.close()
    child.wait(timeout=30)


def test_backup_of_a_memory_no_one_holds(tmp_path: Path) -> None:
    src = filled(tmp_path / "farm.duckdb")
    info = backup(src, tmp_path / "b.duckdb")
    assert info.source == src and info.campaigns == 1 and info.runs == 4 and info.evaluations > 100
    assert all(n == 0 for n in differences(src, tmp_path / "b.duckdb").values())
    with pytest.raises(MemoryStoreError, match="exists"):
        backup(src, tmp_path / "b.duckdb")
    backup(src, tmp_path / "b.duckdb", overwrite=True)
    with pytest.raises(MemoryStoreError, match="itself"):
        backup(src, src, overwrite=True)
    with pytest.raises(MemoryStoreError, match="does not exist"):
        backup(tmp_path / "missing.duckdb", tmp_path / "c.duckdb")


def test_backup_while_another_process_holds_the_memory(tmp_path: Path) -> None:
    src = filled(tmp_path / "farm.duckdb")
    child = hold(src, live=False)
    try:
        with pytest.raises(MemoryLockedError, match="no live copy"):
            backup(src, tmp_path / "b.duckdb")
        with pytest.raises(MemoryLockedError, match="no live copy"):
            with open_readable(src):
                pass
    finally:
        release(child)
    assert not (tmp_path / "b.duckdb").exists()
    child = hold(src, live=True)
    try:
        info = backup(src, tmp_path / "b.duckdb")
        assert info.source == live_path(src) and info.evaluations > 100 and info.age_s < 60
        with open_readable(src) as (mem, note):
            assert "live copy" in note and len(mem.evaluations()) == info.evaluations
    finally:
        release(child)
    assert all(n == 0 for n in differences(src, tmp_path / "b.duckdb").values())


def test_live_copy_holds_what_farm_query_reads_and_nothing_more(tmp_path: Path) -> None:
    src = filled(tmp_path / "farm.duckdb")
    os.chmod(src, 0o600)
    with MemoryStore.open(src) as mem:
        mem.sandbox()
        lc = LiveCopy(mem)
        lc.refresh()
        lc.close()
        relations = mem.relations()
    with MemoryStore.open(lc.path, read_only=True) as copy:
        assert copy.relations() == relations  # the same tables and views, no other
    c = duckdb.connect(str(lc.path), read_only=True)
    try:  # nothing else in the file: no other schema, macro or attached database
        assert c.execute("SELECT count(*) FROM duckdb_databases() WHERE NOT internal").fetchall() == [(1,)]
        assert c.execute("SELECT DISTINCT schema_name FROM duckdb_tables()").fetchall() == [("main",)]
        assert c.execute("SELECT count(*) FROM duckdb_functions() WHERE NOT internal").fetchall() == [(0,)]
    finally:
        c.close()
    assert os.stat(lc.path).st_mode & 0o777 == 0o600


def test_live_copy_takes_only_new_rows_and_stays_equal_to_the_memory(tmp_path: Path) -> None:
    src = filled(tmp_path / "farm.duckdb")
    with MemoryStore.open(src) as mem:
        lc = LiveCopy(mem, interval_s=60)
        try:
            lc.refresh()
            synthetic.fill(mem, campaign_id="C2", n_runs=1)  # appends episodic rows, new runs, results
            mem.set_campaign_status("C1", "paused")  # an update of a small table
            synthetic.add_object(mem, "other")  # a new asset
            mem.put_reduced_bounds(ReducedBoundsRecord(
                object_name="other", method="paper", bounds={"p1": (0.0, 1.0)}, source_bounds={"p1": (-1.0, 1.0)},
                source_runs=[], n_total=10, n_best=3, provenance={}, code_version="t"))
            info = lc.refresh()
            assert info is not None and info.rows["episodic"] == 210 and info.rows["assets"] == 2
            diff = differences_open(mem, lc.path)
            assert "episodic" in diff and all(n == 0 for n in diff.values()), diff
            # a table that does not add up (rows gone: never done by bofarm) is copied whole
            mem._conn.execute("DELETE FROM episodic WHERE campaign_id = 'C2'")
            mem.changes += 1
            info = lc.refresh()
            assert info is not None and info.rows["episodic"] == 140
            assert all(n == 0 for n in differences_open(mem, lc.path).values())
            with MemoryStore.open(lc.path, read_only=True) as copy:
                assert copy.get_campaign("C1").status == "paused"
        finally:
            lc.close()
    with MemoryStore.open(lc.path) as copy:  # the sequence went on in the copy too
        assert copy.put_reduced_bounds(ReducedBoundsRecord(
            object_name="src", method="paper", bounds={"p1": (0.0, 1.0)}, source_bounds={"p1": (-1.0, 1.0)},
            source_runs=[], n_total=10, n_best=3, provenance={}, code_version="t")) == 3
