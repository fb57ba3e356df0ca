"""Malformed and invalid results are rejected, counted and never applied, while other jobs carry
on; attempts are bounded (poisoning); cancel; bad liveliness tokens are ignored.

A "rogue worker" is a Zenoh client session in the test process that declares a worker token and
a slot queryable and answers each job with the next scripted misbehaviour.
"""

from __future__ import annotations

import json
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from coordinator.dispatch import DispatchConfig, JobDone, JobFailed, ResultRejected, WorkerLost
from shared import keys
from shared.errors import FarmError
from shared.evaluation import EvalOutcome, EvalStatus
from shared.protocol import Job, JobRejected, JobResult, decode_as
from shared.transport import TransportConfig, open_session
from tests.farm.test_dispatch import Farm, make_job, n_done, of

pytestmark = pytest.mark.timeout(120)


def valid_result(job: Job, worker_id: str = "rogue", score: float = 50.0) -> dict[str, Any]:
    res = JobResult(
        campaign_id=job.campaign_id,
        run_id=job.run_id,
        iteration=job.iteration,
        job_id=job.job_id,
        attempt_id=job.attempt_id,
        worker_id=worker_id,
        slot=0,
        params=job.request.params,
        outcome=EvalOutcome(status=EvalStatus.OK, score=score, evaluator="rogue"),
    )
    return res.model_dump(mode="json")


def patched(**changes: Any) -> Callable[[Any, Job], None]:
    def act(query: Any, job: Job) -> None:
        d = valid_result(job)
        for path, value in changes.items():
            node = d
            *head, last = path.split("__")
            for h in head:
                node = node[h]
            node[last] = value
        query.reply(query.key_expr, json.dumps(d).encode())  # json allows NaN: we want to send it

    return act


def raw(payload: bytes) -> Callable[[Any, Job], None]:
    return lambda query, job: query.reply(query.key_expr, payload)


def reply_err(query: Any, job: Job) -> None:
    query.reply_err(JobRejected(worker_id="rogue", reason="no GPU here").encode())


def no_reply(query: Any, job: Job) -> None:
    pass


def twice(query: Any, job: Job) -> None:
    b = json.dumps(valid_result(job)).encode()
    query.reply(query.key_expr, b)
    query.reply(query.key_expr, b)


def hand_back(query: Any, job: Job) -> None:
    d = valid_result(job)
    d.update(disposition="handed_back", outcome=None, reason="rogue is done misbehaving")
    query.reply(query.key_expr, json.dumps(d).encode())


class Rogue:
    """A fake worker with one slot answering jobs from a script (then it leaves)."""

    def __init__(self, endpoint: str, script: list[Callable[[Any, Job], None]], declare_queryable: bool = True) -> None:
        self.script = list(script)
        self.handled = 0
        self.lock = threading.Lock()
        self.session = open_session(TransportConfig.client(endpoint))
        self.queryable = (
            self.session.declare_queryable(keys.slot_job("rogue", 0), self._on_query) if declare_queryable else None
        )
        self.token = self.session.liveliness().declare_token(keys.worker_liveliness("rogue", 1))

    def _on_query(self, query: Any) -> None:
        with query:
            job = decode_as(query.payload.to_bytes(), Job)
            with self.lock:
                act = self.script[self.handled] if self.handled < len(self.script) else self.script[-1]
                self.handled += 1
            act(query, job)

    def leave(self) -> None:
        self.token.undeclare()
        if self.queryable is not None:
            self.queryable.undeclare()

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def farm(tmp_path: Path) -> Iterator[Farm]:
    f = Farm(tmp_path, DispatchConfig(max_attempts=20, late_reply_grace_s=2.0, handback_backoff_s=0.1))
    try:
        yield f
    finally:
        f.close()


