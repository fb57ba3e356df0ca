"""Issue 17, findings 8 and 9: nothing shown that is not stored. A real coordinator and worker
on a memory file on a small tmpfs that is filled mid-campaign (and at start).

Needs root (mount): skipped otherwise, failed under CI."""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.environment import skip_unless_ci

from coordinator.demo import start_worker, stop_process, subprocess_env
from memory import MemoryStore
from shared.protocol_control import ControlClient, QueryRequest, StatusRequest, SubmitRequest
from tests.security.attack import coordinator_process, farm_cmd

pytestmark = pytest.mark.timeout(300)

CAMPAIGN = """
name: disk
objects: [elbow_large]
runs: 2
budget: {n_init: 6, n_infill: 6, n_final: 2}
attempts: 1
sim: {time_limit_s: 20}
seed: 5
"""
N_EVALS = 2 * 14


@pytest.fixture
def tmpfs(tmp_path: Path) -> Iterator[Path]:
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        skip_unless_ci(f"cannot mount a tmpfs here ({r.stderr.strip()}); needs root")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill(mnt: Path) -> Path:
    """Fill the file system to the last block; returns the filler (delete it to free the space)."""
    filler = mnt / "filler"
    st = os.statvfs(mnt)
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    try:
        for chunk in (st.f_bavail * st.f_frsize, *([4096] * 256)):
            try:
                os.write(fd, b"\0" * chunk)
            except OSError:
                if chunk == 4096:
                    break
    finally:
        os.close(fd)
    return filler


def test_a_failed_start_leaves_no_file(tmpfs: Path) -> None:
    db = tmpfs / "farm.duckdb"
    filler = fill(tmpfs)
    p = subprocess.run(farm_cmd("coordinator", "--db", str(db)), capture_output=True, text=True, timeout=60,
                       env=subprocess_env())
    assert p.returncode != 0 and "No space left" in p.stdout + p.stderr, p.stdout + p.stderr
    assert not db.exists(), "a failed start left a file that blocks every later start"
    filler.unlink()
    with MemoryStore.open(db) as store:  # the next start works
        assert store.list_campaigns() == []


def test_full_disk_mid_campaign_pauses_retries_and_resumes(tmpfs: Path, tmp_path: Path) -> None:
    db = tmpfs / "farm.duckdb"
    with coordinator_process(tmp_path, db=db) as (ep, coord, log):
        w = start_worker(ep, tmp_path / "w.log", slots=2, evaluator="trivial:0.1", worker_id="w1",
                         cache_dir=tmp_path / "cache")
        try:
            with ControlClient(ep, timeout_s=30) as c:
                cid = c.request(SubmitRequest(text=CAMPAIGN)).campaign_id
                assert cid

                def status():  # type: ignore[no-untyped-def]
                    return c.request(StatusRequest(campaign_id=cid))

                end = time.monotonic() + 120
                while status().campaigns[0].evaluations < 4:
                    assert time.monotonic() < end, log.read_text()[-2000:]
                    time.sleep(0.2)
                filler = fill(tmpfs)
                end = time.monotonic() + 60
                while status().memory_error is None:
                    assert time.monotonic() < end, "status never said the memory is not writable"
                    time.sleep(0.2)
                st = status()
                assert "none is lost" in (st.memory_error or "") and "paused" in (st.memory_error or "")
                # dispatch is paused: the campaign does not go on to its end
                told = st.campaigns[0].evaluations
                time.sleep(4)
                st = status()
                # (the 2 jobs running when it happened may still finish, and one result already
                # received may be stored by a write that still found room: CI saw told + 3 once)
                assert st.campaigns[0].state != "done" and st.campaigns[0].evaluations <= told + 3, st.campaigns[0]
                # nothing shown that is not in the file: the count is what the file holds
                q = c.request(QueryRequest(sql="SELECT count(DISTINCT (run_id, iteration)) FROM episodic"))
                assert st.campaigns[0].evaluations == q.rows[0][0], (st.campaigns[0], q.rows)
                assert all(r.state != "done" or r.iteration == 14 for r in st.campaigns[0].runs)
                assert coord.poll() is None
                filler.unlink()
                end = time.monotonic() + 120
                while status().campaigns[0].state != "done":
                    assert time.monotonic() < end, log.read_text()[-3000:]
                    time.sleep(0.3)
                st = status()
                assert st.memory_error is None and st.campaigns[0].evaluations == N_EVALS
        finally:
            stop_process(w)
    text = log.read_text()
    assert "cannot write the memory" in text and "writable again" in text, text[-3000:]
    with MemoryStore.open(db, read_only=True) as store:
        rows = store.evaluations()
        assert len(rows) == N_EVALS, len(rows)
        results = [r for r in store.run_results() if r.campaign_id == cid]
        assert len(results) == 2
        for r in results:  # no result row without all of its run's rows
            assert sum(1 for e in rows if e.run_id == r.run_id) == 14
        assert store.get_campaign(cid).status == "done"  # type: ignore[union-attr]
