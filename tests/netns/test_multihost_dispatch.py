"""Multi-host dispatch over mutual TLS + access control, with real separate network stacks.

A coordinator host (router + the farm's Dispatcher) and two worker hosts (the farm's WorkerNode)
in namespaces the test creates. Mid-evaluation, one worker host's link is cut silently: its job
is re-dispatched to the other worker after the lease; restoring the link lets the worker rejoin
by itself; every job completes exactly once. (The campaign-level version of this test, with
``farm coordinator`` and ``farm worker --security``, waits for the farm: see docs/operations.md.)
"""

from __future__ import annotations

import os
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from shared.security import create_certificates
from tests.netns.netlab import NetLab

ROOT = Path(__file__).resolve().parents[2]
LEASE_S = 3.0
JOBS = 8


def spawn(lab: NetLab, host, tmp: Path, pki: Path, *args: str):  # type: ignore[no-untyped-def]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return lab.spawn(host, [sys.executable, "-m", "tests.netns.farmproc", *args, "--pki", str(pki),
                            "--lease", str(LEASE_S), "--cache", str(tmp / f"cache-{host.name}")],
                     name=f"{host.name}:{args[0]}", env=env, cwd=ROOT)


@pytest.mark.timeout(180)
def test_cut_worker_host_job_redispatched_then_worker_rejoins(netlab: NetLab, tmp_path: Path) -> None:
    pki = tmp_path / "pki"
    create_certificates(pki, coordinator_hosts=["10.213.0.1"], workers=["w1", "w2"], operators=["alice"])
    coord, h1, h2 = netlab.add_host("coord"), netlab.add_host("w1"), netlab.add_host("w2")
    ep = f"tls/{coord.addr}:7447"
    c = spawn(netlab, coord, tmp_path, pki, "coordinator", "--listen", ep, "--jobs", str(JOBS))
    assert c.wait_for(lambda e: e.get("ev") == "ready", 60), c.diagnostics()
    w1 = spawn(netlab, h1, tmp_path, pki, "worker", "--connect", ep, "--worker", "w1")
    w2 = spawn(netlab, h2, tmp_path, pki, "worker", "--connect", ep, "--worker", "w2")
    diag = lambda: c.diagnostics() + w1.diagnostics() + w2.diagnostics()  # noqa: E731
    joined: set[str] = set()
    end = time.monotonic() + 90
    while joined != {"w1", "w2"} and time.monotonic() < end:
        ev = c.wait_for(lambda e: e.get("ev") == "WorkerJoined", 5)
        if ev:
            joined.add(ev["worker_id"])
    assert joined == {"w1", "w2"}, diag()

    c.send("go")
    time.sleep(0.7)  # both slots are evaluating (1.5 s each)
    t_cut = time.monotonic()
    netlab.cut(h1)
    lost = c.wait_for(lambda e: e.get("ev") == "WorkerLost" and e.get("worker_id") == "w1", LEASE_S + 10)
    assert lost, "the coordinator never noticed the silent worker host\n" + diag()
    detect_s = lost["t"] - t_cut
    time.sleep(0.5)
    t_up = time.monotonic()
    netlab.restore(h1)
    back = c.wait_for(lambda e: e.get("ev") == "WorkerJoined" and e.get("worker_id") == "w1", 30)
    assert back, "w1 did not rejoin after its link came back\n" + diag()
    rejoin_s = back["t"] - t_up

    end = time.monotonic() + 60
    while time.monotonic() < end and len({e["job_id"] for e in c.history if e.get("ev") == "JobDone"}) < JOBS:
        time.sleep(0.1)
    done = [e for e in c.history if e.get("ev") == "JobDone"]
    failed = [e for e in c.history if e.get("ev") == "JobFailed"]
    print(f"\n[netns farm] lease {LEASE_S:g} s: silent worker host lost after {detect_s:.2f} s, "
          f"rejoined {rejoin_s:.2f} s after its link came back; done by "
          f"{dict(Counter(e['worker_id'] for e in done))}, re-dispatched {[e['job_id'] for e in failed]}")
    # exactly the expected evaluations: each job once, none poisoned
    assert sorted(Counter(e["job_id"] for e in done).items()) == [(f"r/{i}", 1) for i in range(JOBS)], diag()
    assert not [e for e in failed if e["poisoned"]]
    # the job w1 was running when its link was cut was re-dispatched (attempt 2) and done
    assert [e for e in failed if e["worker_id"] == "w1"], diag()
    redone = {e["job_id"] for e in failed if e["worker_id"] == "w1"}
    assert all(e["attempt_id"] >= 2 for e in done if e["job_id"] in redone)
    # after rejoining, w1 serves again
    assert [e for e in done if e["worker_id"] == "w1" and e["t"] > back["t"]], diag()
    assert detect_s <= LEASE_S + 1.5
