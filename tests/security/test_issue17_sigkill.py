"""Issue 17, finding 8: after a SIGKILL the file never shows a run ahead of its rows (it held a
`run_results` row for a run with 4 of its 10 rows). A real coordinator, SIGKILLed at seeded
random moments of a campaign and restarted on the same file; after each kill the file is checked:
every result and every `done` run has all of its iterations, a `done` campaign all of its runs."""

from __future__ import annotations

import random
import signal
import time
from pathlib import Path

import pytest

from coordinator.demo import start_worker, stop_process
from memory import MemoryStore
from shared.protocol_control import ControlClient, StatusRequest, SubmitRequest
from tests.security.attack import coordinator_process

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]

CAMPAIGN = """
name: kill
objects: [elbow_large]
runs: 4
budget: {n_init: 4, n_infill: 4, n_final: 2}
attempts: 1
sim: {time_limit_s: 20}
seed: 13
"""
PER_RUN = 10


def check_file(db: Path, cid: str) -> tuple[int, int]:
    """The invariant; returns (iterations stored, results stored)."""
    with MemoryStore.open(db, read_only=True) as store:
        its: dict[str, set[int]] = {}
        for e in store.evaluations():
            its.setdefault(e.run_id, set()).add(e.iteration)
        results = {r.run_id for r in store.run_results() if r.campaign_id == cid}
        runs = store.list_runs(campaign_id=cid)
        for r in runs:
            if r.run_id in results or r.status == "done":
                assert len(its.get(r.run_id, ())) == PER_RUN, (r.run_id, r.status, sorted(its.get(r.run_id, ())))
            if r.status == "done":
                assert r.run_id in results, r.run_id
        camp = store.get_campaign(cid)
        if camp is not None and camp.status == "done":
            assert len(runs) == 4 and all(r.status == "done" for r in runs)
        return sum(len(v) for v in its.values()), len(results)


def test_sigkill_at_random_moments_never_leaves_a_run_ahead_of_its_rows(tmp_path: Path) -> None:
    rng = random.Random(17)
    db = tmp_path / "farm.duckdb"
    cid = ""
    seen = []
    for round_ in range(6):
        with coordinator_process(tmp_path, db=db) as (ep, coord, log):
            w = start_worker(ep, tmp_path / f"w{round_}.log", slots=2, evaluator="trivial:0.05",
                             worker_id=f"kw{round_}", cache_dir=tmp_path / "cache")
            try:
                with ControlClient(ep, timeout_s=30) as c:
                    if not cid:
                        cid = c.request(SubmitRequest(text=CAMPAIGN)).campaign_id
                        assert cid
                    end = time.monotonic() + 60
                    while not c.request(StatusRequest()).workers:
                        assert time.monotonic() < end, log.read_text()[-2000:]
                        time.sleep(0.1)
                    time.sleep(rng.uniform(0.2, 1.2))  # some evaluations, some results
                    state = c.request(StatusRequest(campaign_id=cid)).campaigns[0].state
                coord.send_signal(signal.SIGKILL)
                coord.wait(timeout=10)
            finally:
                stop_process(w)
        seen.append((state, *check_file(db, cid)))
        if state == "done":
            break
    print("rounds (state, iterations stored, results stored):", seen)
    assert seen[-1][0] == "done" or len(seen) == 6, seen
    assert seen[-1][1] > seen[0][1], seen  # it progressed across the kills
