"""The worker process: a Zenoh client serving evaluation jobs on N slots.

Structure (why: docs/protocol.md, "Worker"): the **parent** process owns the one Zenoh session,
the worker's one queryable (``keys.worker_slot_jobs``, matching every slot), its liveliness
token (``keys.worker_liveliness(worker_id, slots)``, declared *after* the queryable so the
coordinator never sees a worker it cannot reach) and the asset cache. Each **slot** is a child
process started with the ``spawn`` context (forking after a Zenoh session exists deadlocks); it
has no Zenoh session at all: it receives a job over a pipe, runs the evaluator and sends the
outcome back. A thread per slot in the parent does the waiting, so the parent enforces the time
limit from outside — on timeout it kills the slot process, replies TIMEOUT and starts a fresh
one — and a crashed slot becomes a FAILED outcome, never a hung job.

Queries are only *enqueued* by the Zenoh callback (a slow callback would stall the session);
the callback itself answers only what needs no work: an undecodable job (error reply with a
:class:`~shared.protocol.JobRejected`), a busy slot or a worker shutting down (``handed_back``).

Shutdown (SIGTERM/SIGINT -> :meth:`WorkerNode.request_stop`): new jobs are handed back; running
ones get ``drain_s`` seconds to finish, then they are killed and handed back (a second signal
hands back at once); then the token and queryable are undeclared and the session is closed in
``finally`` (a process only exits after its Zenoh session is closed).
"""

from __future__ import annotations

import contextlib
import ctypes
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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shared import keys
from shared.errors import ConfigError, FarmError, ProtocolError
from shared.evaluation import EvalOutcome, EvalStatus
from shared.protocol import Job, JobRejected, JobResult, decode_as
from shared.transport import TransportConfig, open_session
from worker.assets import AssetCache, default_cache_dir, zenoh_fetcher
from worker.evaluators import EvalContext, load_evaluator, run_evaluation

log = logging.getLogger(__name__)

_SPAWN = multiprocessing.get_context("spawn")
#: how often a slot runner waiting for its slot process looks at the shutdown flag
_POLL_S = 0.25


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
        if not isinstance(self.slots, int) or not 1 <= self.slots <= 1024:
            raise ConfigError(f"slots must be an integer in 1..1024, got {self.slots!r}")
        if not (math.isfinite(self.drain_s) and self.drain_s >= 0):
            raise ConfigError("drain_s must be >= 0 seconds")
        if self.worker_id is not None:
            try:
                keys.check_id(self.worker_id)
            except ProtocolError as e:
                raise ConfigError(str(e)) from None


