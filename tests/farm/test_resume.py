"""Resume: SIGKILL the coordinator process mid-campaign, restart it on the same memory file; the
workers reconnect by themselves and the campaign ends with exactly the results of an
uninterrupted one (same seeds), no evaluation lost or redone. Real processes throughout."""

from __future__ import annotations

import signal
import subprocess
import sys

from coordinator.demo import LocalFarm, start_worker, stop_process, subprocess_env
from memory import MemoryStore
from shared.errors import TransportError
from shared.protocol_control import ControlClient, ListRequest, QueryRequest, StatusRequest, SubmitRequest
from shared.transport import free_tcp_endpoint
from tests import polling
from tests.farm.campaign_results import summary

CAMPAIGN = """
name: resume
known: [elbow_small]
objects: [elbow_large]
known_runs: 2
runs: 1
conditions: [none, bounds]
source: {elbow_large: elbow_small}
sources_first: true
budget: {n_init: 6, n_infill: 4, n_final: 2}
batch_size: 2
attempts: 2
sim: {time_limit_s: 20}
seed: 21
"""
N_EVALS = 4 * 12
EVALUATOR = "trivial:0.05"


def start_coordinator(db, endpoint, log):
    cmd = [sys.executable, "-m", "bofarm", "coordinator", "--db", str(db), "--listen", endpoint]
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=subprocess_env())  # noqa: S603


def wait_for(fn, timeout_s, what):
    """Poll ``fn`` (the coordinator not answering yet counts as not yet)."""
    return polling.wait_for(fn, timeout_s, what, retry_on=(TransportError,))


def ping(ep):
    with ControlClient(ep, timeout_s=5, connect_timeout_s=0.5) as c:
        return c.request(ListRequest()).ok


def test_sigkill_coordinator_and_restart_gives_the_same_results(tmp_path):
    # the uninterrupted reference
    with LocalFarm(workers=2, evaluator=EVALUATOR) as farm:
        farm.wait_for_workers(timeout_s=90)
        with ControlClient(farm.endpoint) as c:
            cid_ref = c.request(SubmitRequest(text=CAMPAIGN)).campaign_id
            wait_for(lambda: c.request(StatusRequest(campaign_id=cid_ref)).campaigns[0].state == "done", 180, "reference")
        ref = summary(farm.service.store, cid_ref)
    assert len(ref[1]) == N_EVALS

    db, ep = tmp_path / "farm.duckdb", free_tcp_endpoint()
    log = open(tmp_path / "coordinator.log", "ab")  # noqa: SIM115
    coord = start_coordinator(db, ep, log)
    workers = [start_worker(ep, tmp_path / f"w{i}.log", evaluator=EVALUATOR, worker_id=f"rw{i}",
                            cache_dir=tmp_path / "assets", extra=["--connect-timeout-s", "-1"]) for i in range(2)]
    try:
        wait_for(lambda: ping(ep), 60, "the coordinator")
        with ControlClient(ep, timeout_s=10) as c:
            wait_for(lambda: len(c.request(StatusRequest()).workers) == 2, 60, "the workers")
            cid = c.request(SubmitRequest(text=CAMPAIGN)).campaign_id

            def n_done():
                return c.request(QueryRequest(sql="SELECT count(*) FROM episodic")).rows[0][0]

            n_before = wait_for(lambda: (n := n_done()) >= 14 and n, 120, "some evaluations")
        coord.send_signal(signal.SIGKILL)
        coord.wait(timeout=10)
        assert n_before < N_EVALS, "the campaign finished before the kill: slow the evaluator down"
        coord = start_coordinator(db, ep, log)
        wait_for(lambda: ping(ep), 60, "the restarted coordinator")
        with ControlClient(ep, timeout_s=10) as c:
            st = wait_for(lambda: (s := c.request(StatusRequest(campaign_id=cid))).campaigns[0].state == "done" and s,
                          180, "the resumed campaign")
            assert {w.worker_id for w in st.workers} == {"rw0", "rw1"}  # reconnected by themselves
        coord.send_signal(signal.SIGTERM)
        assert coord.wait(timeout=30) == 0
    finally:
        for p in [coord, *workers]:
            stop_process(p)
        log.close()
    text = " ".join((tmp_path / "coordinator.log").read_text().split())
    assert "0 unfinished campaign(s) resumed" in text and "1 unfinished campaign(s) resumed" in text, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    with MemoryStore.open(db, read_only=True) as store:
        got = summary(store, cid)
        assert store.get_campaign(cid).status == "done"
    assert len(got[1]) == N_EVALS  # nothing lost, nothing redone
    assert got == ref  # same evaluations (iteration, seed, params, score) and same final results
