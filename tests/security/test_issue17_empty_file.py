"""Issue 17, finding 9: a memory file that a failed start left empty (0 bytes, or only zero
bytes) no longer blocks every later start: it is initialised, with a log line; anything that
holds data is still refused with a clear error and kept byte for byte."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from memory import MemoryStore
from memory.schema import CURRENT_VERSION
from shared.errors import MemoryStoreError
from tests.security.attack import coordinator_process


def test_an_all_zero_file_is_initialised(tmp_path: Path) -> None:
    path = tmp_path / "farm.duckdb"
    path.write_bytes(bytes(12288))  # DuckDB's header size, never written (a crash on some file systems)
    with MemoryStore.open(path) as m:
        assert m.schema_version == CURRENT_VERSION


def test_an_empty_file_is_refused_read_only_and_kept(tmp_path: Path) -> None:
    path = tmp_path / "farm.duckdb"
    path.touch()
    with pytest.raises(MemoryStoreError, match="empty file .* never initialised.*start the coordinator on it"):
        MemoryStore.open(path, read_only=True)
    assert path.exists() and path.read_bytes() == b""


@pytest.mark.parametrize("data", [b"\0" * 100 + b"x", b"not a database\n", b"\0" * 8 + b"DUCX" + b"\0" * 4096],
                         ids=["one-byte-set", "text", "bad-magic"])
def test_a_file_with_anything_in_it_is_still_refused_and_kept(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "farm.duckdb"
    path.write_bytes(data)
    with pytest.raises(MemoryStoreError, match="not a DuckDB database.*left untouched"):
        MemoryStore.open(path)
    assert path.read_bytes() == data


def test_an_empty_file_with_a_write_ahead_log_beside_it_is_kept(tmp_path: Path) -> None:
    path = tmp_path / "farm.duckdb"
    path.touch()
    wal = tmp_path / "farm.duckdb.wal"
    wal.write_bytes(b"some log records")
    with pytest.raises(MemoryStoreError, match="write-ahead log"):
        MemoryStore.open(path)
    assert path.read_bytes() == b"" and wal.read_bytes() == b"some log records"


def test_an_empty_file_another_process_holds_is_kept(tmp_path: Path) -> None:
    """Another process with the file locked (as DuckDB locks it) — e.g. a coordinator just
    creating it — is not pulled from under it."""
    path = tmp_path / "farm.duckdb"
    path.touch()
    holder = subprocess.Popen(  # noqa: S603
        [sys.executable, "-c", "import fcntl, sys, time\n"
         f"f = open({str(path)!r}, 'rb+'); fcntl.lockf(f, fcntl.LOCK_EX); print('locked', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        with pytest.raises(MemoryStoreError, match="held open by another process"):
            MemoryStore.open(path)
        assert path.exists() and path.read_bytes() == b""
    finally:
        holder.kill()
        holder.wait(timeout=10)
    with MemoryStore.open(path) as m:  # released: it is initialised
        assert m.schema_version == CURRENT_VERSION


def test_the_coordinator_starts_on_an_empty_file_left_by_a_failed_start(tmp_path: Path) -> None:
    """`farm coordinator --db` on the 0-byte file an older bofarm left after a full disk: it starts."""
    db = tmp_path / "farm.duckdb"
    db.touch()
    t0 = time.monotonic()
    with coordinator_process(tmp_path, db=db) as (_, coord, log):
        assert coord.poll() is None
        text = log.read_text()
    assert "is empty (0 bytes, never initialised" in text and "initialising it" in text, text[-2000:]
    assert time.monotonic() - t0 < 60
    with MemoryStore.open(db, read_only=True) as m:
        assert m.schema_version == CURRENT_VERSION
