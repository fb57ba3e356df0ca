"""End-to-end tests of the dispatcher with real Zenoh on loopback and real worker processes.

The coordinator side is a router session in the test process owning a Dispatcher; workers are
``farm worker`` processes (``worker.node.launch``) with the deterministic ``trivial`` evaluator.
Helpers here (``Farm``) are reused by the other ``test_dispatch_*`` modules.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from coordinator.dispatch import (
    DispatchConfig,
    Dispatcher,
    JobDone,
    JobFailed,
    JobSpec,
    ResultRejected,
    WorkerJoined,
    WorkerLost,
)
from shared.evaluation import EvalRequest, EvalStatus, SimSettings
from shared.transport import TransportConfig, free_tcp_endpoint, open_session
from worker.evaluators import trivial_score
from worker.node import launch

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(120)


def make_job(i: int, run: str = "r", time_limit_s: float = 5.0, timeout_s: float | None = None, **kw: Any) -> JobSpec:
    params = {f"p{k}": round(0.1 * k + 0.001 * i, 6) for k in range(1, 10)}
    req = EvalRequest(object_name="box", params=params, seed=i, settings=SimSettings(time_limit_s=time_limit_s))
    return JobSpec(
        job_id=f"{run}/{i}",
        campaign_id="c1",
        run_id=run,
        iteration=i,
        request=req,
        timeout_s=timeout_s if timeout_s is not None else time_limit_s + 2.0,
        **kw,
    )


class Farm:
    """A router session + Dispatcher in this process, and worker processes around it."""

    def __init__(self, tmp: Path, config: DispatchConfig) -> None:
        self.tmp = tmp
        self.endpoint = free_tcp_endpoint()
        self.session = open_session(TransportConfig.router(self.endpoint))
        self.dispatcher = Dispatcher(self.session, config)
        self.dispatcher.start()
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.seen: list[Any] = []

    def start_worker(
        self, worker_id: str, slots: int = 1, evaluator: str = "trivial", *extra: str, env: dict[str, str] | None = None
    ) -> subprocess.Popen[bytes]:
        log = open(self.tmp / f"{worker_id}.log", "wb")
        p = launch(
            self.endpoint,
            slots,
            evaluator,
            worker_id=worker_id,
            extra_args=("--cache-dir", str(self.tmp / f"cache-{worker_id}"), *extra),
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})},
            start_new_session=True,  # its own process group: freeze() stops it with its slot processes
        )
        self.procs[worker_id] = p
        return p

    def freeze(self, worker_id: str, sig: int = signal.SIGSTOP) -> None:
        """SIGSTOP (or ``sig``) a worker with its slot processes, like a frozen worker host."""
        try:
            os.killpg(self.procs[worker_id].pid, sig)
        except ProcessLookupError:
            pass

    def thaw(self, worker_id: str) -> None:
        self.freeze(worker_id, signal.SIGCONT)

    def wait_joined(self, *worker_ids: str, timeout: float = 60) -> None:
        want = set(worker_ids)
        self.wait_for(lambda: want <= {w.worker_id for w in self.dispatcher.workers()}, timeout, f"workers {want} joining")

    def wait_for(self, cond: Callable[[], bool], timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                logs = {p.name: p.read_text()[-2000:] for p in self.tmp.glob("*.log")}
                raise AssertionError(f"timed out waiting for {what}; worker logs: {logs}")
            time.sleep(0.01)

    def events_until(self, cond: Callable[[list[Any]], bool], timeout: float = 30) -> list[Any]:
        """Collect events (into self.seen) until cond(self.seen) holds."""
        end = time.monotonic() + timeout
        while not cond(self.seen):
            left = end - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out; events so far: {self.seen[-20:]}")
            try:
                self.seen.append(self.dispatcher.events.get(timeout=min(left, 0.2)))
            except queue.Empty:
                pass
        return self.seen

    def drain_events(self, wait_s: float = 0.3) -> list[Any]:
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            try:
                self.seen.append(self.dispatcher.events.get(timeout=0.05))
            except queue.Empty:
                pass
        return self.seen

    def busy_worker(self, candidates: set[str]) -> str | None:
        for w in self.dispatcher.workers():
            if w.worker_id in candidates and w.busy:
                return w.worker_id
        return None

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                with_suppress_kill(p, signal.SIGCONT)
                p.terminate()
        for p in self.procs.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.dispatcher.close()
        self.session.close()


def with_suppress_kill(p: subprocess.Popen[bytes], sig: int) -> None:
    try:
        os.killpg(p.pid, sig)  # the worker and its slot processes (own process group)
    except ProcessLookupError:
        pass


def of(events: list[Any], cls: type) -> list[Any]:
    return [e for e in events if isinstance(e, cls)]


def n_done(k: int) -> Callable[[list[Any]], bool]:
    return lambda evs: len(of(evs, JobDone)) >= k


@pytest.fixture
def farm(tmp_path: Path) -> Iterator[Farm]:
    f = Farm(tmp_path, DispatchConfig(max_attempts=3, late_reply_grace_s=8.0, handback_backoff_s=0.2))
    try:
        yield f
    finally:
        f.close()


def test_multi_worker_end_to_end(farm: Farm) -> None:
    """Two workers x 2 slots: exactly one correct JobDone per job, spread over both workers."""
    farm.start_worker("w0", 2)
    farm.start_worker("w1", 2)
    farm.wait_joined("w0", "w1")
    assert farm.dispatcher.free_slots() == 4
    jobs = [make_job(i) for i in range(40)]
    for j in jobs:
        farm.dispatcher.submit(j)
    farm.events_until(n_done(40))
    farm.drain_events(0.3)
    done = of(farm.seen, JobDone)
    assert sorted(e.job_id for e in done) == sorted(j.job_id for j in jobs)  # exactly once each
    by_id = {j.job_id: j for j in jobs}
    for e in done:
        assert e.attempt_id == 1
        assert e.outcome.status is EvalStatus.OK
        req = by_id[e.job_id].request
        assert e.outcome.score == trivial_score(req.params, req.seed)
        assert e.outcome.evaluator == "trivial"
    assert {e.worker_id for e in done} == {"w0", "w1"}
    assert of(farm.seen, JobFailed) == [] and of(farm.seen, ResultRejected) == []
    assert {e.worker_id for e in of(farm.seen, WorkerJoined)} == {"w0", "w1"}
    st = farm.dispatcher.stats()
    assert (st.submitted, st.dispatched, st.done, st.rejected) == (40, 40, 40, 0)
    assert sum(w.done for w in farm.dispatcher.workers()) == 40
    assert farm.dispatcher.queued() == 0 and farm.dispatcher.in_flight() == 0
    # clean SIGTERM: both exit 0 and are seen leaving
    for p in farm.procs.values():
        p.terminate()
    assert [p.wait(timeout=15) for p in farm.procs.values()] == [0, 0]
    farm.events_until(lambda evs: len(of(evs, WorkerLost)) == 2, timeout=10)


def test_priority_order_on_one_slot(farm: Farm) -> None:
    """With one slot, queued jobs run by priority (higher first), then submission order."""
    farm.start_worker("w0", 1, "trivial:0.2")
    farm.wait_joined("w0")
    farm.dispatcher.submit(make_job(0))  # occupies the slot
    farm.wait_for(lambda: farm.dispatcher.in_flight() == 1, 10, "first job in flight")
    for i, prio in [(1, 0), (2, 5), (3, 0), (4, 9)]:
        farm.dispatcher.submit(make_job(i, priority=prio))
    farm.events_until(n_done(5))
    order = [e.job_id for e in of(farm.seen, JobDone)]
    assert order == ["r/0", "r/4", "r/2", "r/1", "r/3"]


def test_sigkill_worker_mid_evaluation_is_redone_elsewhere(farm: Farm) -> None:
    """SIGKILL a worker while it evaluates: liveliness DELETE -> requeue -> redone on the other
    worker; exactly one JobDone per job, no poisoning."""
    farm.start_worker("w0", 1, "trivial:1.5")
    farm.start_worker("w1", 1, "trivial:1.5")
    farm.wait_joined("w0", "w1")
    jobs = [make_job(i) for i in range(3)]
    for j in jobs:
        farm.dispatcher.submit(j)
    farm.wait_for(lambda: farm.dispatcher.in_flight() == 2, 10, "two jobs in flight")
    time.sleep(0.3)  # mid-evaluation
    victim = farm.procs["w0"]
    t_kill = time.monotonic()
    victim.send_signal(signal.SIGKILL)
    farm.events_until(lambda evs: bool(of(evs, WorkerLost)), timeout=10)
    detect_s = time.monotonic() - t_kill
    farm.events_until(n_done(3), timeout=30)
    farm.drain_events(0.3)
    done = of(farm.seen, JobDone)
    assert Counter(e.job_id for e in done) == Counter(j.job_id for j in jobs)
    assert all(e.worker_id == "w1" for e in done[-2:])  # after the kill only w1 is left
    failed = of(farm.seen, JobFailed)
    # normally one failed attempt; under heavy load a retry may reach w0 before its liveliness
    # DELETE does (then that get ends with no reply at once) — never more, never poisoned
    assert 1 <= len(failed) <= 2, failed
    assert {f.worker_id for f in failed} == {"w0"} and {f.job_id for f in failed} == {failed[0].job_id}
    assert not any(f.poisoned for f in failed)
    assert all("worker lost" in f.reason or "no reply" in f.reason for f in failed)
    redone = [e for e in done if e.job_id == failed[0].job_id]
    assert redone[0].attempt_id == failed[-1].attempt_id + 1 and redone[0].worker_id == "w1"
    assert of(farm.seen, WorkerLost)[0].worker_id == "w0"
    assert detect_s < 2.0, f"worker loss seen after {detect_s:.3f} s"
    assert [w.worker_id for w in farm.dispatcher.workers()] == ["w1"]


def test_sigstop_lease_expiry_requeues_and_late_reply_is_rejected(farm: Farm) -> None:
    """SIGSTOP a worker mid-evaluation: the attempt's lease expires, the job is redone on the
    other worker; after SIGCONT the frozen worker's reply arrives and is rejected, never applied."""
    # a Zenoh lease (10 s) longer than the freeze: this test is about the *job's* lease; the
    # Zenoh lease (default 4 s) dropping a frozen worker is test_dispatch_recovery's subject
    farm.start_worker("w0", 2, "trivial:0.6", "--lease-s", "10")
    farm.wait_joined("w0")
    job = make_job(0, time_limit_s=1.0, timeout_s=1.5)
    farm.dispatcher.submit(job)
    farm.wait_for(lambda: farm.dispatcher.in_flight() == 1, 10, "job in flight")
    farm.freeze("w0")  # the worker and its slot processes
    try:
        farm.start_worker("w1", 1, "trivial:0.6")
        farm.events_until(lambda evs: bool(of(evs, JobFailed)), timeout=10)
        failed = of(farm.seen, JobFailed)[0]
        assert failed.worker_id == "w0" and "lease expired" in failed.reason and not failed.poisoned
        # w0 missed a lease: its idle second slot gets no new job while it is frozen
        farm.dispatcher.submit(make_job(5, time_limit_s=1.0, timeout_s=1.5))
        farm.wait_joined("w1")
        farm.events_until(n_done(2), timeout=15)
        done = of(farm.seen, JobDone)
        assert {(e.job_id, e.worker_id, e.attempt_id) for e in done} == {("r/0", "w1", 2), ("r/5", "w1", 1)}
        assert len(of(farm.seen, JobFailed)) == 1
    finally:
        farm.thaw("w0")
    farm.events_until(lambda evs: bool(of(evs, ResultRejected)), timeout=10)
    rej = of(farm.seen, ResultRejected)[0]
    assert (rej.job_id, rej.attempt_id, rej.worker_id) == (job.job_id, 1, "w0")
    assert "superseded" in rej.reason
    farm.drain_events(0.5)
    assert len(of(farm.seen, JobDone)) == 2  # the late result was never applied
    assert farm.dispatcher.stats().rejected == 1
    # the thawed worker answered, so it takes jobs again
    for i in range(1, 5):
        farm.dispatcher.submit(make_job(i))
    farm.events_until(n_done(6), timeout=15)
    assert "w0" in {e.worker_id for e in of(farm.seen, JobDone)[2:]}
