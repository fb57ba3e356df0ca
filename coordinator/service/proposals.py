"""Proposal processes: BO asks (GP fit + infill search) computed by a pool of child processes.

One proposal thread in the coordinator is bounded by one core (and the GIL): at ~80 ms per infill
proposal it keeps ~10 slots of 0.8-s evaluations busy (issue 18). :class:`ProposalPool` runs the
asks in ``procs`` child processes on the coordinator host instead, so proposals of different runs
proceed in parallel and the loop thread only (de)serialises snapshots.

How one ask goes:

1. The loop thread takes the run's snapshot (``engine.to_state()``, the same JSON that is stored
   after every tell) and calls :meth:`ProposalPool.submit`.
2. A slot thread of the pool (one per child process) writes the request as one JSON line to its
   child's stdin; the child (``python -m coordinator.proposer``) restores
   the engine from the snapshot, calls ``ask(n)`` and answers one JSON line: the iterations it
   proposed and the engine's snapshot after the ask.
3. The slot thread checks the answer (it parses, the snapshot restores, its pending iterations are
   exactly the old ones plus the proposed ones) and hands a :class:`PoolResult` with the restored
   engine and its proposals to ``on_result`` (the loop's inbox). The run's machine replaces its
   engine by the restored one (:class:`coordinator.runmachine.Proposed`).

Determinism: an ask depends only on the snapshot (the numpy Generator's state is in it, and a
restored ``BORun`` proposes bit for bit what the original would), so the same campaign gives the
same proposals with 0, 1 or N proposal processes; ``tests/farm/test_proposal_pool.py`` checks it.

Faults: a child that dies (SIGKILL, crash: end of file on its stdout), hangs (SIGSTOP, a stuck
ask: no answer within ``timeout_s``) or answers garbage is killed and replaced, and the same
request is sent to the new child: the ask is recomputed from the same snapshot, so it gives the
same answer, and nothing was recorded or dispatched for the failed attempt. After
``max_failures`` such failures of one ask, it fails (``PoolResult.error``; the run aborts with
that reason) rather than loop forever on a snapshot that kills every process. An ask that raises
in the child (e.g. ``BOError``) is an answer, not a fault: it becomes ``PoolResult.error`` at once,
as it would on the loop's proposal thread.

The wire between the coordinator and its children is JSON lines over pipes (no pickles); the
child's own stdout is redirected to stderr so that nothing printed by a library can corrupt it.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import select
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coordinator.proposer import WIRE_VERSION, resolve_ref
from coordinator.runmachine import pending_proposals
from shared.errors import ConfigError

log = logging.getLogger(__name__)

_ROOT = Path(__file__).resolve().parents[2]  # the directory holding the bofarm packages
_STOP = object()


def default_procs() -> int:
    """The default number of proposal processes: ``min(4, cores)``."""
    return max(1, min(4, os.cpu_count() or 1))


def restore_ref(fn: Callable[[dict[str, Any]], Any]) -> str:
    """``"module:qualname"`` of a snapshot restore function that a child process can import.

    Raises :class:`ConfigError` for a function that cannot be found again by that name (a lambda,
    a closure, a method of a local class): proposal processes import it by name."""
    mod, qual = getattr(fn, "__module__", None), getattr(fn, "__qualname__", None)
    ref = f"{mod}:{qual}"
    try:
        found = resolve_ref(ref) if mod and qual and "<" not in qual else None
    except (ImportError, AttributeError):
        found = None
    if found is None or found != fn:
        raise ConfigError(
            f"proposal processes import the BO restore function by name, and {fn!r} cannot be "
            "imported by name: pass a module-level function (or classmethod), or set "
            "proposal_procs = 0 to compute proposals on the coordinator's own thread(s)"
        )
    return ref


@dataclass(frozen=True)
class PoolResult:
    """The answer to one :meth:`ProposalPool.submit`: ``engine`` (restored from the child's
    snapshot after the ask) and its ``proposals`` in the order the engine gave them, or ``error``."""

    key: str
    n: int
    engine: Any = None
    proposals: list[Any] | None = None
    error: str | None = None
    cpu_s: float | None = None  # the child's CPU time for the ask (restore + ask + snapshot)


@dataclass
class PoolStats:
    """Counters of a pool (for status and benchmarks)."""

    asks: int = 0
    failures: int = 0  # child processes that died, hung or answered garbage
    started: int = 0  # child processes started (replacements included)
    cpu_s: float = 0.0  # the children's CPU time of the answered asks
    reasons: list[str] = field(default_factory=list)  # the last failures' reasons


@dataclass(frozen=True)
class _Job:
    key: str
    n: int
    line: bytes  # the request, one JSON line
    pending_before: frozenset[int]


class _ChildFault(Exception):
    """The child died, hung or answered garbage: replace it and retry the request."""


class ProposalPool:
    """``procs`` proposal processes (started on demand, one slot thread each); see the module
    docstring. ``restore``: ``"module:qualname"`` of the snapshot restore function, imported in the
    children and here (:func:`restore_ref`). ``on_result`` is called on a slot thread."""

    def __init__(
        self,
        procs: int,
        on_result: Callable[[PoolResult], None],
        *,
        restore: str = "coordinator.service.setup:default_bo_restore",
        timeout_s: float = 120.0,
        max_failures: int = 3,
        env: dict[str, str] | None = None,
    ) -> None:
        if procs < 1:
            raise ConfigError(f"a proposal pool needs at least 1 process, got {procs}")
        if timeout_s <= 0:
            raise ConfigError(f"the proposal timeout must be > 0 s, got {timeout_s}")
        self.procs = procs
        self.timeout_s = float(timeout_s)
        self.max_failures = max(1, int(max_failures))
        self._on_result = on_result
        self._restore_ref = restore
        self._restore = resolve_ref(restore)
        self._env = env
        self._jobs: queue.Queue[Any] = queue.Queue()
        self._lock = threading.Lock()
        self._slots: list[_Slot] = []
        self._idle = 0
        self._closing = threading.Event()
        self._seq = 0
        self.stats = PoolStats()

    # -- the loop thread's side ---------------------------------------------------------------
    def submit(self, key: str, n: int, state: dict[str, Any], pending_before: list[int]) -> None:
        """Queue ``ask(n)`` on the engine whose snapshot is ``state`` (``pending_before``: its
        pending iterations); the answer goes to ``on_result``."""
        if self._closing.is_set():
            raise RuntimeError("the proposal pool is closed")
        with self._lock:
            self._seq += 1
            req = {"v": WIRE_VERSION, "id": self._seq, "n": int(n), "state": state}
        line = (json.dumps(req, separators=(",", ":"), allow_nan=False) + "\n").encode()
        self._jobs.put(_Job(key, int(n), line, frozenset(int(i) for i in pending_before)))
        with self._lock:
            if self._jobs.qsize() > self._idle and len(self._slots) < self.procs:
                slot = _Slot(self, len(self._slots))
                self._slots.append(slot)
                slot.start()

    def start_all(self) -> None:
        """Start every child now (benchmarks; otherwise they start when asks queue up) and wait
        until each has imported the engine."""
        with self._lock:
            while len(self._slots) < self.procs:
                slot = _Slot(self, len(self._slots))
                self._slots.append(slot)
                slot.start()
        for s in list(self._slots):
            s.ready.wait(timeout=60)

    def pids(self) -> list[int]:
        """The process ids of the children now running (tests kill them)."""
        return [p for p in (s.pid() for s in list(self._slots)) if p is not None]

    def close(self) -> None:
        """Stop the slot threads and the children (an ask in progress is dropped). Idempotent."""
        if self._closing.is_set():
            return
        self._closing.set()
        for _ in self._slots:
            self._jobs.put(_STOP)
        for s in list(self._slots):
            s.join(timeout=10)
        st = self.stats
        if st.started:
            log.info("proposal processes: %d asks answered, %.2f s CPU in the asks (%.1f ms each), %d processes started, %d failures",
                     st.asks, st.cpu_s, 1e3 * st.cpu_s / max(1, st.asks), st.started, st.failures)

    # -- used by the slots --------------------------------------------------------------------
    def _command(self) -> list[str]:
        return [sys.executable, "-m", "coordinator.proposer", "--restore", self._restore_ref]

    def _child_env(self) -> dict[str, str]:
        env = dict(os.environ if self._env is None else self._env)
        env["PYTHONPATH"] = os.pathsep.join([str(_ROOT), *filter(None, [env.get("PYTHONPATH")])])
        for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[k] = "1"  # the asks run BLAS on one thread anyway (coordinator.bo.run)
        return env

    def _note_failure(self, reason: str) -> None:
        with self._lock:
            self.stats.failures += 1
            self.stats.reasons = [*self.stats.reasons, reason][-20:]

    def _check(self, job: _Job, reply: Any) -> PoolResult:
        """Turn a child's parsed reply into a result; :class:`_ChildFault` for garbage."""
        if not isinstance(reply, dict) or reply.get("v") != WIRE_VERSION:
            raise _ChildFault(f"not a version-{WIRE_VERSION} reply: {str(reply)[:200]}")
        cpu = reply.get("cpu_s")
        cpu_s = float(cpu) if isinstance(cpu, int | float) else None
        if reply.get("ok") is False:
            err = reply.get("error")
            if not isinstance(err, str) or not err:
                raise _ChildFault("a failed ask without its reason")
            return PoolResult(job.key, job.n, error=err, cpu_s=cpu_s)
        its, state = reply.get("iterations"), reply.get("state")
        if reply.get("ok") is not True or not isinstance(its, list) or not isinstance(state, dict):
            raise _ChildFault("a reply without ok, iterations and state")
        try:
            engine = self._restore(state)
            pend = {int(p.iteration): p for p in pending_proposals(engine)}
        except Exception as e:  # noqa: BLE001 - any failure to restore is a bad answer
            raise _ChildFault(f"its snapshot does not restore ({type(e).__name__}: {e})") from e
        if not all(isinstance(i, int) and not isinstance(i, bool) for i in its) or len(set(its)) != len(its):
            raise _ChildFault(f"bad iterations {its!r}")
        if len(its) > job.n or set(pend) != set(job.pending_before) | set(its) or set(its) & job.pending_before:
            raise _ChildFault(
                f"its snapshot's pending iterations {sorted(pend)} are not the earlier ones "
                f"{sorted(job.pending_before)} plus the {len(its)} proposed {its}"
            )
        return PoolResult(job.key, job.n, engine=engine, proposals=[pend[i] for i in its], cpu_s=cpu_s)

    def _deliver(self, res: PoolResult) -> None:
        with self._lock:
            self.stats.asks += 1
            self.stats.cpu_s += res.cpu_s or 0.0
        if not self._closing.is_set():
            self._on_result(res)


