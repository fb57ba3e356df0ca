"""Transport-level recovery: a frozen worker is dropped by Zenoh's lease (the lease *it*
announced), and workers reconnect by themselves to a restarted coordinator (connect retry
0.5 s)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from coordinator.dispatch import DispatchConfig, Dispatcher, JobDone, JobFailed, WorkerJoined, WorkerLost
from shared.transport import TransportConfig, open_session
from tests.farm.test_dispatch import Farm, make_job, n_done, of

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def farm(tmp_path: Path) -> Iterator[Farm]:
    f = Farm(tmp_path, DispatchConfig(max_attempts=3, late_reply_grace_s=5.0))
    try:
        yield f
    finally:
        f.close()


def test_frozen_worker_is_dropped_by_its_zenoh_lease_and_its_job_requeued(farm: Farm) -> None:
    farm.start_worker("w0", 1, "trivial:0.5", "--lease-s", "1.0")
    farm.wait_joined("w0")
    farm.dispatcher.submit(make_job(0, time_limit_s=20.0))  # the job's own lease (22 s) is far away
    farm.wait_for(lambda: farm.dispatcher.in_flight() == 1, 10, "job in flight")
    t0 = time.monotonic()
    farm.freeze("w0")  # the worker and its slot processes, like a frozen host
    try:
        farm.events_until(lambda evs: bool(of(evs, WorkerLost)), timeout=10)
        lost_after = time.monotonic() - t0
        failed = of(farm.seen, JobFailed)
        # whichever Zenoh reports first: the pending get finalised, or the liveliness DELETE
        assert len(failed) == 1 and not failed[0].poisoned
        assert "worker lost" in failed[0].reason or "no reply" in failed[0].reason
        assert lost_after < 3.0, f"frozen worker dropped after {lost_after:.2f} s with a 1 s lease"
        farm.start_worker("w1", 1, "trivial")
        farm.events_until(n_done(1), timeout=20)
        assert of(farm.seen, JobDone)[0].worker_id == "w1"
    finally:
        farm.thaw("w0")
    # the thawed worker reconnects and declares itself again
    farm.events_until(lambda evs: sum(1 for e in evs if isinstance(e, WorkerJoined) and e.worker_id == "w0") >= 2, timeout=15)
    farm.drain_events(0.5)
    assert len(of(farm.seen, JobDone)) == 1  # its stale reply (if any) was not applied


def test_workers_reconnect_to_a_restarted_coordinator(farm: Farm) -> None:
    farm.start_worker("w0", 2, "trivial")
    farm.wait_joined("w0")
    farm.dispatcher.submit(make_job(0))
    farm.events_until(n_done(1))
    # the coordinator goes away ...
    farm.dispatcher.close()
    farm.session.close()
    time.sleep(0.5)
    # ... and comes back on the same endpoint
    t0 = time.monotonic()
    farm.session = open_session(TransportConfig.router(farm.endpoint))
    farm.dispatcher = Dispatcher(farm.session, DispatchConfig())
    farm.dispatcher.start()
    farm.seen = []
    farm.wait_joined("w0", timeout=15)
    rejoin_s = time.monotonic() - t0
    assert rejoin_s < 3.0, f"worker rejoined after {rejoin_s:.2f} s"
    for i in range(1, 5):
        farm.dispatcher.submit(make_job(i))
    farm.events_until(n_done(4), timeout=20)
    assert farm.procs["w0"].poll() is None  # the worker never exited
