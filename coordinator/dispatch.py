"""The dispatcher: puts evaluations on worker slots over Zenoh and turns replies into events.

Transport (measured and chosen, see docs/protocol.md): each job is a Zenoh ``get`` on the key of
one worker slot (:func:`shared.keys.slot_job`), carrying a :class:`shared.protocol.Job`; the
reply *is* the :class:`shared.protocol.JobResult`. One get is open per slot at a time. A get
that ends without a valid reply means the attempt failed (the worker is gone, the get timed
out, or the reply was invalid). Results are never carried by ``put`` (a put made while
disconnected is silently dropped).

Threads: every stimulus (``submit``/``cancel``, and the Zenoh callbacks: liveliness, replies,
get ends) is appended to one FIFO (``_pending``); the state is only touched under ``_lock``, by
whoever drains that FIFO, in order. The thread that posts a stimulus drains it itself when the
lock is free (``acquire(blocking=False)``: it never waits), else it wakes the dispatch thread,
which drains, expires leases and pairs queued jobs with free slots. So an idle dispatcher handles
a ``submit`` on the caller's thread (pairing included: ``session.get`` with a callback returns at
once) and a reply on Zenoh's callback thread (decode, checks, ``JobDone``) — two thread
hand-offs less per job (issue 6, docs/protocol.md) — while a Zenoh callback never pairs jobs
itself (no ``session.get`` from inside Zenoh's network thread: the dispatch thread does that).
The service reads the outcome on :attr:`Dispatcher.events` (a ``queue.SimpleQueue``: ``get``,
``get(timeout=...)``, ``get_nowait`` raising ``queue.Empty``; its hand-off to a waiting consumer
is about half the cost of ``queue.Queue``'s) and never touches the dispatcher's state.

Failure handling:

- worker lost (its liveliness token is deleted: a killed process is seen in ~2 ms, a frozen
  one after its Zenoh lease) -> every in-flight attempt on it fails;
- lease expiry: an attempt still in flight ``JobSpec.timeout_s`` after dispatch fails (a frozen
  or stuck worker whose transport is still up); its slot stays blocked until its get ends, and a
  reply arriving meanwhile is rejected as superseded;
- a get that ends without a valid reply (no queryable, timeout, malformed/invalid reply) fails;
  when it ended with no reply at all from a worker still there, the dispatcher first asks the
  worker's fate queryable (``keys.slot_fate``, the same Job, the slot stays blocked meanwhile): a
  worker that killed the slot at the job's time limit (an evaluator holding the GIL starves the
  slot's own watchdog) answers with the job's TIMEOUT result, which is applied like any reply
  (one TIMEOUT evaluation, not an attempt redone up to ``max_attempts``: issue 17, finding 10);
  no answer within ``fate_timeout_s`` (a crashed slot, an older worker): the attempt fails;
- a failed attempt is re-dispatched as attempt ``n + 1`` (a :class:`JobFailed` with
  ``poisoned=False`` reports it) until ``DispatchConfig.max_attempts`` failures, then
  :class:`JobFailed` with ``poisoned=True`` and the job is dropped;
- a "handed back" reply (worker shutting down, slot busy) re-dispatches without a failure;
- replies for a superseded attempt, duplicates, results for unknown/finished/cancelled jobs,
  malformed messages and invalid results (score out of range or NaN, FAILED with a score, echo
  of ids/params not matching the job) become :class:`ResultRejected` and are counted, never
  applied. An evaluation that ran and FAILED or TIMED OUT is a :class:`JobDone` (it is data).
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import queue
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING, Any

from shared import keys
from shared.errors import FarmError, ProtocolError
from shared.evaluation import EvalOutcome, EvalRequest
from shared.objects import ObjectSpec
from shared.protocol import Job, JobRejected, JobResult, decode_as

if TYPE_CHECKING:  # pragma: no cover
    import zenoh

log = logging.getLogger(__name__)


# --- public types -------------------------------------------------------------------------------
@dataclass(frozen=True)
class JobSpec:
    """One evaluation to run on some worker slot.

    ``timeout_s`` is the lease of each attempt: it must be above the evaluation's time limit
    (``request.settings.time_limit_s``) so a worker that times out can still reply TIMEOUT.
    ``obj`` (optional) travels with the job so the worker's evaluator knows the object's physical
    properties; its mesh is fetched by hash from the AssetServer.
    """

    job_id: str
    campaign_id: str
    run_id: str
    iteration: int
    request: EvalRequest
    timeout_s: float
    priority: int = 0
    obj: ObjectSpec | None = None

    def __post_init__(self) -> None:
        if not self.job_id:
            raise FarmError("JobSpec.job_id must be a non-empty string (e.g. f'{run_id}/{iteration}')")
        if not (isinstance(self.timeout_s, (int, float)) and math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise FarmError(f"JobSpec.timeout_s must be a positive number of seconds, got {self.timeout_s!r}")
        limit = self.request.settings.time_limit_s
        if self.timeout_s <= limit:
            raise FarmError(
                f"job {self.job_id}: timeout_s={self.timeout_s} must be above the evaluation's time "
                f"limit settings.time_limit_s={limit} (the worker needs time to reply TIMEOUT)"
            )
        if self.iteration < 0:
            raise FarmError(f"job {self.job_id}: iteration must be >= 0")


@dataclass(frozen=True)
class JobDone:
    """A valid result: the evaluation ran (its outcome may be OK, FAILED or TIMEOUT)."""

    job_id: str
    attempt_id: int
    worker_id: str
    outcome: EvalOutcome


@dataclass(frozen=True)
class JobFailed:
    """An attempt failed without a result (worker lost, lease expired, no or invalid reply).

    ``poisoned=False``: for information only — the dispatcher has already queued the next attempt.
    ``poisoned=True``: ``max_attempts`` attempts failed; the job is dropped and the run's failure
    policy decides.
    """

    job_id: str
    attempt_id: int
    worker_id: str
    reason: str
    poisoned: bool


@dataclass(frozen=True)
class ResultRejected:
    """A reply that was not applied: late, duplicate, malformed or invalid."""

    job_id: str
    attempt_id: int
    worker_id: str
    reason: str


@dataclass(frozen=True)
class WorkerJoined:
    worker_id: str
    slots: int


@dataclass(frozen=True)
class WorkerLost:
    worker_id: str
    reason: str


Event = JobDone | JobFailed | ResultRejected | WorkerJoined | WorkerLost


@dataclass(frozen=True)
class WorkerStatus:
    worker_id: str
    slots: int
    busy: int
    done: int
    failures: int
    rejected: int
    last_seen: float  # time.time() of the last reply or liveliness change


@dataclass(frozen=True)
class DispatchConfig:
    """Knobs of the dispatcher.

    ``max_attempts``: failed attempts (lost worker, lease expiry, no/invalid reply) before a job
    is poisoned. ``late_reply_grace_s``: each get's timeout is ``timeout_s + late_reply_grace_s``,
    so a late reply within the grace is seen (and rejected as superseded) rather than vanishing;
    the slot stays blocked until its get ends. ``handback_backoff_s``: a slot that handed a job
    back (busy, shutting down) gets no job for this long. ``suspect_backoff_s``: a worker whose get
    ended with no reply at all gets no job for this long (its liveliness DELETE is probably on the
    way; without the pause a retry would burn an attempt on a dead worker). ``finished_memory``: how many finished
    job ids are remembered to tell a duplicate from an unknown job.
    """

    max_attempts: int = 3
    late_reply_grace_s: float = 10.0
    handback_backoff_s: float = 0.5
    suspect_backoff_s: float = 0.5
    finished_memory: int = 100_000
    #: most slots of all workers together; a worker whose join would pass it is ignored (logged)
    max_total_slots: int = 16_384
    #: how long the fate question after a get with no reply waits for the worker's answer
    fate_timeout_s: float = 2.0

    def __post_init__(self) -> None:
        if self.max_attempts < 1:
            raise FarmError("DispatchConfig.max_attempts must be >= 1")
        if self.fate_timeout_s <= 0:
            raise FarmError("DispatchConfig.fate_timeout_s must be > 0 seconds")
        if self.late_reply_grace_s < 0 or self.handback_backoff_s < 0 or self.suspect_backoff_s < 0:
            raise FarmError("DispatchConfig grace/backoff must be >= 0 seconds")


@dataclass(frozen=True)
class DispatchStats:
    submitted: int
    dispatched: int
    done: int
    failed_attempts: int
    poisoned: int
    rejected: int
    handed_back: int
    cancelled: int


# --- internal state ---------------------------------------------------------------------------
class _State(Enum):
    QUEUED = "queued"
    INFLIGHT = "inflight"


@dataclass
class _Job:
    spec: JobSpec
    seq: int
    attempt: int = 0  # last dispatched attempt id (0 = never dispatched)
    failures: int = 0
    state: _State = _State.QUEUED
    slot: tuple[str, int, int] | None = None  # (worker_id, gen, slot) while in flight
    qver: int = 0  # version of its queue entry (lazy deletion)
    last_worker: str = ""


@dataclass
class _Slot:
    index: int
    key: str = ""  # keys.slot_job(worker, index), built once when the worker joins
    job: tuple[str, int] | None = None  # (job_id, attempt) of the open get
    get_open: bool = False
    valid_reply: bool = False
    reject_reason: str | None = None
    backoff_until: float = 0.0
    fate: bool = False  # the get ended with no reply: the worker's fate queryable was asked


@dataclass
class _Worker:
    worker_id: str
    gen: int
    slots: list[_Slot]
    done: int = 0
    failures: int = 0
    rejected: int = 0
    last_seen: float = field(default_factory=time.time)
    suspect_until: float = 0.0  # monotonic; no dispatch before (a get ended without any reply)
    unresponsive: bool = False  # a lease expired on it: no dispatch until it replies again


#: the longest the dispatch thread sleeps without a stimulus (timers set by other threads' drains)
_MAX_WAIT_S = 0.05


class Dispatcher:
    """Dispatches :class:`JobSpec` s to worker slots over ``session``; see the module docstring.

    ``session`` is any open Zenoh session reaching the workers (the coordinator's router
    session); the dispatcher does not close it.
    """

    def __init__(self, session: zenoh.Session, config: DispatchConfig | None = None) -> None:
        self.session = session
        self.config = config or DispatchConfig()
        #: outcomes, in order (SimpleQueue: one semaphore per hand-off, no Condition; issue 6)
        self.events: queue.SimpleQueue[Event] = queue.SimpleQueue()
        self._pending: deque[tuple[Any, ...]] = deque()  # stimuli in arrival order (see the module docstring)
        self._wake = threading.Event()
        self._outbox: list[Event] = []  # events produced by the current holder of _lock
        self._emit_lock = threading.Lock()
        self._lock = threading.Lock()  # guards the state below for readers (workers(), ...)
        self._ids_lock = threading.Lock()
        self._active_ids: set[str] = set()
        self._jobs: dict[str, _Job] = {}
        self._queue: list[tuple[int, int, str, int]] = []  # (-priority, seq, job_id, qver)
        self._n_queued = 0
        self._workers: dict[str, _Worker] = {}
        self._free: deque[tuple[str, int, int]] = deque()  # (worker_id, gen, slot), lazily validated
        self._n_free = 0
        self._backoff: list[tuple[float, str, int, int]] = []  # (until, worker_id, gen, slot)
        self._leases: list[tuple[float, str, int]] = []  # (deadline, job_id, attempt)
        self._fates: list[tuple[str, int, int, str, int]] = []  # fate questions to send (see _on_ended)
        self._finished: OrderedDict[str, tuple[str, int]] = OrderedDict()  # job_id -> (how, last attempt)
        self._gen = itertools.count(1)
        self._seq = itertools.count()
        self._stats = dict.fromkeys(
            ("submitted", "dispatched", "done", "failed_attempts", "poisoned", "rejected", "handed_back", "cancelled"),
            0,
        )
        self._thread: threading.Thread | None = None
        self._liveliness_sub: Any = None
        self.paused = False  # see pause()
        self._closed = False

    # --- public API (any thread) ---------------------------------------------------------------
    def start(self) -> None:
        """Subscribe to worker liveliness (with history) and start the dispatch thread."""
        if self._thread is not None:
            raise FarmError("Dispatcher.start() called twice")
        self._thread = threading.Thread(target=self._loop, name="bofarm-dispatch", daemon=True)
        self._thread.start()
        import zenoh

        self._liveliness_sub = self.session.liveliness().declare_subscriber(
            keys.LIVELINESS_WORKERS, zenoh.handlers.Callback(self._on_liveliness, indirect=False), history=True
        )

    def close(self) -> None:
        """Stop the dispatch thread and undeclare the subscriber; open gets are abandoned."""
        if self._closed:
            return
        self._closed = True
        if self._liveliness_sub is not None:
            try:
                self._liveliness_sub.undeclare()
            except Exception as e:  # session already closed
                log.debug("liveliness undeclare: %s", e)
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def submit(self, job: JobSpec) -> None:
        """Queue ``job`` (thread-safe, non-blocking); it runs when a slot is free.

        Raises :class:`FarmError` if a job with the same ``job_id`` is still queued or running.
        """
        if not isinstance(job, JobSpec):
            raise FarmError(f"submit() takes a JobSpec, got {type(job).__name__}")
        if self._closed:
            raise FarmError("submit() after close(): this dispatcher is stopped")
        with self._ids_lock:
            if job.job_id in self._active_ids:
                raise FarmError(f"job {job.job_id!r} is already queued or running; job ids must be unique")
            self._active_ids.add(job.job_id)
        self._post(("submit", job), pair=True)

    def cancel(self, job_ids: Iterable[str]) -> None:
        """Forget these jobs: queued ones are dropped, a later reply of a running one is rejected."""
        self._post(("cancel", tuple(job_ids)), pair=True)

    def free_slots(self) -> int:
        """Slots of live workers with no open get (including slots in hand-back backoff)."""
        with self._lock:
            return sum(1 for w in self._workers.values() for s in w.slots if not s.get_open)

    def queued(self) -> int:
        """Jobs waiting for a slot (as of the dispatch thread's last step)."""
        with self._lock:
            return self._n_queued

    def in_flight(self) -> int:
        with self._lock:
            return sum(1 for j in self._jobs.values() if j.state is _State.INFLIGHT)

    def workers(self) -> list[WorkerStatus]:
        with self._lock:
            return [
                WorkerStatus(
                    worker_id=w.worker_id,
                    slots=len(w.slots),
                    busy=sum(1 for s in w.slots if s.get_open),
                    done=w.done,
                    failures=w.failures,
                    rejected=w.rejected,
                    last_seen=w.last_seen,
                )
                for w in self._workers.values()
            ]

    def stats(self) -> DispatchStats:
        with self._lock:
            return DispatchStats(**self._stats)

    # --- posting stimuli (any thread) ------------------------------------------------------------
    def _post(self, item: tuple[Any, ...], pair: bool) -> None:
        """Append ``item``; drain at once on this thread if nobody holds the state, else leave it
        to the holder / the dispatch thread. ``pair``: may this thread send gets (not a Zenoh
        callback thread)?"""
        self._pending.append(item)
        if not self._lock.acquire(blocking=False):
            self._wake.set()  # the holder may have drained already: the dispatch thread will
            return
        try:
            if self._closed:
                return
            self._drain()
            if pair:
                self._pump()
            elif (self._n_queued > 0 and self._free) or self._fates:
                self._wake.set()  # jobs to pair / fates to ask: the dispatch thread sends them
        except Exception:  # a bug must not break the caller (a Zenoh callback, the service)
            log.exception("dispatcher: error handling %s", item[0])
        finally:
            self._release_and_flush()

    def _release_and_flush(self) -> None:
        """Release the state, then put the events it produced on :attr:`events`, in order.

        Outside the state lock, so that a consumer woken by an event finds the dispatcher free
        (its next ``submit`` is handled on its own thread); under ``_emit_lock``, taken before the
        state is released, so that events of successive holders never overtake each other."""
        out = self._outbox
        if not out:
            self._lock.release()
            return
        self._outbox = []
        self._emit_lock.acquire()
        self._lock.release()
        try:
            put = self.events.put
            for ev in out:
                put(ev)
        finally:
            self._emit_lock.release()

    def _drain(self) -> None:
        """Handle every pending stimulus in order (caller holds ``_lock``)."""
        pending = self._pending
        while pending:
            item = pending.popleft()
            try:
                self._handle(item)
            except Exception:  # a bug must not stop the others
                log.exception("dispatcher: error handling %s", item[0])

    # --- Zenoh callbacks: post (handled at once when the dispatcher is idle) ----------------------
    def _on_liveliness(self, sample: Any) -> None:
        import zenoh

        self._post(("live", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT), pair=False)

    def _make_handler(self, worker_id: str, gen: int, slot: int, job_id: str, attempt: int) -> Any:
        import zenoh

        post = self._post

        def on_reply(reply: Any) -> None:
            ok = reply.ok
            if ok is not None:
                post(("reply", worker_id, gen, slot, job_id, attempt, True, ok.payload.to_bytes()), False)
            else:
                post(("reply", worker_id, gen, slot, job_id, attempt, False, reply.err.payload.to_bytes()), False)

        def on_end() -> None:
            post(("ended", worker_id, gen, slot, job_id, attempt), False)

        # indirect=False: run on Zenoh's network thread instead of a hand-off thread; these
        # callbacks post (and handle a stimulus in tens of microseconds when the state is free:
        # never a get, never a wait).
        return zenoh.handlers.Callback(on_reply, on_end, indirect=False)

    # --- the dispatch thread ---------------------------------------------------------------------
    def _loop(self) -> None:
        while not self._closed:
            with self._lock:
                timeout = self._next_timer()
            # a post that found the state busy wakes us; so does close(). The cap makes a lease or
            # backoff set by another thread's drain (after we computed timeout) late by <= 50 ms.
            self._wake.wait(_MAX_WAIT_S if timeout is None else min(timeout, _MAX_WAIT_S))
            self._wake.clear()
            if self._closed:  # after close() nobody reads events
                return
            self._lock.acquire()
            try:
                self._drain()
                self._timers()
                self._pump()
            except Exception:  # a bug must not kill the dispatch thread
                log.exception("dispatcher: error in timers/pump")
            finally:
                self._release_and_flush()

    def _next_timer(self) -> float | None:
        deadlines = []
        if self._leases:
            deadlines.append(self._leases[0][0])
        if self._backoff:
            deadlines.append(self._backoff[0][0])
        if not deadlines:
            return None
        return max(0.0, min(deadlines) - time.monotonic())

    def _handle(self, item: tuple[Any, ...]) -> None:
        op = item[0]
        if op == "reply":
            self._on_reply(*item[1:])
        elif op == "ended":
            self._on_ended(*item[1:])
        elif op == "submit":
            self._on_submit(item[1])
        elif op == "live":
            self._on_live(item[1], item[2])
        elif op == "cancel":
            self._on_cancel(item[1])
        else:  # pragma: no cover
            log.error("dispatcher: unknown inbox item %r", op)

    def _emit(self, ev: Event) -> None:
        self._outbox.append(ev)  # put on self.events once the state is released

    # submit / cancel
    def _on_submit(self, spec: JobSpec) -> None:
        job = _Job(spec=spec, seq=next(self._seq))
        self._jobs[spec.job_id] = job
        self._finished.pop(spec.job_id, None)
        self._stats["submitted"] += 1
        self._enqueue(job)

    def _enqueue(self, job: _Job) -> None:
        job.state = _State.QUEUED
        job.slot = None
        job.qver += 1
        heapq.heappush(self._queue, (-job.spec.priority, job.seq, job.spec.job_id, job.qver))
        self._n_queued += 1

    def _on_cancel(self, job_ids: tuple[str, ...]) -> None:
        for jid in job_ids:
            job = self._jobs.get(jid)
            if job is None:
                continue
            if job.state is _State.QUEUED:
                self._n_queued -= 1
            job.qver += 1  # invalidates its queue entry
            self._stats["cancelled"] += 1
            self._finish(jid, "cancelled")

    def _finish(self, job_id: str, how: str) -> None:
        job = self._jobs.pop(job_id, None)
        self._finished[job_id] = (how, job.attempt if job is not None else 0)
        while len(self._finished) > self.config.finished_memory:
            self._finished.popitem(last=False)
        with self._ids_lock:
            self._active_ids.discard(job_id)

    # liveliness
    def _on_live(self, key: str, alive: bool) -> None:
        try:
            worker_id, slots = keys.parse_worker_liveliness(key)
        except ProtocolError as e:
            log.warning("ignoring liveliness token %s: %s", key, e)
            return
        w = self._workers.get(worker_id)
        if alive:
            if w is not None:
                w.last_seen = time.time()
                return
            total = sum(len(x.slots) for x in self._workers.values())
            if total + slots > self.config.max_total_slots:
                log.warning(
                    "ignoring worker %s with %d slots: the farm would have %d slots, more than "
                    "max_total_slots = %d", worker_id, slots, total + slots, self.config.max_total_slots)
                return
            w = _Worker(worker_id=worker_id, gen=next(self._gen), slots=[_Slot(i, keys.slot_job(worker_id, i)) for i in range(slots)])
            self._workers[worker_id] = w
            for s in w.slots:
                self._free.append((worker_id, w.gen, s.index))
                self._n_free += 1
            log.info("worker %s joined with %d slots", worker_id, slots)
            self._emit(WorkerJoined(worker_id, slots))
        elif w is not None:
            del self._workers[worker_id]
            for s in w.slots:
                if s.job is not None and s.get_open:
                    jid, attempt = s.job
                    self._fail_attempt(jid, attempt, worker_id, "worker lost (liveliness token deleted)")
            log.warning("worker %s lost", worker_id)
            self._emit(WorkerLost(worker_id, "liveliness token deleted (process ended, crashed or froze)"))

    # replies
    def _slot(self, worker_id: str, gen: int, slot: int) -> _Slot | None:
        w = self._workers.get(worker_id)
        if w is None or w.gen != gen or slot >= len(w.slots):
            return None
        return w.slots[slot]

    def _reject(self, job_id: str, attempt: int, worker_id: str, reason: str, s: _Slot | None) -> None:
        self._stats["rejected"] += 1
        w = self._workers.get(worker_id)
        if w is not None:
            w.rejected += 1
        if s is not None and s.job == (job_id, attempt):
            s.reject_reason = reason
        log.warning("rejected result of %s attempt %d from %s: %s", job_id, attempt, worker_id, reason)
        self._emit(ResultRejected(job_id, attempt, worker_id, reason))

    def _on_reply(
        self, worker_id: str, gen: int, slot: int, job_id: str, attempt: int, ok: bool, payload: bytes
    ) -> None:
        s = self._slot(worker_id, gen, slot)
        w = self._workers.get(worker_id)
        if w is not None and w.gen == gen:
            w.last_seen = time.time()
            if w.unresponsive:  # it answers again: its idle slots may take jobs
                w.unresponsive = False
                log.info("worker %s responds again", worker_id)
                for other in w.slots:
                    if not other.get_open:
                        self._free.append((worker_id, gen, other.index))
                        self._n_free += 1
        if not ok:
            try:
                msg = decode_as(payload, JobRejected)
                reason = f"worker refused the job: {msg.reason}"
            except ProtocolError as e:
                reason = f"error reply: {e}"
            self._reject(job_id, attempt, worker_id, reason, s)
            return
        try:
            res = decode_as(payload, JobResult)
        except ProtocolError as e:
            self._reject(job_id, attempt, worker_id, f"malformed result: {e}", s)
            return
        job = self._jobs.get(job_id)
        # identity: the reply must answer exactly the get it came on
        if (res.job_id, res.attempt_id, res.worker_id, res.slot) != (job_id, attempt, worker_id, slot):
            self._reject(
                job_id,
                attempt,
                worker_id,
                f"result echoes job {res.job_id!r} attempt {res.attempt_id} from {res.worker_id!r} slot "
                f"{res.slot}, but answers job {job_id!r} attempt {attempt} sent to {worker_id!r} slot {slot}",
                s,
            )
            return
        if job is None:
            how, last = self._finished.get(job_id, ("", 0))
            if how == "done" and last == attempt:
                why = "duplicate result: this attempt's result was already applied"
            elif how == "done":
                why = f"late result of superseded attempt {attempt}: attempt {last} already completed the job"
            elif how:
                why = f"late result of attempt {attempt}: the job was {how}"
            else:
                why = "result for an unknown job"
            self._reject(job_id, attempt, worker_id, why, s)
            return
        if job.attempt != attempt or job.state is not _State.INFLIGHT or job.slot != (worker_id, gen, slot):
            if s is not None and s.valid_reply and s.job == (job_id, attempt):
                why = "duplicate reply for this attempt"
            else:
                why = f"superseded attempt {attempt} (current attempt {job.attempt}, {job.state.value})"
            self._reject(job_id, attempt, worker_id, why, s)
            return
        spec = job.spec
        if (res.campaign_id, res.run_id, res.iteration) != (spec.campaign_id, spec.run_id, spec.iteration):
            self._reject(job_id, attempt, worker_id, "campaign/run/iteration echo does not match the job", s)
            return
        if res.params != spec.request.params:
            self._reject(job_id, attempt, worker_id, "echoed parameters do not match the job's parameters", s)
            return
        if res.disposition == "handed_back":
            self._stats["handed_back"] += 1
            if s is not None:
                s.valid_reply = True
                s.backoff_until = time.monotonic() + self.config.handback_backoff_s
            log.info("job %s attempt %d handed back by %s: %s", job_id, attempt, worker_id, res.reason)
            self._enqueue(job)
            return
        if s is not None:
            s.valid_reply = True
        if w is not None:
            w.done += 1
        self._stats["done"] += 1
        self._finish(job_id, "done")
        self._emit(JobDone(job_id, attempt, worker_id, res.outcome))  # type: ignore[arg-type]

    def _on_ended(self, worker_id: str, gen: int, slot: int, job_id: str, attempt: int) -> None:
        s = self._slot(worker_id, gen, slot)
        reason = "no reply (worker gone, or the get timed out)"
        if s is not None and s.job == (job_id, attempt) and not (s.valid_reply or s.reject_reason or s.fate):
            job = self._jobs.get(job_id)
            if job is not None and job.attempt == attempt and job.state is _State.INFLIGHT:
                # no reply at all: ask the worker what became of it before failing the attempt
                # (sent by the thread that pairs jobs, never from a Zenoh callback)
                s.fate = True
                self._fates.append((worker_id, gen, slot, job_id, attempt))
                return
        if s is not None and s.job == (job_id, attempt):
            s.fate = False
            if s.reject_reason:
                reason = f"invalid reply ({s.reject_reason})"
            elif not s.valid_reply:
                w = self._workers[worker_id]
                w.suspect_until = time.monotonic() + self.config.suspect_backoff_s
            s.get_open = False
            s.job = None
            s.valid_reply = False
            s.reject_reason = None
            now = time.monotonic()
            if s.backoff_until > now:
                heapq.heappush(self._backoff, (s.backoff_until, worker_id, gen, slot))
            else:
                self._free.append((worker_id, gen, slot))
                self._n_free += 1
        self._fail_attempt(job_id, attempt, worker_id, reason)

    def _fail_attempt(self, job_id: str, attempt: int, worker_id: str, reason: str) -> None:
        """The attempt ended without a result: re-dispatch or poison (no-op if not current)."""
        job = self._jobs.get(job_id)
        if job is None or job.attempt != attempt or job.state is not _State.INFLIGHT:
            return
        job.failures += 1
        self._stats["failed_attempts"] += 1
        w = self._workers.get(worker_id)
        if w is not None:
            w.failures += 1
        poisoned = job.failures >= self.config.max_attempts
        log.warning(
            "job %s attempt %d on %s failed (%s)%s",
            job_id, attempt, worker_id, reason, "; poisoned" if poisoned else "; re-dispatching",
        )
        if poisoned:
            self._stats["poisoned"] += 1
            self._finish(job_id, "poisoned")
        else:
            self._enqueue(job)
        self._emit(JobFailed(job_id, attempt, worker_id, reason, poisoned))

    # timers: leases and hand-back backoff
    def _timers(self) -> None:
        now = time.monotonic()
        while self._leases and self._leases[0][0] <= now:
            _, job_id, attempt = heapq.heappop(self._leases)
            job = self._jobs.get(job_id)
            if job is not None and job.attempt == attempt and job.state is _State.INFLIGHT and job.slot:
                worker_id, gen, _ = job.slot
                w = self._workers.get(worker_id)
                if w is not None and w.gen == gen and not w.unresponsive:
                    w.unresponsive = True  # frozen or stuck: no new jobs until it replies again
                    log.warning("worker %s missed a lease; no new jobs until it replies", worker_id)
                self._fail_attempt(job_id, attempt, worker_id, f"lease expired after {job.spec.timeout_s:g} s")
        while self._backoff and self._backoff[0][0] <= now:
            _, worker_id, gen, slot = heapq.heappop(self._backoff)
            s = self._slot(worker_id, gen, slot)
            if s is not None and not s.get_open:
                self._free.append((worker_id, gen, slot))
                self._n_free += 1

    # pairing queued jobs with free slots
    def _pop_job(self) -> _Job | None:
        while self._queue:
            _, _, job_id, qver = heapq.heappop(self._queue)
            job = self._jobs.get(job_id)
            if job is not None and job.qver == qver and job.state is _State.QUEUED:
                self._n_queued -= 1
                return job
        return None

    def _pop_slot(self) -> tuple[_Worker, _Slot] | None:
        while self._free:
            worker_id, gen, i = self._free.popleft()
            self._n_free -= 1
            w = self._workers.get(worker_id)
            if w is None or w.gen != gen:
                continue
            s = w.slots[i]
            if s.get_open:
                continue
            if w.unresponsive:
                continue  # re-added to the free list when it replies again
            if w.suspect_until > time.monotonic():
                heapq.heappush(self._backoff, (w.suspect_until, worker_id, gen, i))
                continue
            return w, s
        return None

    def pause(self, paused: bool) -> None:
        """Hold (True) or release (False) the queued jobs: while held no job is sent to a slot
        (jobs already running finish). The service holds them while its memory cannot be written."""
        if paused != self.paused:
            self.paused = paused
            log.warning("dispatch %s", "paused: queued jobs are held" if paused else "resumed")
            self._wake.set()

    def _send_fates(self) -> None:
        """Ask the fate queryable of each slot whose get ended with no reply (see _on_ended); its
        reply and end come back as the job's own ("reply" / "ended" of the same attempt)."""
        fates, self._fates = self._fates, []
        for worker_id, gen, slot, job_id, attempt in fates:
            job = self._jobs.get(job_id)
            if job is None or job.attempt != attempt or job.state is not _State.INFLIGHT:
                self._pending.append(("ended", worker_id, gen, slot, job_id, attempt))
                continue
            try:
                self.session.get(
                    keys.slot_fate(worker_id, slot),
                    self._make_handler(worker_id, gen, slot, job_id, attempt),
                    payload=self._job_message(job).encode(),
                    timeout=self.config.fate_timeout_s,
                )
            except Exception as e:  # session closed, ...: the attempt fails as it would have
                log.error("fate query to %s slot %d failed: %s", worker_id, slot, e)
                self._pending.append(("ended", worker_id, gen, slot, job_id, attempt))
        if self._pending:
            self._wake.set()

    def _pump(self) -> None:
        if self._fates:
            self._send_fates()
        if self.paused:
            return
        while self._n_queued > 0 and self._free:
            ws = self._pop_slot()
            if ws is None:
                return
            job = self._pop_job()
            if job is None:
                w, s = ws
                self._free.appendleft((w.worker_id, w.gen, s.index))
                self._n_free += 1
                return
            self._send(job, *ws)

    @staticmethod
    def _job_message(job: _Job) -> Job:
        """The wire Job of ``job``'s current attempt."""
        spec = job.spec
        return Job(
            campaign_id=spec.campaign_id,
            run_id=spec.run_id,
            iteration=spec.iteration,
            job_id=spec.job_id,
            attempt_id=job.attempt,
            request=spec.request,
            obj=spec.obj,
            deadline_s=spec.timeout_s,
        )

    def _send(self, job: _Job, w: _Worker, s: _Slot) -> None:
        spec = job.spec
        job.attempt += 1
        job.state = _State.INFLIGHT
        job.slot = (w.worker_id, w.gen, s.index)
        job.last_worker = w.worker_id
        s.job = (spec.job_id, job.attempt)
        s.get_open = True
        s.valid_reply = False
        s.reject_reason = None
        s.fate = False
        msg = self._job_message(job)
        deadline = time.monotonic() + spec.timeout_s
        heapq.heappush(self._leases, (deadline, spec.job_id, job.attempt))
        self._stats["dispatched"] += 1
        import zenoh

        try:
            self.session.get(
                s.key,
                self._make_handler(w.worker_id, w.gen, s.index, spec.job_id, job.attempt),
                payload=msg.encode(),
                timeout=spec.timeout_s + self.config.late_reply_grace_s,
                consolidation=zenoh.ConsolidationMode.NONE,
            )
        except Exception as e:  # session closed, ...: the attempt fails like a get with no reply
            log.error("get to %s slot %d failed: %s", w.worker_id, s.index, e)
            self._pending.append(("ended", w.worker_id, w.gen, s.index, spec.job_id, job.attempt))
            self._wake.set()

