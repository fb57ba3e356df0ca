"""Issue 17, finding 10: an evaluator that hangs holding the GIL (one long C call: catastrophic
regex backtracking, which no signal or watchdog thread can interrupt).

It used to cost 3 x (limit + 2 s) and was recorded as "job poisoned: no reply (worker gone …)";
and `farm status` then showed 61/60 evaluations after the re-proposal. Now the worker's parent
kills the slot 0.5 s past the limit and answers the job TIMEOUT itself (asked by the coordinator
on the slot's fate key): one TIMEOUT row, no failed attempt, the iteration re-proposed, the status
count equal to the budget. A real `farm coordinator` and `farm worker` on loopback Zenoh."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from coordinator.demo import start_worker, stop_process
from memory import MemoryStore
from shared.protocol_control import ControlClient, StatusRequest, SubmitRequest
from tests.security.attack import coordinator_process

pytestmark = pytest.mark.timeout(240)

LIMIT_S = 1.0
CAMPAIGN = f"""
name: hang
objects: [elbow_large]
runs: 1
budget: {{n_init: 4, n_infill: 2, n_final: 2}}
attempts: 1
sim: {{time_limit_s: {LIMIT_S}}}
seed: 8
"""
TOTAL = 4 + 2 + 2


def test_a_gil_holding_hang_is_one_timeout_then_reproposed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BOFARM_TEST_HOG_MARK", str(tmp_path / "hogged"))  # the worker's first evaluation hangs
    db = tmp_path / "farm.duckdb"
    wlog = tmp_path / "w.log"
    with coordinator_process(tmp_path, db=db) as (ep, coord, log):
        w = start_worker(ep, wlog, slots=1, evaluator="python:tests.worker.test_evaluators:plugin_gil_hog_once",
                         worker_id="hw1", cache_dir=tmp_path / "cache")
        try:
            with ControlClient(ep, timeout_s=30) as c:
                end = time.monotonic() + 90
                while not c.request(StatusRequest()).workers:
                    assert time.monotonic() < end, wlog.read_text()[-2000:]
                    time.sleep(0.2)
                cid = c.request(SubmitRequest(text=CAMPAIGN)).campaign_id
                assert cid
                seen = []
                end = time.monotonic() + 150
                while True:
                    info = c.request(StatusRequest(campaign_id=cid)).campaigns[0]
                    seen.append((info.evaluations, info.planned_evaluations))
                    if info.state == "done":
                        break
                    assert time.monotonic() < end, log.read_text()[-3000:] + wlog.read_text()[-2000:]
                    time.sleep(0.2)
                assert (info.evaluations, info.planned_evaluations) == (TOTAL, TOTAL), info
                assert all(e <= p for e, p in seen), seen  # never "9/8"
                assert info.runs[0].iteration == TOTAL and info.runs[0].total == TOTAL
                workers = c.request(StatusRequest()).workers
                assert [(x.worker_id, x.failures) for x in workers] == [("hw1", 0)]  # not a lost or failing worker
                ctext = log.read_text()  # (before the worker stops: then it is "lost")
        finally:
            stop_process(w)
        assert coord.poll() is None
    assert (tmp_path / "hogged").exists()
    bad = [ln for ln in ctext.splitlines() if any(k in ln for k in ("no reply", "poisoned", "lost", "failed"))]
    assert not bad, bad
    assert "its watchdog could not run): killing it" in wlog.read_text()
    with MemoryStore.open(db, read_only=True) as store:
        rows = sorted(store.evaluations(), key=lambda e: (e.iteration, e.attempt_id))
    timeouts = [e for e in rows if e.outcome.status.value == "timeout"]
    assert len(timeouts) == 1, [(e.iteration, e.attempt_id, e.outcome.status) for e in rows]  # recorded once
    t = timeouts[0]
    reason = t.outcome.failure_reason or ""
    assert f"{LIMIT_S:g} s time limit" in reason and "killed the slot process" in reason, reason
    assert t.worker_id == "hw1" and t.attempt_id == 0
    assert LIMIT_S <= (t.outcome.wall_s or 0) < LIMIT_S + 2.0  # not 3 x (limit + 2 s)
    # the iteration was re-proposed and evaluated; every other iteration once; nothing poisoned
    assert [(e.iteration, e.attempt_id) for e in rows if e.iteration == t.iteration] == [(t.iteration, 0), (t.iteration, 1)]
    assert len(rows) == TOTAL + 1 and len({e.iteration for e in rows}) == TOTAL
    assert not any("poisoned" in (e.outcome.failure_reason or "") for e in rows)
