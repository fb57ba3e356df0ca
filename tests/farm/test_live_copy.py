"""Issue 21, items 1 and 2, end to end with real processes: a coordinator running a small campaign
on real local workers keeps its live copy; a separate process opens it with plain duckdb while it
runs and sees the rows grow, every snapshot consistent (no run ahead of its rows); `farm memory
backup` and `farm report` run in their own processes against the running farm; a coordinator
started on the mid-campaign backup resumes and ends with exactly the uninterrupted run's results."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import duckdb

from coordinator.demo import LocalFarm, subprocess_env
from memory import MemoryStore
from memory.live import live_path
from shared.protocol_control import ControlClient, StatusRequest, SubmitRequest
from tests.farm.test_resume import CAMPAIGN, N_EVALS, summary
from tests.polling import wait_for

ROOT = Path(__file__).resolve().parents[2]
EVALUATOR = "trivial:0.4"  # slow enough that several copies are seen while it runs


def farm_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "bofarm", *args], capture_output=True, text=True,  # noqa: S603
                          env=subprocess_env(), cwd=ROOT, timeout=120, check=False)


def live_count(live: Path) -> int:
    if not live.exists():
        return 0
    c = duckdb.connect(str(live), read_only=True)
    try:
        return int(c.execute("SELECT count(*) FROM episodic").fetchall()[0][0])
    finally:
        c.close()


def wait_until(fn, timeout_s: float, what: str):
    return wait_for(fn, timeout_s, what, poll_s=0.05)


def test_live_copy_backup_and_report_of_a_running_farm_and_resume_from_the_backup(tmp_path: Path) -> None:
    db = tmp_path / "farm.duckdb"
    live = live_path(db)
    stop = tmp_path / "stop-reader"
    reader = subprocess.Popen([sys.executable, str(ROOT / "tests/farm/live_reader.py"), str(live), str(stop)],  # noqa: S603
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=subprocess_env())
    try:
        with LocalFarm(db=db, workers=2, evaluator=EVALUATOR, service_kw={"live_copy_s": 0.3}) as farm:
            farm.wait_for_workers(timeout_s=90)
            with ControlClient(farm.endpoint, timeout_s=10) as c:
                cid = c.request(SubmitRequest(text=CAMPAIGN)).campaign_id
                wait_until(lambda: live_count(live) >= 10, 120, "evaluations in the live copy")
                # an online backup, by another process, while the campaign runs
                res = farm_cli("memory", "backup", str(tmp_path / "backup.duckdb"), "--db", str(db), "--json")
                assert res.returncode == 0, res.stderr
                taken = json.loads(res.stdout)
                assert taken["source"] == str(live)
                assert 10 <= taken["evaluations"] < N_EVALS, "the campaign ended before the backup: slow the evaluator"
                wait_until(lambda: c.request(StatusRequest(campaign_id=cid)).campaigns[0].state == "done", 180,
                           "the campaign")
            wait_until(lambda: live_count(live) == N_EVALS, 30, "the live copy to catch up")
            # `farm report` of the running farm, in its own process: read from the live copy
            res = farm_cli("report", cid, "--out", str(tmp_path / "report"), "--db", str(db))
            assert res.returncode == 0, res.stderr
            assert "live copy" in res.stderr and (tmp_path / "report" / "index.html").exists()
            ref = summary(farm.service.store, cid)
    finally:
        stop.touch()
        out, err = reader.communicate(timeout=30)
    assert reader.returncode == 0, err
    seen = [json.loads(line) for line in out.splitlines()]
    assert not [s for s in seen if "error" in s], seen
    counts = [s["evaluations"] for s in seen]
    assert counts == sorted(counts) and counts[-1] == N_EVALS, counts  # rows only grow
    assert len({n for n in counts if 0 < n < N_EVALS}) >= 3, counts  # seen while the campaign ran
    assert all(v == 0 for s in seen for v in s["bad"].values()), [s for s in seen if any(s["bad"].values())]
    assert len(ref[1]) == N_EVALS

    # restore the mid-campaign backup and resume from it
    restored = tmp_path / "restored" / "farm.duckdb"
    restored.parent.mkdir()
    shutil.copyfile(tmp_path / "backup.duckdb", restored)
    with MemoryStore.open(restored, read_only=True) as mem:
        assert len(mem.evaluations()) == taken["evaluations"]
        assert mem.get_campaign(cid).status == "running"
    with LocalFarm(db=restored, workers=2, evaluator="trivial") as farm:
        assert cid in farm.service.coordinator.campaigns  # resumed
        farm.wait_for_workers(timeout_s=90)
        with ControlClient(farm.endpoint, timeout_s=10) as c:
            wait_until(lambda: c.request(StatusRequest(campaign_id=cid)).campaigns[0].state == "done", 180,
                       "the resumed campaign")
        got = summary(farm.service.store, cid)
    assert got == ref  # same evaluations (iteration, seed, params, score) and same final results