class _Slot(threading.Thread):
    """One slot thread and its child process."""

    def __init__(self, pool: ProposalPool, index: int) -> None:
        super().__init__(name=f"bofarm-proposals-{index}", daemon=True)
        self.pool = pool
        self.proc: subprocess.Popen[bytes] | None = None
        self.ready = threading.Event()
        self._buf = b""

    def pid(self) -> int | None:
        p = self.proc
        return p.pid if p is not None and p.poll() is None else None

    def run(self) -> None:
        pool = self.pool
        try:
            self._ensure_child()
        except _ChildFault as e:
            if not pool._closing.is_set():
                log.warning("proposal process did not start: %s", e)
                pool._note_failure(f"start: {e}")
        finally:
            self.ready.set()
        try:
            while True:
                with pool._lock:
                    pool._idle += 1
                job = pool._jobs.get()
                with pool._lock:
                    pool._idle -= 1
                if job is _STOP or pool._closing.is_set():
                    return
                res = self._serve(job)
                if res is not None:
                    pool._deliver(res)
        finally:
            self._stop_child()

    def _serve(self, job: _Job) -> PoolResult | None:
        pool = self.pool
        last = ""
        for attempt in range(pool.max_failures):
            if pool._closing.is_set():
                return None
            try:
                self._ensure_child()
                return pool._check(job, self._exchange(job.line))
            except _ChildFault as e:
                if pool._closing.is_set():
                    return None
                last = str(e)
                pid = self.proc.pid if self.proc is not None else None
                log.warning("proposal process %s failed on the ask of %s (attempt %d/%d): %s; recomputing in a new process",
                            pid, job.key, attempt + 1, pool.max_failures, last)
                pool._note_failure(f"{job.key}: {last}")
                self._stop_child(kill=True)
        return PoolResult(job.key, job.n, error=f"the proposal failed in {pool.max_failures} proposal processes; last: {last}")

    def _ensure_child(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            return
        self._stop_child(kill=True)
        try:
            self.proc = subprocess.Popen(  # noqa: S603 - our own interpreter and module
                self.pool._command(), stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=self.pool._child_env()
            )
        except OSError as e:
            raise _ChildFault(f"cannot start a proposal process: {e}") from e
        assert self.proc.stdin is not None and self.proc.stdout is not None  # noqa: S101
        os.set_blocking(self.proc.stdin.fileno(), False)
        os.set_blocking(self.proc.stdout.fileno(), False)
        self._buf = b""
        with self.pool._lock:
            self.pool.stats.started += 1
        try:
            hello = self._read_line(time.monotonic() + max(self.pool.timeout_s, 60.0))
            if not isinstance(hello, dict) or hello.get("v") != WIRE_VERSION or hello.get("ready") is not True:
                raise _ChildFault(f"it did not start as a version-{WIRE_VERSION} proposal process: {str(hello)[:200]}")
        except _ChildFault:
            self._stop_child(kill=True)
            raise

    def _exchange(self, line: bytes) -> Any:
        """Send one request line, read one reply line within the timeout; parse it."""
        p = self.proc
        assert p is not None and p.stdin is not None and p.stdout is not None  # noqa: S101
        deadline = time.monotonic() + self.pool.timeout_s
        wfd = p.stdin.fileno()
        data = memoryview(line)
        while data:
            self._wait(wfd, deadline, write=True)
            try:
                k = os.write(wfd, data)
            except BlockingIOError:
                continue
            except OSError as e:  # EPIPE: it died
                raise _ChildFault(f"it died (write: {e}; exit code {p.poll()})") from e
            data = data[k:]
        return self._read_line(deadline)

    def _read_line(self, deadline: float) -> Any:
        """Read one reply line before ``deadline``; parse it."""
        p = self.proc
        assert p is not None and p.stdout is not None  # noqa: S101
        rfd = p.stdout.fileno()
        while b"\n" not in self._buf:
            self._wait(rfd, deadline, write=False)
            try:
                chunk = os.read(rfd, 1 << 20)
            except BlockingIOError:
                continue
            if not chunk:
                try:
                    code = p.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    code = None
                raise _ChildFault(f"it died (exit code {code})")
            self._buf += chunk
        reply, _, self._buf = self._buf.partition(b"\n")
        if self._buf:
            raise _ChildFault("it answered more than one line")
        try:
            return json.loads(reply)
        except ValueError as e:
            raise _ChildFault(f"its answer is not JSON: {reply[:200]!r}") from e

    def _wait(self, fd: int, deadline: float, *, write: bool) -> None:
        while True:
            if self.pool._closing.is_set():
                raise _ChildFault("closing")
            left = deadline - time.monotonic()
            if left <= 0:
                raise _ChildFault(f"no answer within {self.pool.timeout_s:g} s (hung or stopped)")
            r, w, _ = select.select([] if write else [fd], [fd] if write else [], [], min(left, 0.25))
            if r or w:
                return

    def _stop_child(self, *, kill: bool = False) -> None:
        p, self.proc = self.proc, None
        if p is None:
            return
        try:
            if kill:
                p.kill()  # works on a stopped (SIGSTOP) process too
            elif p.stdin is not None:
                p.stdin.close()  # end of file: the child exits
            try:
                p.wait(timeout=2.0)  # an idle child exits at once; a busy one is killed
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5.0)
        except OSError:
            pass
        finally:
            for f in (p.stdin, p.stdout):
                try:
                    if f is not None:
                        f.close()
                except OSError:
                    pass
