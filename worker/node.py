"""The worker process: a Zenoh client serving evaluation jobs on N slots.

Structure (why: docs/protocol.md, "Worker"): each **slot** is a process started with the
``spawn`` context (forking after a Zenoh session exists deadlocks) that opens **its own** Zenoh
client session (with the worker's transport and security settings) and declares the queryable
of its own slot key (``keys.slot_job(worker_id, i)``, *complete*): a job's get reaches the slot
process directly, which evaluates it on its main thread and replies itself. No pipe, no parent
thread on a job's path.

The **parent** process owns the worker's identity on the farm: the version hello (before
anything is declared, and again whenever a coordinator appears later: a restart or an upgrade;
one of another protocol version stops the worker with the refusal), a *fallback* queryable on
``keys.worker_slot_jobs`` (not complete: Zenoh routes a get to it only when no slot queryable matches — an unknown slot gets a
:class:`~shared.protocol.JobRejected`, a slot that is restarting or gone during shutdown hands
the job back), and the worker's liveliness token (``keys.worker_liveliness``), declared only
after every slot has declared its queryable. It supervises the slots: a dead slot process is
restarted; a slot still busy past its job's time limit (plus :data:`BACKSTOP_S`) is killed
(the slot's own watchdog should have replied TIMEOUT first: an evaluator that holds the GIL starves
it). The killed job's get then ends without a reply, and the coordinator asks the parent's *fate*
queryable (``keys.slot_fate``, with the same Job): the parent answers with the job's TIMEOUT
result, so such a hang is one TIMEOUT evaluation, not a failed attempt redone (issue 17,
finding 10). Each slot shares with the parent, in shared memory, the time limit of its running job
as a monotonic time (``busy_until``) and which job attempt that is (:func:`job_ident`). Slots share the content-addressed
asset cache directory (atomic writes) and fetch assets themselves over their own session.

In a slot: the Zenoh callback only decodes and answers what needs no work (undecodable job:
error reply; busy slot or shutting down: ``handed_back``); the job goes to the main thread by a
queue. A watchdog thread (every :data:`_WATCH_S`) enforces the time limit: it replies TIMEOUT
and ends the slot process (the parent starts a fresh one), and at the drain deadline it hands
the running job back. A slot process that dies during an evaluation (a crash in the evaluator)
cannot reply: the coordinator's get ends without a reply, which is a failed attempt, redone up
to ``max_attempts`` times (then poisoned: recorded as FAILED by the run).

Shutdown (SIGTERM/SIGINT -> :meth:`WorkerNode.request_stop`): the parent tells every slot to
stop; slots hand new jobs back, let a running one finish for ``drain_s`` seconds, then hand it
back (a second signal hands back at once); once every slot has drained, the parent undeclares
its token (the coordinator stops sending), ends the slots, undeclares its fallback queryable and
closes its session in ``finally`` (a process only exits after its Zenoh session is closed).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import json
import logging
import math
import multiprocessing
import multiprocessing.connection
import os
import queue
import re
import signal
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shared import keys
from shared.errors import ConfigError, FarmError, ProtocolError
from shared.evaluation import EvalOutcome, EvalStatus
from shared.protocol import PROTOCOL_VERSION, Job, JobRejected, JobResult, decode_as
from shared.transport import TransportConfig, open_session, open_session_entries
from worker.assets import AssetCache, default_cache_dir, zenoh_fetcher
from worker.evaluators import EvalContext, load_evaluator, run_evaluation

log = logging.getLogger(__name__)

_SPAWN = multiprocessing.get_context("spawn")
#: how often a slot's watchdog looks at the running job's time limit and the drain deadline
_WATCH_S = 0.05
#: how often the parent supervises its slots
_SUPERVISE_S = 0.1
#: the parent kills a slot still busy this long after its job's time limit and answers the job
#: TIMEOUT itself (on the fate key): the slot's own watchdog replies at the limit unless the
#: evaluator holds the GIL (a C loop), which starves it (issue 17, finding 10)
BACKSTOP_S = 0.5
#: how long a (re)started slot process may take to say ``ready`` before it is killed and tried again
_START_TIMEOUT_S = 120.0
#: fate answers kept per slot (the coordinator asks once, right after the get ended)
_FATES_KEPT = 4


def job_ident(job_id: str, attempt_id: int) -> bytes:
    """16 bytes naming one attempt of one job: what a slot shares with its parent (a fixed size)."""
    return hashlib.blake2b(f"{attempt_id}\0{job_id}".encode("utf-8", "surrogatepass"), digest_size=16).digest()


def default_worker_id() -> str:
    host = re.sub(r"[^A-Za-z0-9_.\-]", "-", socket.gethostname())[:80] or "worker"
    return f"{host}-{os.getpid()}"


@dataclass(frozen=True)
class WorkerConfig:
    """Settings of one worker process (``farm worker`` options)."""

    transport: TransportConfig
    slots: int = 1
    evaluator: str = "pybullet"
    worker_id: str | None = None
    cache_dir: Path | None = None
    drain_s: float = 10.0
    asset_timeout_s: float = 30.0
    #: how long to retry the version hello while the coordinator starts (shared.protocol)
    hello_wait_s: float = 0.5

    def __post_init__(self) -> None:
        if not isinstance(self.slots, int) or not 1 <= self.slots <= keys.MAX_SLOTS:
            raise ConfigError(f"slots must be an integer in 1..{keys.MAX_SLOTS}, got {self.slots!r}")
        if not (math.isfinite(self.drain_s) and self.drain_s >= 0):
            raise ConfigError("drain_s must be >= 0 seconds")
        if self.worker_id is not None:
            try:
                keys.check_id(self.worker_id)
            except ProtocolError as e:
                raise ConfigError(str(e)) from None


@dataclass(frozen=True)
class SlotSpec:
    """What a slot process is started with (passed by ``spawn``, never on the wire)."""

    worker_id: str
    index: int
    evaluator: str
    #: the worker's ``TransportConfig.to_json5()`` (its security settings included)
    zenoh_entries: dict[str, Any]
    endpoints: tuple[str, ...]
    cache_dir: Path
    asset_timeout_s: float
    log_level: int = logging.WARNING
    log_formatter: logging.Formatter | None = None


def _result(job: Job, worker_id: str, slot: int, **kw: Any) -> JobResult:
    return JobResult(
        campaign_id=job.campaign_id,
        run_id=job.run_id,
        iteration=job.iteration,
        job_id=job.job_id,
        attempt_id=job.attempt_id,
        worker_id=worker_id,
        slot=slot,
        params=job.request.params,
        **kw,
    )


#: ``json.dumps(..., allow_nan=False)`` without building a new encoder per call (same output)
_STRICT_JSON = json.JSONEncoder(allow_nan=False).encode


def done_result_bytes(job: Job, worker_id: str, slot: int, outcome_json: bytes) -> bytes:
    """The JSON of a ``done`` :class:`JobResult` with ``outcome_json`` (an ``EvalOutcome``'s
    ``model_dump_json``) spliced in, built without a model object (the hot path: the dispatcher
    validates every result anyway; ``tests/worker/test_node.py`` checks it decodes)."""
    head = _STRICT_JSON(
        {
            "v": PROTOCOL_VERSION,
            "kind": "result",
            "campaign_id": job.campaign_id,
            "run_id": job.run_id,
            "iteration": job.iteration,
            "job_id": job.job_id,
            "attempt_id": job.attempt_id,
            "worker_id": worker_id,
            "slot": slot,
            "params": job.request.params,
            "disposition": "done",
        }
    )
    return head[:-1].encode() + b', "outcome": ' + outcome_json + b"}"


# --- the slot process ---------------------------------------------------------------------------
def _answer(query: Any, handler: Callable[[Any], None], what: str) -> None:
    """Run a queryable's ``handler`` on ``query``; a bug in it is logged, never raised into the
    Zenoh session, and the query is always dropped (its reply stream ended)."""
    try:
        handler(query)
    except Exception:  # a bug here must not stall the session
        log.exception("error answering %s", what)
    finally:
        with contextlib.suppress(Exception):
            query.drop()


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent dies (best effort elsewhere)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class _Running:
    """The job a slot is running: who replies (main thread or watchdog) is decided under the lock."""

    __slots__ = ("query", "job", "t0", "deadline")

    def __init__(self, query: Any, job: Job) -> None:
        self.query, self.job = query, job
        self.t0 = time.monotonic()
        self.deadline = math.inf


class _Slot:
    """Inside a slot process: the queryable, the evaluation loop, the watchdog, the control pipe.

    Pipe to the parent (bytes): slot -> parent ``ready`` (queryable declared), ``drained``
    (stopping and idle: nothing will be replied any more); parent -> slot ``stop DEADLINE``
    (hand new jobs back; hand the running one back at the monotonic time DEADLINE) and ``exit``.
    ``busy_until`` (shared with the parent) is the running job's time limit as a monotonic time,
    0 when idle: the parent's backstop; ``running_ident`` (shared, 16 bytes) is that job's
    :func:`job_ident`, written only while ``busy_until`` is 0 (so the parent reads a consistent
    one when ``busy_until`` did not change around its read).
    """

    def __init__(self, spec: SlotSpec, conn: Any, busy_until: Any, running_ident: Any) -> None:
        self.spec = spec
        self.conn = conn
        self.busy_until = busy_until
        self.running_ident = running_ident
        self.key = keys.slot_job(spec.worker_id, spec.index)
        self.evaluator = load_evaluator(spec.evaluator)
        self.lock = threading.Lock()
        self.send_lock = threading.Lock()
        self.busy = False
        self.running: _Running | None = None
        self.stopping = False
        self.drain_deadline = math.inf
        self.q: queue.SimpleQueue[tuple[Any, Job] | None] = queue.SimpleQueue()
        self.exit_now = threading.Event()
        self.session: Any = None
        self.qbl: Any = None
        self.cache: AssetCache | None = None

    def send(self, msg: bytes) -> None:
        with self.send_lock, contextlib.suppress(OSError):
            self.conn.send_bytes(msg)

    # Zenoh callback (the session's network thread): decode, answer what needs no work, enqueue
    def on_query(self, query: Any) -> None:
        try:
            self._route(query)
        except Exception:  # a bug here must not stall the session
            log.exception("slot %d: error routing a query", self.spec.index)
            with contextlib.suppress(Exception):
                query.drop()

    def _route(self, query: Any) -> None:
        sid, idx = self.spec.worker_id, self.spec.index
        payload = query.payload
        job: Job | None = None
        reason = "job query without a payload" if payload is None else None
        if payload is not None:
            try:
                job = decode_as(payload.to_bytes(), Job)
            except ProtocolError as e:
                reason = str(e)
        if job is None:
            log.warning("slot %d refusing query on %s: %s", idx, query.key_expr, reason)
            query.reply_err(JobRejected(worker_id=sid, reason=str(reason)).encode())
            query.drop()
            return
        with self.lock:
            if self.stopping:
                reason = "worker shutting down"
            elif self.busy:
                reason = f"slot {idx} is busy with another job"
            else:
                self.busy = True
                self.q.put((query, job))
                return
        query.reply(query.key_expr, _result(job, sid, idx, disposition="handed_back", reason=reason).encode())
        query.drop()

    # the main thread
    def serve(self) -> None:
        import zenoh

        spec = self.spec
        self.session = open_session_entries(spec.zenoh_entries, "client", spec.endpoints)
        self.cache = AssetCache(spec.cache_dir, zenoh_fetcher(self.session, spec.asset_timeout_s))
        qbl = self.qbl = self.session.declare_queryable(
            self.key, zenoh.handlers.Callback(self.on_query, indirect=False), complete=True
        )
        threading.Thread(target=self._control, name="bofarm-slot-control", daemon=True).start()
        threading.Thread(target=self._watchdog, name="bofarm-slot-watchdog", daemon=True).start()
        self.send(b"ready")
        try:
            while True:
                item = self.q.get()
                if item is None:
                    break
                self._run(*item)
            self.send(b"drained")
            self.exit_now.wait()
        finally:
            with contextlib.suppress(Exception):
                qbl.undeclare()
            self.session.close()

    def _run(self, query: Any, job: Job) -> None:
        spec = self.spec
        cur = _Running(query, job)
        with self.lock:
            self.running = cur
        mesh: Path | None = None
        try:
            if job.request.object_hash:
                suffix = "." + job.obj.mesh_format if job.obj is not None else ""
                try:
                    if self.cache is None:
                        raise FarmError("the slot's asset cache is not open")
                    mesh = self.cache.get(job.request.object_hash, suffix)
                except Exception as e:  # AssetError, TransportError, ...: the job cannot run here
                    if self._take(cur):
                        query.reply_err(
                            JobRejected(
                                worker_id=spec.worker_id, reason=f"asset {job.request.object_hash}: {e}",
                                job_id=job.job_id, attempt_id=job.attempt_id,
                            ).encode()
                        )
                        query.drop()
                    return
            limit = job.time_limit_s
            self.running_ident.raw = job_ident(job.job_id, job.attempt_id)  # before busy_until
            cur.t0 = time.monotonic()
            cur.deadline = cur.t0 + limit
            self.busy_until.value = cur.deadline
            ctx = EvalContext(
                request=job.request, obj=job.obj, mesh_file=mesh, time_limit_s=limit,
                job_id=job.job_id, attempt_id=job.attempt_id,
            )
            out = run_evaluation(self.evaluator, ctx)
            body = done_result_bytes(job, spec.worker_id, spec.index, out.model_dump_json().encode())
        except Exception as e:  # never leave a query unanswered because of a bug
            log.exception("slot %d: error running job %s", spec.index, job.job_id)
            if self._take(cur):
                with contextlib.suppress(Exception):
                    query.reply_err(JobRejected(worker_id=spec.worker_id, reason=f"worker error: {e}").encode())
                    query.drop()
            return
        # free the slot BEFORE the reply: the reply ends the coordinator's get, which sends this
        # slot its next job at once (arriving before the slot was freed, it was handed back)
        if self._take(cur):
            query.reply(query.key_expr, body)
            query.drop()

    def _take(self, cur: _Running, free: bool = True) -> bool:
        """Become the one who answers ``cur`` (False: the watchdog already did)."""
        with self.lock:
            if self.running is not cur:
                return False
            self.running = None
            if free:
                self.busy = False
                self.busy_until.value = 0.0
            return True

    # the watchdog thread: time limit and drain deadline of the running job
    def _watchdog(self) -> None:
        spec = self.spec
        while not self.exit_now.wait(_WATCH_S):
            with self.lock:
                cur = self.running
            if cur is None:
                continue
            now = time.monotonic()
            if now >= cur.deadline:
                if not self._take(cur, free=False):  # busy stays set: this process ends now
                    continue
                log.warning("slot %d: job %s ran past its %g s time limit: replying TIMEOUT, restarting the slot",
                            spec.index, cur.job.job_id, cur.job.time_limit_s)
                outcome = EvalOutcome(
                    status=EvalStatus.TIMEOUT,
                    failure_reason=f"evaluation ran past its {cur.job.time_limit_s:g} s time limit; slot process killed",
                    wall_s=now - cur.t0,
                    settings_fingerprint=cur.job.request.settings.fingerprint(),
                    evaluator=spec.evaluator,
                )
                self._reply_and_end(cur, _result(cur.job, spec.worker_id, spec.index, outcome=outcome))
            elif self.stopping and now >= self.drain_deadline:
                if not self._take(cur, free=False):
                    continue
                res = _result(cur.job, spec.worker_id, spec.index, disposition="handed_back",
                              reason="worker shutting down; evaluation interrupted")
                self._reply_and_end(cur, res, drained=True)

    def _reply_and_end(self, cur: _Running, res: JobResult, drained: bool = False) -> None:
        """Reply for an evaluation that is still running, then end this process (the only way to
        stop an evaluator); the parent restarts the slot unless the worker is stopping."""
        if not drained:
            # undeclared before the reply (same session: the router sees it first), so the next
            # job, sent as soon as this reply ends the get, meets the parent's fallback queryable
            # (a hand-back) and not this closing session (no reply at all: a failed attempt)
            with contextlib.suppress(Exception):
                self.qbl.undeclare()
        with contextlib.suppress(Exception):
            cur.query.reply(cur.query.key_expr, res.encode())
            cur.query.drop()
        if drained:
            self.send(b"drained")
            self.exit_now.wait()
        with contextlib.suppress(Exception):
            self.session.close()  # flushes the reply
        os._exit(0)

    # the control thread: messages from the parent
    def _control(self) -> None:
        while True:
            try:
                msg = self.conn.recv_bytes()
            except (EOFError, OSError):  # the parent is gone
                os._exit(1)
            if msg.startswith(b"stop"):
                with self.lock:
                    self.drain_deadline = float(msg.split()[1])
                    first = not self.stopping
                    self.stopping = True
                if first:
                    self.q.put(None)  # after the job already queued, if any
            elif msg == b"exit":
                self.exit_now.set()


def slot_main(
    conn: multiprocessing.connection.Connection, spec: SlotSpec, busy_until: Any, running_ident: Any
) -> None:
    """Entry point of a slot process (see :class:`_Slot`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when slots stop
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _die_with_parent()
    root = logging.getLogger()
    if not root.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(spec.log_formatter or logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s"))
        root.addHandler(handler)
    root.setLevel(spec.log_level)
    try:
        slot = _Slot(spec, conn, busy_until, running_ident)  # loads the evaluator while the parent says hello
    except Exception as e:
        conn.send_bytes(f"error: {e}".encode())
        return
    try:
        go = conn.recv_bytes()  # the parent passed the version hello
    except (EOFError, OSError):
        return
    if go != b"go":
        return
    try:
        slot.serve()
    except Exception as e:
        log.exception("slot %d of %s failed", spec.index, spec.worker_id)
        with contextlib.suppress(OSError):
            conn.send_bytes(f"error: {e}".encode())


class _SlotProcess:
    """Parent-side handle of one slot process."""

    def __init__(self, spec: SlotSpec) -> None:
        self.spec = spec
        self.index = spec.index
        self.proc: Any = None
        self.conn: multiprocessing.connection.Connection | None = None
        self.busy_until = _SPAWN.RawValue("d", 0.0)
        self.running_ident = _SPAWN.RawArray("c", 16)
        self.restarts = -1
        self.drained = False
        #: monotonic time of a (re)start whose ``ready`` the supervisor still waits for, else 0
        self.starting_since = 0.0

    def start(self, go: bool = True) -> None:
        """Spawn the slot process; ``go=False``: it loads its evaluator and waits for :meth:`go`
        before it opens its session (the parent's version hello comes first)."""
        parent, child = _SPAWN.Pipe(duplex=True)
        self.busy_until.value = 0.0
        self.drained = False
        proc = _SPAWN.Process(
            target=slot_main, args=(child, self.spec, self.busy_until, self.running_ident), name=f"bofarm-slot-{self.index}", daemon=True
        )
        proc.start()
        child.close()
        self.proc, self.conn = proc, parent
        self.restarts += 1
        if go:
            self.go()

    def go(self) -> None:
        self.send(b"go")

    def wait_ready(self, timeout_s: float = 120.0) -> None:
        """Block until the slot process has its session and queryable (it sends ``ready``)."""
        conn = self.conn
        if conn is None or not conn.poll(timeout_s):
            raise FarmError(f"slot process {self.index} did not start within {timeout_s:g} s")
        try:
            msg = conn.recv_bytes()
        except (EOFError, OSError):
            code = self.proc.exitcode if self.proc is not None else None
            raise FarmError(
                f"slot process {self.index} died while loading evaluator {self.spec.evaluator!r} (exit code {code})"
            ) from None
        if msg != b"ready":
            raise FarmError(f"slot process {self.index}: {msg[:300].decode('utf-8', 'replace')}")

    def poll_ready(self) -> bool:
        """Non-blocking :meth:`wait_ready` (the supervisor's restarts): True once ``ready`` came."""
        conn = self.conn
        if conn is not None and conn.poll(0):
            self.wait_ready(0)  # reads the message: ready, or raises with what went wrong
            return True
        if not self.alive():
            code = self.proc.exitcode if self.proc is not None else None
            raise FarmError(f"slot process {self.index} ended while starting (exit code {code})")
        return False

    def send(self, msg: bytes) -> None:
        if self.conn is not None:
            with contextlib.suppress(OSError):
                self.conn.send_bytes(msg)

    def poll_drained(self) -> bool:
        """True once the slot said ``drained`` or is gone."""
        if self.drained or not self.alive():
            return True
        conn = self.conn
        try:
            while conn is not None and conn.poll(0):
                if conn.recv_bytes() == b"drained":
                    self.drained = True
        except (EOFError, OSError):
            return True
        return self.drained

    def alive(self) -> bool:
        return self.proc is not None and self.proc.is_alive()

    def kill(self) -> None:
        if self.proc is not None:
            with contextlib.suppress(Exception):
                self.proc.kill()
            self.proc.join(timeout=5)
        if self.conn is not None:
            self.conn.close()
        self.proc = self.conn = None


class WorkerNode:
    """One worker process; :meth:`run` blocks until :meth:`request_stop` (or ``stop`` is set)."""

    def __init__(self, config: WorkerConfig) -> None:
        load_evaluator(config.evaluator)  # a bad spec fails here, at start, with a ConfigError
        self.config = config
        self.worker_id = config.worker_id or default_worker_id()
        self.stopping = False
        self.drain_deadline = math.inf
        self.ready = threading.Event()
        self._stop = threading.Event()
        self.slots: list[_SlotProcess] = []
        self.cache_dir = config.cache_dir or default_cache_dir()
        self.handed_back = 0  # jobs the parent's fallback queryable handed back
        self._token: Any = None
        #: set when a coordinator (re)appears (its presence token on ``keys.HELLO``): say hello again
        self._recheck = threading.Event()
        #: the VersionSkewError of a coordinator met after start (run() raises it once stopped)
        self.refusal: Exception | None = None
        #: slot -> jobs this process ended at their time limit (killed slot): (job_ident, limit
        #: as a monotonic time, when killed); answered on the fate key, once each
        self._fates: dict[int, list[tuple[bytes, float, float]]] = {}
        self._fates_lock = threading.Lock()
        self.timeouts_enforced = 0  # slots killed at a job's time limit by this parent

    def request_stop(self) -> None:
        """Begin a clean shutdown; called again, hand running jobs back at once."""
        if self.stopping:
            self.drain_deadline = time.monotonic()
        else:
            self.drain_deadline = time.monotonic() + self.config.drain_s
            self.stopping = True
        self._stop.set()

    # the fallback queryable: a get for a slot whose own queryable is not there
    def _on_query(self, query: Any) -> None:
        _answer(query, self._fallback, "a query")

    def _fallback(self, query: Any) -> None:
        key = str(query.key_expr)

        def refuse(reason: str, job: Job | None = None) -> None:
            log.warning("refusing query on %s: %s", key, reason)
            query.reply_err(
                JobRejected(
                    worker_id=self.worker_id, reason=reason,
                    job_id=job.job_id if job else None, attempt_id=job.attempt_id if job else None,
                ).encode()
            )

        try:
            worker_id, slot = keys.parse_slot_job(key)
        except ProtocolError as e:
            return refuse(str(e))
        n = self.config.slots
        if worker_id != self.worker_id or slot >= n:
            return refuse(f"no slot {slot} on worker {self.worker_id} ({n} slots)")
        payload = query.payload
        if payload is None:
            return refuse("job query without a payload")
        try:
            job = decode_as(payload.to_bytes(), Job)
        except ProtocolError as e:
            return refuse(str(e))
        reason = "worker shutting down" if self.stopping else f"slot {slot} is restarting"
        self.handed_back += 1
        query.reply(query.key_expr, _result(job, self.worker_id, slot, disposition="handed_back", reason=reason).encode())

    # the fate queryable: the coordinator's question after a job's get ended without a reply
    def _on_fate(self, query: Any) -> None:
        _answer(query, self._answer_fate, "a fate query")

    def _answer_fate(self, query: Any) -> None:
        """Reply the TIMEOUT result of a job this process killed at its time limit; otherwise no
        reply at all (the coordinator then counts the attempt as failed, as before)."""
        try:
            worker_id, slot = keys.parse_slot_fate(str(query.key_expr))
            payload = query.payload
            if payload is None or worker_id != self.worker_id:
                return
            job = decode_as(payload.to_bytes(), Job)
        except ProtocolError as e:
            log.warning("ignoring fate query on %s: %s", query.key_expr, e)
            return
        ident = job_ident(job.job_id, job.attempt_id)
        with self._fates_lock:
            kept = self._fates.get(slot, [])
            hit = next((f for f in kept if f[0] == ident), None)
            if hit is None:
                return
            kept.remove(hit)
        _, until, killed = hit
        limit = job.time_limit_s
        outcome = EvalOutcome(
            status=EvalStatus.TIMEOUT,
            failure_reason=(
                f"evaluation ran past its {limit:g} s time limit without yielding to the slot's watchdog (an "
                f"evaluator holding the GIL, e.g. a long C call); the worker killed the slot process after "
                f"{killed - (until - limit):.1f} s"
            ),
            wall_s=max(0.0, killed - (until - limit)),
            settings_fingerprint=job.request.settings.fingerprint(),
            evaluator=self.config.evaluator,
        )
        query.reply(query.key_expr, _result(job, self.worker_id, slot, outcome=outcome).encode())

    def _kill_overdue(self, s: _SlotProcess, now: float) -> None:
        """Kill a slot still busy :data:`BACKSTOP_S` past its job's time limit, keeping which job
        attempt it was running (for the fate query) when that can be read consistently."""
        until = s.busy_until.value
        if not (s.alive() and until > 0 and now > until + BACKSTOP_S):
            return
        ident = s.running_ident.raw
        if s.busy_until.value != until:  # the job ended meanwhile: the next one is not overdue
            return
        with self._fates_lock:
            kept = self._fates.setdefault(s.index, [])
            kept.append((ident, until, now))
            del kept[:-_FATES_KEPT]
        self.timeouts_enforced += 1
        log.error("slot %d still busy %.1f s past its job's time limit (its watchdog could not run): killing it; "
                  "the job is answered TIMEOUT", s.index, now - until)
        s.kill()

    def _check_version(self, session: Any) -> None:
        """Version hello before anything is declared: a coordinator of another protocol version
        refuses this worker (it logs and counts it) and this raises VersionSkewError, so the
        worker exits without ever being dispatched to. No answer (an older coordinator, a hello
        denied by access control): warn and serve."""
        from shared.errors import VersionSkewError
        from shared.protocol import check_coordinator_version

        try:
            v = check_coordinator_version(session, "worker", self.worker_id, timeout_s=1.0, wait_s=self.config.hello_wait_s)
        except VersionSkewError as e:
            log.error("worker %s refused: %s", self.worker_id, e)
            raise
        if v is None:
            log.warning("worker %s: no coordinator answered the version hello (keys.HELLO); serving anyway", self.worker_id)

    def _on_coordinator_presence(self, sample: Any) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:  # a Zenoh callback: only flag it
            self._recheck.set()

    def _recheck_versions(self, session: Any) -> None:
        """Thread: each time a coordinator appears (a restart, an upgrade, a reconnect), say the
        version hello again; a coordinator of another protocol version stops this worker (it
        could never be dispatched to) and :meth:`run` raises the refusal, so ``farm worker``
        exits 2 with the message, as it does at start."""
        from shared.errors import VersionSkewError

        while not self._stop.is_set():
            if not self._recheck.wait(0.5):
                continue
            self._recheck.clear()
            try:
                self._check_version(session)
            except VersionSkewError as e:
                self.refusal = e
                self.request_stop()
                return
            except Exception as e:  # noqa: BLE001 - a closing session, ...: the next appearance retries
                log.debug("version re-check: %s", e)

    def _slot_spec(self, i: int) -> SlotSpec:
        import pickle

        root = logging.getLogger()
        fmt = root.handlers[0].formatter if root.handlers else None
        try:
            pickle.dumps(fmt)  # it goes to the spawned slot process (local, never on the wire)
        except Exception:
            fmt = None
        cfg = self.config
        return SlotSpec(
            worker_id=self.worker_id, index=i, evaluator=cfg.evaluator,
            zenoh_entries=cfg.transport.to_json5(), endpoints=tuple(cfg.transport.connect or cfg.transport.listen),
            cache_dir=Path(self.cache_dir), asset_timeout_s=cfg.asset_timeout_s,
            log_level=root.getEffectiveLevel(), log_formatter=fmt,
        )

    def _supervise(self) -> None:
        """Kill a slot past its job's time limit + BACKSTOP_S (every slot first); restart dead
        slots without waiting for them (a restarting slot's ``ready`` is polled on later rounds,
        so one slow start never delays the time limits of the others)."""
        now = time.monotonic()
        for s in self.slots:
            if self.stopping:
                return
            self._kill_overdue(s, now)
        for s in self.slots:
            if self.stopping:
                return
            if s.starting_since:
                try:
                    if s.poll_ready():
                        s.starting_since = 0.0
                        continue
                    if now - s.starting_since < _START_TIMEOUT_S:
                        continue
                    raise FarmError(f"slot process {s.index} did not start within {_START_TIMEOUT_S:g} s")
                except FarmError as e:  # tried again on the next round
                    log.error("slot %d: could not restart the slot process: %s", s.index, e)
                    s.kill()
                    s.starting_since = 0.0
            if not s.alive():
                code = s.proc.exitcode if s.proc is not None else None
                if code not in (0, None):
                    log.warning("slot %d process ended with exit code %s; restarting it", s.index, code)
                s.kill()
                s.start()
                s.starting_since = time.monotonic()

    def run(self, stop: threading.Event | None = None) -> None:
        """Serve jobs until stopped, then shut down cleanly (see the module docstring)."""
        import zenoh

        cfg = self.config
        session = None
        queryable = presence = fates = None
        try:
            # slot processes start (spawn: safe with or without a Zenoh session) and load their
            # evaluator meanwhile; they open their sessions only after the hello (go)
            self.slots = [_SlotProcess(self._slot_spec(i)) for i in range(cfg.slots)]
            for s in self.slots:
                s.start(go=False)
            session = open_session(cfg.transport)
            self._check_version(session)
            # not complete: reached only for a key no slot queryable (complete) matches
            queryable = session.declare_queryable(
                keys.worker_slot_jobs(self.worker_id), zenoh.handlers.Callback(self._on_query, indirect=False),
                complete=False,
            )
            fates = session.declare_queryable(
                keys.worker_slot_fates(self.worker_id), zenoh.handlers.Callback(self._on_fate, indirect=False),
                complete=True,
            )
            for s in self.slots:
                s.go()
            for s in self.slots:
                s.wait_ready()
            self._token = session.liveliness().declare_token(keys.worker_liveliness(self.worker_id, cfg.slots))
            # the coordinator's presence on the version-independent hello key: a coordinator of any
            # protocol version that appears later (restart, upgrade) is asked the hello again
            presence = session.liveliness().declare_subscriber(
                keys.HELLO, zenoh.handlers.Callback(self._on_coordinator_presence, indirect=False)
            )
            threading.Thread(target=self._recheck_versions, args=(session,), name="bofarm-version-recheck", daemon=True).start()
            log.info("worker %s ready: %d slots, evaluator %s", self.worker_id, cfg.slots, cfg.evaluator)
            self.ready.set()
            while not self._stop.is_set() and not (stop is not None and stop.is_set()):
                self._stop.wait(_SUPERVISE_S)
                self._supervise()
            if not self.stopping:
                self.request_stop()
            self._drain()
            log.info("worker %s stopped", self.worker_id)
        finally:
            for s in self.slots:
                s.kill()
            for ent in (self._token, presence, queryable, fates):
                if ent is not None:
                    with contextlib.suppress(Exception):
                        ent.undeclare()
            if session is not None:
                session.close()
        if self.refusal is not None:
            raise self.refusal

    def _drain(self) -> None:
        """Stop the slots: running jobs finish or are handed back at the drain deadline."""
        sent = math.nan
        while True:
            if self.drain_deadline != sent:  # a second signal moves the deadline
                sent = self.drain_deadline
                for s in self.slots:
                    s.send(f"stop {sent!r}".encode())
            if all(s.poll_drained() for s in self.slots):
                break
            if time.monotonic() > self.drain_deadline + BACKSTOP_S:  # a watchdog that cannot run
                log.error("slots did not hand back their jobs at the drain deadline: killing them")
                break
            time.sleep(0.02)  # (self._stop is set by now: waiting on it would spin)
        # the coordinator stops sending before the slot sessions close (a get racing a closing
        # session would end with no reply: a failed attempt instead of a hand-back)
        if self._token is not None:
            with contextlib.suppress(Exception):
                self._token.undeclare()
            self._token = None
            time.sleep(0.1)
        for s in self.slots:
            s.send(b"exit")
        for s in self.slots:
            if s.proc is not None:
                s.proc.join(timeout=5)


def install_signal_handlers(node: WorkerNode) -> None:
    """SIGTERM/SIGINT -> clean shutdown (second signal: hand back running jobs at once)."""

    def handler(signum: int, frame: Any) -> None:
        log.info("signal %d: shutting down", signum)
        node.request_stop()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def main(config: WorkerConfig) -> None:
    """Run a worker in this process until SIGTERM/SIGINT (the body of ``farm worker``)."""
    node = WorkerNode(config)
    install_signal_handlers(node)
    node.run()


def launch(
    connect: str,
    slots: int = 1,
    evaluator: str = "pybullet",
    worker_id: str | None = None,
    extra_args: tuple[str, ...] = (),
    cwd: str | os.PathLike[str] | None = None,
    **popen_kw: Any,
) -> Any:
    """Start ``farm worker`` as a separate process (``subprocess.Popen``) — for ``farm demo``,
    tests and benchmarks. The caller stops it with ``terminate()`` (SIGTERM: clean shutdown)."""
    import subprocess
    import sys

    argv = [sys.executable, "-m", "bofarm", "worker", "--connect", connect, "--slots", str(slots), "--evaluator", evaluator]
    if worker_id:
        argv += ["--worker-id", worker_id]
    argv += list(extra_args)
    return subprocess.Popen(argv, cwd=cwd, **popen_kw)