SCRIPT: list[tuple[Callable[[Any, Job], None], str | None]] = [
    (raw(b"\x00garbage"), "not valid JSON"),
    (patched(v=99), "protocol version 99"),
    (patched(kind="resultz"), "unknown message kind"),
    (patched(outcome__score=150.0), "less than or equal to 100"),
    (patched(outcome__score=float("nan")), "NaN and Infinity are not allowed"),
    (patched(params__p1=123.0), "parameters do not match"),
    (patched(attempt_id=77), "echoes job"),
    (patched(run_id="other-run"), "does not match the job"),
    (patched(outcome__status="failed"), "must not carry a score"),
    (patched(outcome__status="ok", outcome__score=None), "needs a score"),
    (reply_err, "worker refused the job: no GPU here"),
    (no_reply, None),  # a get that ends without any reply: a failed attempt, nothing to reject
]


def test_malformed_and_invalid_results_are_rejected_while_others_carry_on(farm: Farm) -> None:
    rogue = Rogue(farm.endpoint, [a for a, _ in SCRIPT] + [twice, hand_back])
    try:
        farm.wait_joined("rogue")
        farm.start_worker("w1", 1, "trivial:0.1")
        farm.wait_joined("w1")
        jobs = [make_job(i, time_limit_s=1.0, timeout_s=3.0) for i in range(20)]
        for j in jobs:
            farm.dispatcher.submit(j)
        farm.wait_for(lambda: rogue.handled >= len(SCRIPT) + 2, 30, "the rogue to play its script")
        # its last act (a hand-back) is only played once the dispatcher has taken it in: leaving
        # earlier races the reply (seen once on a loaded machine)
        farm.wait_for(lambda: farm.dispatcher.stats().handed_back >= 1, 30, "the rogue's hand-back")
        rogue.leave()  # from now on only the real worker gets jobs
        farm.events_until(n_done(20), timeout=30)
        farm.drain_events(0.5)
    finally:
        rogue.close()
    done = of(farm.seen, JobDone)
    assert Counter(e.job_id for e in done) == Counter(j.job_id for j in jobs)  # exactly once each
    rogue_done = [e for e in done if e.worker_id == "rogue"]
    assert len(rogue_done) == 1  # only the well-formed "twice" reply was applied, once
    rejected = of(farm.seen, ResultRejected)
    # a job sent to the rogue just before it left fails as "worker lost", and the rogue's late
    # reply to it is then rejected as superseded: correct, and a matter of timing (seen on a
    # loaded machine), so those attempts are not counted
    lost = {(f.job_id, f.attempt_id) for f in of(farm.seen, JobFailed) if f.reason.startswith("worker lost")}
    assert all("superseded" in r.reason for r in rejected if (r.job_id, r.attempt_id) in lost)
    rogue_rej = [r for r in rejected if r.worker_id == "rogue" and (r.job_id, r.attempt_id) not in lost]
    expected = [m for _, m in SCRIPT if m is not None]
    # every scripted misbehaviour was rejected, in order, with a reason saying what was wrong
    for r, marker in zip(rogue_rej, expected, strict=False):
        assert marker in r.reason, (marker, r.reason)
    assert len(rogue_rej) == len(expected) + 1, [(r.attempt_id, r.reason) for r in rogue_rej]
    assert "duplicate" in rogue_rej[-1].reason  # the second copy of the applied reply
    # each scripted failure cost exactly one attempt; nothing was poisoned; w1 did the rest
    failed = [f for f in of(farm.seen, JobFailed) if not f.reason.startswith("worker lost")]
    assert len(failed) == len(SCRIPT) and not any(f.poisoned for f in of(farm.seen, JobFailed))
    assert any("no reply" in f.reason for f in failed)
    for e in done:
        if e.worker_id == "w1":
            assert e.outcome.evaluator == "trivial"
    st = farm.dispatcher.stats()
    assert st.rejected == len(rejected) and st.done == 20 and st.handed_back >= 1