# --- the slot process ---------------------------------------------------------------------------
def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent dies (best effort elsewhere)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def slot_main(conn: multiprocessing.connection.Connection, evaluator_spec: str, index: int) -> None:
    """Entry point of a slot process: evaluate jobs from ``conn`` one at a time until EOF.

    In: ``MESH_PATH \n JOB_JSON`` (an empty path when the job names no asset). Out: the
    ``EvalOutcome`` JSON.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when slots stop
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _die_with_parent()
    evaluator = load_evaluator(evaluator_spec)
    conn.send_bytes(b"ready")
    while True:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return
        mesh_b, _, job_b = data.partition(b"\n")
        job = decode_as(job_b, Job)
        mesh = mesh_b.decode()
        ctx = EvalContext(
            request=job.request,
            obj=job.obj,
            mesh_file=Path(mesh) if mesh else None,
            time_limit_s=job.time_limit_s,
            job_id=job.job_id,
            attempt_id=job.attempt_id,
        )
        out = run_evaluation(evaluator, ctx)
        try:
            conn.send_bytes(out.model_dump_json().encode())
        except (BrokenPipeError, OSError):
            return


class _SlotProcess:
    """Parent-side handle of one slot process."""

    def __init__(self, evaluator_spec: str, index: int) -> None:
        self.evaluator_spec = evaluator_spec
        self.index = index
        self.proc: Any = None
        self.conn: multiprocessing.connection.Connection | None = None
        self.restarts = -1

    def start(self) -> None:
        parent, child = _SPAWN.Pipe(duplex=True)
        proc = _SPAWN.Process(
            target=slot_main, args=(child, self.evaluator_spec, self.index), name=f"bofarm-slot-{self.index}", daemon=True
        )
        proc.start()
        child.close()
        self.proc, self.conn = proc, parent
        self.restarts += 1

    def wait_ready(self, timeout_s: float = 120.0) -> None:
        """Block until the slot process has loaded its evaluator (it sends ``ready``)."""
        conn = self.conn
        if conn is None or not conn.poll(timeout_s):
            raise FarmError(f"slot process {self.index} did not start within {timeout_s:g} s")
        try:
            msg = conn.recv_bytes()
        except (EOFError, OSError):
            code = self.proc.exitcode if self.proc is not None else None
            raise FarmError(
                f"slot process {self.index} died while loading evaluator {self.evaluator_spec!r} (exit code {code})"
            ) from None
        if msg != b"ready":
            raise FarmError(f"slot process {self.index} sent {msg[:80]!r} instead of 'ready'")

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


class _HandBack(Exception):
    """The job is given back unevaluated."""


class _Refuse(Exception):
    """The job cannot be run here at all (asset missing, ...): error reply."""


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


class _RawResult:
    """A ``done`` JobResult whose outcome is the slot process's EvalOutcome JSON, spliced in
    without re-parsing (the slot produced it from a validated model; the dispatcher validates
    every result anyway)."""

    disposition = "done"

    def __init__(self, job: Job, worker_id: str, slot: int, outcome_json: bytes) -> None:
        self.job, self.worker_id, self.slot, self.outcome_json = job, worker_id, slot, outcome_json

    def encode(self) -> bytes:
        head = _result(self.job, self.worker_id, self.slot, disposition="handed_back").model_dump(
            mode="json", exclude={"outcome", "disposition"}
        )
        body = json.dumps(head)[:-1].encode()
        return body + b', "disposition": "done", "outcome": ' + self.outcome_json + b"}"


class _SlotRunner:
    """A thread of the parent that feeds one slot process and replies to its queries."""

    def __init__(self, node: WorkerNode, index: int) -> None:
        self.node = node
        self.index = index
        self.q: queue.SimpleQueue[tuple[Any, Job, bytes, bool] | None] = queue.SimpleQueue()
        self.lock = threading.Lock()
        self.busy = False
        self.done = 0
        self.proc = _SlotProcess(node.config.evaluator, index)
        self.thread = threading.Thread(target=self._run, name=f"bofarm-slot-runner-{index}", daemon=True)

    def _run(self) -> None:
        while True:
            item = self.q.get()
            if item is None:
                return
            query, job, raw, sent = item
            cleared = False
            try:
                try:
                    res = self._execute(job, raw, sent)
                except _HandBack as e:
                    res = _result(job, self.node.worker_id, self.index, disposition="handed_back", reason=str(e))
                body = res.encode()
                if self.proc.alive():
                    # free the slot BEFORE the reply: the reply ends the coordinator's get, which
                    # sends this slot's next job at once; arriving before the slot was freed, that
                    # job was handed back as "busy" (and the slot paused for the hand-back backoff)
                    self._clear_busy()
                    cleared = True
                query.reply(query.key_expr, body)
                if res.disposition == "done":
                    self.done += 1
            except _Refuse as e:
                query.reply_err(
                    JobRejected(worker_id=self.node.worker_id, reason=str(e), job_id=job.job_id, attempt_id=job.attempt_id).encode()
                )
            except Exception as e:  # never leave a query unanswered because of a bug
                log.exception("slot %d: error running job %s", self.index, job.job_id)
                with contextlib.suppress(Exception):
                    query.reply_err(JobRejected(worker_id=self.node.worker_id, reason=f"worker error: {e}").encode())
            finally:
                with contextlib.suppress(Exception):
                    query.drop()
            if cleared:
                continue  # the next job may already be here: its _execute restarts a dead slot
            if not self.proc.alive() and not self.node.stopping:
                try:
                    self._restart()
                except FarmError:  # the next job retries the start and reports the error
                    log.exception("slot %d: could not restart the slot process", self.index)
            self._clear_busy()

    def _restart(self) -> None:
        self.proc.kill()
        self.proc.start()
        self.proc.wait_ready()

    def _clear_busy(self) -> None:
        with self.lock:
            self.busy = False

    def try_send_now(self, job: Job, raw: bytes) -> bool:
        """Fast path, from the Zenoh callback while the slot is idle: hand the job to the slot
        process at once (a small write to an idle pipe, never blocks). Jobs that need an asset
        go through the runner thread (fetching may be slow)."""
        if job.request.object_hash or not self.proc.alive() or self.proc.conn is None:
            return False
        try:
            self.proc.conn.send_bytes(b"\n" + raw)
        except OSError:
            return False
        return True

    def _execute(self, job: Job, raw: bytes, sent: bool) -> JobResult | _RawResult:
        node = self.node
        mesh: Path | None = None
        if not sent and job.request.object_hash:
            suffix = "." + job.obj.mesh_format if job.obj is not None else ""
            try:
                mesh = node.cache.get(job.request.object_hash, suffix)
            except FarmError as e:
                raise _Refuse(f"asset {job.request.object_hash}: {e}") from e
            except Exception as e:  # AssetError is an EvaluationError
                raise _Refuse(f"asset {job.request.object_hash}: {e}") from e
        if not sent and not self.proc.alive():
            self._restart()
        conn = self.proc.conn
        if conn is None:  # pragma: no cover - start() always sets it
            raise _Refuse("slot process has no pipe")
        if not sent:
            conn.send_bytes((str(mesh) if mesh else "").encode() + b"\n" + raw)
        limit = job.time_limit_s
        t0 = time.monotonic()
        deadline = t0 + limit
        while True:
            now = time.monotonic()
            wait_s = min(deadline - now, _POLL_S)
            if node.stopping:
                wait_s = min(wait_s, node.drain_deadline - now)
            if conn.poll(max(0.0, wait_s)):
                try:
                    data = conn.recv_bytes()
                except (EOFError, OSError):
                    code = None
                    if self.proc.proc is not None:
                        self.proc.proc.join(timeout=2)
                        code = self.proc.proc.exitcode
                    self.proc.kill()
                    outcome = EvalOutcome(
                        status=EvalStatus.FAILED,
                        failure_reason=f"slot process died during the evaluation (exit code {code})",
                        wall_s=time.monotonic() - t0,
                        evaluator=node.config.evaluator,
                    )
                    return _result(job, node.worker_id, self.index, outcome=outcome)
                return _RawResult(job, node.worker_id, self.index, data)
            now = time.monotonic()
            if now >= deadline:
                self.proc.kill()
                outcome = EvalOutcome(
                    status=EvalStatus.TIMEOUT,
                    failure_reason=f"evaluation ran past its {limit:g} s time limit; slot process killed",
                    wall_s=now - t0,
                    settings_fingerprint=job.request.settings.fingerprint(),
                    evaluator=node.config.evaluator,
                )
                return _result(job, node.worker_id, self.index, outcome=outcome)
            if node.stopping and now >= node.drain_deadline:
                self.proc.kill()
                raise _HandBack("worker shutting down; evaluation interrupted")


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
        self.runners: list[_SlotRunner] = []
        self.cache: AssetCache = AssetCache(config.cache_dir or default_cache_dir(), self._no_fetch)
        self.handed_back = 0

    @staticmethod
    def _no_fetch(sha: str) -> bytes:  # replaced once the session is open
        raise FarmError("asset fetch before the Zenoh session is open")

    def request_stop(self) -> None:
        """Begin a clean shutdown; called again, hand running jobs back at once."""
        if self.stopping:
            self.drain_deadline = time.monotonic()
        else:
            self.drain_deadline = time.monotonic() + self.config.drain_s
            self.stopping = True
        self._stop.set()

    # Zenoh callback: decode and enqueue, answer only what needs no work
    def _on_query(self, query: Any) -> None:
        try:
            self._route(query)
        except Exception:  # a bug here must not stall the session
            log.exception("error routing a query")
            with contextlib.suppress(Exception):
                query.drop()

    def _route(self, query: Any) -> None:
        key = str(query.key_expr)

        def refuse(reason: str, job: Job | None = None) -> None:
            log.warning("refusing query on %s: %s", key, reason)
            query.reply_err(
                JobRejected(
                    worker_id=self.worker_id,
                    reason=reason,
                    job_id=job.job_id if job else None,
                    attempt_id=job.attempt_id if job else None,
                ).encode()
            )
            query.drop()

        try:
            worker_id, slot = keys.parse_slot_job(key)
        except ProtocolError as e:
            return refuse(str(e))
        if worker_id != self.worker_id or slot >= len(self.runners):
            return refuse(f"no slot {slot} on worker {self.worker_id} ({len(self.runners)} slots)")
        payload = query.payload
        if payload is None:
            return refuse("job query without a payload")
        raw = payload.to_bytes()
        try:
            job = decode_as(raw, Job)
        except ProtocolError as e:
            return refuse(str(e))
        runner = self.runners[slot]
        if self.stopping:
            reason = "worker shutting down"
        else:
            with runner.lock:
                busy = runner.busy
                runner.busy = True
                if not busy:
                    runner.q.put((query, job, raw, runner.try_send_now(job, raw)))
                    return
            reason = f"slot {slot} is busy with another job"
        self.handed_back += 1
        res = _result(job, self.worker_id, slot, disposition="handed_back", reason=reason)
        query.reply(query.key_expr, res.encode())
        query.drop()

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

    def run(self, stop: threading.Event | None = None) -> None:
        """Serve jobs until stopped, then shut down cleanly (see the module docstring)."""
        cfg = self.config
        self.runners = [_SlotRunner(self, i) for i in range(cfg.slots)]
        for r in self.runners:
            r.proc.start()  # spawn: safe with or without a Zenoh session
        for r in self.runners:
            r.proc.wait_ready()
        session = None
        token = queryable = None
        try:
            session = open_session(cfg.transport)
            self._check_version(session)
            self.cache.fetch = zenoh_fetcher(session, cfg.asset_timeout_s)
            for r in self.runners:
                r.thread.start()
            import zenoh

            # indirect=False: the callback runs on Zenoh's network thread (no hand-off thread);
            # it only decodes, enqueues, or answers at once what needs no work.
            queryable = session.declare_queryable(
                keys.worker_slot_jobs(self.worker_id), zenoh.handlers.Callback(self._on_query, indirect=False)
            )
            token = session.liveliness().declare_token(keys.worker_liveliness(self.worker_id, cfg.slots))
            log.info("worker %s ready: %d slots, evaluator %s", self.worker_id, cfg.slots, cfg.evaluator)
            self.ready.set()
            while not self._stop.is_set() and not (stop is not None and stop.is_set()):
                self._stop.wait(0.2)
            if not self.stopping:
                self.request_stop()
            # drain: running jobs finish (or are handed back at drain_deadline)
            for r in self.runners:
                r.q.put(None)
            for r in self.runners:
                if r.thread.is_alive():
                    r.thread.join()
            # anything that slipped in after the sentinel is handed back
            for r in self.runners:
                while True:
                    try:
                        item = r.q.get_nowait()
                    except queue.Empty:
                        break
                    if item is None:
                        continue
                    query, job = item[0], item[1]
                    with contextlib.suppress(Exception):
                        query.reply(
                            query.key_expr,
                            _result(job, self.worker_id, r.index, disposition="handed_back", reason="worker shutting down").encode(),
                        )
                        query.drop()
            log.info("worker %s stopped", self.worker_id)
        finally:
            for r in self.runners:
                r.proc.kill()
            for ent in (token, queryable):
                if ent is not None:
                    with contextlib.suppress(Exception):
                        ent.undeclare()
            if session is not None:
                session.close()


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
