"""The farm's own dispatcher and worker node under mutual TLS + access control (loopback):
the legitimate worker serves jobs; a worker holding another worker's certificate cannot
impersonate it (its queryable and liveliness token are denied, so it never joins)."""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest


from coordinator.dispatch import DispatchConfig, Dispatcher, JobDone, JobSpec  # noqa: E402
from shared.evaluation import EvalRequest, SimSettings  # noqa: E402
from shared.security import AccessControlSettings, SecurityConfig, TlsSettings, identity  # noqa: E402
from shared.transport import open_session  # noqa: E402
from tests.security.conftest import Certs  # noqa: E402
from tests.security.zhelpers import free_port, secure_transport_class  # noqa: E402
from worker.node import WorkerConfig, WorkerNode  # noqa: E402

pytestmark = pytest.mark.timeout(120)
STC: Any = secure_transport_class()


def job(i: int) -> JobSpec:
    params = {f"p{k}": round(0.1 * k, 6) for k in range(1, 10)}
    req = EvalRequest(object_name="box", params=params, seed=i, settings=SimSettings(time_limit_s=5.0))
    return JobSpec(job_id=f"r/{i}", campaign_id="c", run_id="r", iteration=i, request=req, timeout_s=10.0)


class Coordinator:
    def __init__(self, certs: Certs) -> None:
        c = identity("coordinator")
        sec = SecurityConfig(
            tls=TlsSettings(root_ca=certs.ca, cert=certs.pem(c), key=certs.key(c), mtls=True),
            access_control=AccessControlSettings(workers=("w1", "w2"), operators=("alice",)),
        )
        self.ep = f"tls/127.0.0.1:{free_port()}"
        self.session = open_session(STC.router(self.ep, security=sec))
        self.dispatcher = Dispatcher(self.session, DispatchConfig(max_attempts=2))
        self.dispatcher.start()
        self.nodes: list[tuple[threading.Event, threading.Thread]] = []

    def worker(self, certs: Certs, tmp: Path, worker_id: str, cert_of: str, evaluator: str = "trivial") -> WorkerNode:
        ident = identity("worker", cert_of)
        sec = SecurityConfig(tls=TlsSettings(root_ca=certs.ca, cert=certs.pem(ident), key=certs.key(ident), mtls=True))
        node = WorkerNode(WorkerConfig(transport=STC.client(self.ep, security=sec), slots=1, evaluator=evaluator,
                                       worker_id=worker_id, cache_dir=tmp / f"cache-{cert_of}"))
        stop = threading.Event()
        t = threading.Thread(target=node.run, args=(stop,), daemon=True)
        t.start()
        self.nodes.append((stop, t))
        assert node.ready.wait(60), "worker node did not start"
        return node

    def close(self) -> None:
        for stop, _ in self.nodes:
            stop.set()
        for _, t in self.nodes:
            t.join(30)
        self.dispatcher.close()
        self.session.close()


@pytest.fixture()
def coord(certs: Certs) -> Iterator[Coordinator]:
    c = Coordinator(certs)
    try:
        yield c
    finally:
        c.close()


def test_worker_serves_jobs_and_cannot_be_impersonated(coord: Coordinator, certs: Certs, tmp_path: Path) -> None:
    # an impostor: worker id w1 but the certificate of w2
    coord.worker(certs, tmp_path, "w1", cert_of="w2", evaluator="python:tests.security.impostor:score")
    time.sleep(1.5)
    assert coord.dispatcher.workers() == [], "a worker joined under another worker's id"
    # the real w1 joins and serves
    coord.worker(certs, tmp_path, "w1", cert_of="w1")
    end = time.monotonic() + 30
    while not coord.dispatcher.workers() and time.monotonic() < end:
        time.sleep(0.02)
    assert [w.worker_id for w in coord.dispatcher.workers()] == ["w1"]
    for i in range(3):
        coord.dispatcher.submit(job(i))
    done: list[JobDone] = []
    end = time.monotonic() + 30
    while len(done) < 3 and time.monotonic() < end:
        try:
            ev = coord.dispatcher.events.get(timeout=0.5)
        except queue.Empty:
            continue
        if isinstance(ev, JobDone):
            done.append(ev)
    assert sorted(e.job_id for e in done) == ["r/0", "r/1", "r/2"]
    assert {e.worker_id for e in done} == {"w1"}
    # served by the real w1 (trivial evaluator), never by the impostor still running beside it
    assert {e.outcome.evaluator for e in done} == {"trivial"}


def test_a_worker_under_access_control_sees_a_coordinator_appear(coord: Coordinator, certs: Certs, tmp_path: Path) -> None:
    """The coordinator's presence token on the hello key passes the access control, so a worker
    identity says the version hello again when a coordinator (re)appears (worker.node)."""
    from coordinator.hello import HelloServer

    node = coord.worker(certs, tmp_path, "w1", cert_of="w1")
    hellos: list[int | None] = []
    check = node._check_version

    def counted(session: object) -> None:
        hellos.append(1)
        check(session)

    node._check_version = counted  # type: ignore[method-assign]
    time.sleep(0.5)
    assert hellos == []  # nothing appeared yet
    server = HelloServer(coord.session)  # a coordinator appears on this router
    try:
        end = time.monotonic() + 15
        while not hellos and time.monotonic() < end:
            time.sleep(0.05)
        assert hellos, "the worker did not see the coordinator's presence token through the access control"
        assert not node.stopping and node.refusal is None  # same version: it serves on
    finally:
        server.close()


def test_the_fate_answer_of_a_gil_holding_hang_passes_the_access_control(
    coord: Coordinator, certs: Certs, tmp_path: Path
) -> None:
    """Issue 17, finding 10 under mTLS + ACL: the worker's TIMEOUT answer on its own fate key
    (``keys.slot_fate``, inside its ``bofarm/v1/worker/ID/**`` grant) reaches the dispatcher."""
    from coordinator.dispatch import JobFailed

    coord.worker(certs, tmp_path, "w1", cert_of="w1", evaluator="python:tests.worker.test_evaluators:plugin_gil_hog")
    end = time.monotonic() + 30
    while not coord.dispatcher.workers() and time.monotonic() < end:
        time.sleep(0.02)
    req = EvalRequest(object_name="box", params={"p1": 0.0}, seed=1, settings=SimSettings(time_limit_s=0.3))
    coord.dispatcher.submit(JobSpec(job_id="h/0", campaign_id="c", run_id="h", iteration=0, request=req, timeout_s=10.0))
    end = time.monotonic() + 30
    ev: Any = None
    while time.monotonic() < end:
        try:
            ev = coord.dispatcher.events.get(timeout=0.5)
        except queue.Empty:
            continue
        if isinstance(ev, JobDone | JobFailed):
            break
    assert isinstance(ev, JobDone), ev
    assert ev.worker_id == "w1" and ev.outcome.status.value == "timeout", ev
    assert "killed the slot process" in (ev.outcome.failure_reason or "")