def test_attempts_are_bounded_then_poisoned(farm: Farm, tmp_path: Path) -> None:
    """A job that can never succeed is poisoned after max_attempts, and the others go on."""
    farm.dispatcher.close()
    farm.dispatcher = type(farm.dispatcher)(farm.session, DispatchConfig(max_attempts=3))
    farm.dispatcher.start()
    rogue = Rogue(farm.endpoint, [raw(b"nonsense")])
    try:
        farm.wait_joined("rogue")
        farm.dispatcher.submit(make_job(0, time_limit_s=1.0, timeout_s=2.0))
        farm.events_until(lambda evs: any(isinstance(e, JobFailed) and e.poisoned for e in evs), timeout=20)
    finally:
        rogue.close()
    failed = of(farm.seen, JobFailed)
    assert [f.attempt_id for f in failed] == [1, 2, 3]
    assert [f.poisoned for f in failed] == [False, False, True]
    assert len(of(farm.seen, ResultRejected)) == 3 and not of(farm.seen, JobDone)
    st = farm.dispatcher.stats()
    assert st.poisoned == 1 and st.failed_attempts == 3
    # the poisoned id is free again: resubmitting is allowed (the service decides)
    farm.dispatcher.submit(make_job(0, time_limit_s=1.0, timeout_s=2.0))


def test_token_without_queryable_means_no_reply_and_poison(farm: Farm) -> None:
    """A worker whose queryable is gone: every get ends with no reply -> failed attempts."""
    farm.dispatcher.close()
    farm.dispatcher = type(farm.dispatcher)(farm.session, DispatchConfig(max_attempts=2))
    farm.dispatcher.start()
    rogue = Rogue(farm.endpoint, [no_reply], declare_queryable=False)
    try:
        farm.wait_joined("rogue")
        t0 = time.monotonic()
        farm.dispatcher.submit(make_job(0, time_limit_s=5.0, timeout_s=6.0))
        farm.events_until(lambda evs: any(isinstance(e, JobFailed) and e.poisoned for e in evs), timeout=10)
        assert time.monotonic() - t0 < 3.0  # no queryable: the get ends at once, not at its timeout
    finally:
        rogue.close()
    assert all("no reply" in f.reason for f in of(farm.seen, JobFailed))


def test_cancel_queued_and_running_jobs(farm: Farm) -> None:
    farm.start_worker("w0", 1, "trivial:0.5")
    farm.wait_joined("w0")
    farm.dispatcher.submit(make_job(0))
    farm.wait_for(lambda: farm.dispatcher.in_flight() == 1, 10, "job in flight")
    farm.dispatcher.submit(make_job(1))
    farm.dispatcher.submit(make_job(2))
    farm.dispatcher.cancel(["r/0", "r/1", "nope"])
    farm.events_until(lambda evs: bool(of(evs, ResultRejected)) and bool(of(evs, JobDone)), timeout=10)
    farm.drain_events(0.3)
    assert [e.job_id for e in of(farm.seen, JobDone)] == ["r/2"]
    rej = of(farm.seen, ResultRejected)
    assert [(r.job_id, r.attempt_id) for r in rej] == [("r/0", 1)] and "cancelled" in rej[0].reason
    assert farm.dispatcher.stats().cancelled == 2


def test_duplicate_job_id_is_refused_and_bad_tokens_ignored(farm: Farm) -> None:
    farm.dispatcher.submit(make_job(0))
    with pytest.raises(FarmError, match="already queued or running"):
        farm.dispatcher.submit(make_job(0))
    bad = open_session(TransportConfig.client(farm.endpoint))
    try:
        tok = bad.liveliness().declare_token(f"{keys.PREFIX}/liveliness/worker/evil/slots/zero")
        farm.start_worker("w0", 1)
        farm.wait_joined("w0")
        farm.events_until(n_done(1), timeout=15)
        assert {w.worker_id for w in farm.dispatcher.workers()} == {"w0"}
        tok.undeclare()
    finally:
        bad.close()
    farm.drain_events(0.2)
    assert not of(farm.seen, WorkerLost)
