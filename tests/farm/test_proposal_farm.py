"""Proposal processes in a whole farm: a campaign gives bit-identical results with 1 or 3
proposal processes (and with the in-process proposal thread), also when a proposal process is
SIGKILLed mid-campaign: its ask is recomputed, nothing is recorded twice. Real BO engine
(coordinator.bo.BORun), real DuckDB; the farm test has real worker processes and Zenoh."""

from __future__ import annotations

import os
import signal
import time

from coordinator.demo import LocalFarm
from coordinator.service import Coordinator, CoordinatorConfig, ObjectResolver
from memory import MemoryStore
from shared.objects import ObjectSpec
from shared.protocol_control import ControlClient
from tests.farm.campaign_results import summary
from tests.farm.fakes import FakeDispatcher
from tests.farm.localfarm_client import run_campaign

CAMPAIGN = """
name: procs
objects: [elbow_small, elbow_large]
runs: 2
conditions: [none]
budget: {n_init: 6, n_infill: 4, n_final: 2}
batch_size: 2
sim: {time_limit_s: 20}
seed: 5
"""
N_EVALS = 4 * 12


def in_process_campaign(tmp_path, procs: int, kill_one: bool = False):
    """The campaign on a Coordinator stepped by hand with the in-process fake dispatcher (4 slots)."""
    objs = [ObjectSpec(name=f"obj{i}", mass_kg=0.1, friction=0.5, mesh_sha256=f"{i:064x}") for i in range(2)]
    store = MemoryStore.open(tmp_path / f"p{procs}.duckdb")
    disp = FakeDispatcher(slots=4)
    c = Coordinator(store, disp, resolver=ObjectResolver(store, use_catalogue=False, extra=objs),
                    config=CoordinatorConfig(proposal_procs=procs))
    killed = []
    try:
        cid, _ = c.submit(CAMPAIGN.replace("elbow_small, elbow_large", "obj0, obj1"))
        t0 = time.monotonic()
        while not c.is_idle():
            assert time.monotonic() - t0 < 120, "campaign did not finish"
            c.step(0.01)
            disp.work()
            c.drain_dispatcher()
            if kill_one and not killed and c._pool is not None and c._pool.pids():
                killed.append(c._pool.pids()[0])
                os.kill(killed[0], signal.SIGKILL)
        out = summary(store, cid)
        failures = c._pool.stats.failures if c._pool is not None else 0
        return out, killed, failures, list(c.errors)
    finally:
        c.close()
        store.close()


def test_same_results_with_the_proposal_thread_and_three_processes(tmp_path):
    ref, _, _, _ = in_process_campaign(tmp_path, 0)
    got, killed, failures, errors = in_process_campaign(tmp_path, 3, kill_one=True)
    assert len(ref[1]) == N_EVALS and len(ref[0]) == 4
    assert killed and failures == 1 and not errors  # the killed process's ask was recomputed
    assert got == ref  # bit for bit: params, seeds, scores, final results
    assert len({(e[0], e[1], e[2]) for e in got[1]}) == N_EVALS  # nothing recorded twice


def farm_campaign(procs: int, kill_one: bool = False):
    with LocalFarm(workers=1, slots=4, evaluator="trivial:0.05",
                   coordinator_config=CoordinatorConfig(proposal_procs=procs)) as farm:
        farm.wait_for_workers(timeout_s=90)
        pool = farm.service.coordinator._pool
        killed = []
        with ControlClient(farm.endpoint) as c:
            if kill_one:
                import threading

                def killer():
                    t0 = time.monotonic()
                    while not pool.pids() and time.monotonic() - t0 < 120:
                        time.sleep(0.01)
                    if pool.pids():
                        killed.append(pool.pids()[0])
                        os.kill(killed[0], signal.SIGKILL)

                t = threading.Thread(target=killer)
                t.start()
            cid, st = run_campaign(c, CAMPAIGN)
            if kill_one:
                t.join()
        assert st.state == "done"
        return summary(farm.service.store, cid), killed, pool.stats


def test_a_farm_campaign_is_the_same_with_one_or_three_proposal_processes():
    one, _, stats1 = farm_campaign(1)
    three, killed, stats3 = farm_campaign(3, kill_one=True)
    assert len(one[1]) == N_EVALS and len(one[0]) == 4
    assert stats1.started == 1 and stats3.started >= 2  # three processes did use more than one
    assert killed and stats3.failures == 1
    assert three == one
    assert len({(e[0], e[1], e[2]) for e in three[1]}) == N_EVALS
