"""The record path: the runs' results and BO snapshots written to the memory, and read back on resume.

:class:`Recorder` is the loop's writer of the ``runs``, ``episodic`` and ``run_results`` tables
(the loop thread only; the coordinator is the memory's only writer):

- :meth:`Recorder.record` takes a machine's ``Record`` command (an evaluation told to the engine,
  with the engine's snapshot after the tell) and queues it; :meth:`Recorder.flush` writes the
  queue in one transaction (``MemoryStore.record_evaluations``). The loop flushes at the end of
  every step and before any other write (a control request). Every write goes through one
  ordered queue, so the file never shows a run ahead of its rows; a write that fails because of
  the file (disk full, ...) stays queued and is retried with a backoff while the loop pauses
  dispatch (:attr:`Recorder.error`, shown by ``farm status``).
- :meth:`Recorder.run_started` / :meth:`Recorder.run_finished` write the run's row (with what its
  set-up chose, its status and final snapshot) and its result.

:func:`run_history` is the read side used by ``Coordinator.resume``.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

from coordinator.runmachine import Finished, Record, RunMachine, RunState, Started

if TYPE_CHECKING:  # pragma: no cover
    from coordinator.service.setup import SetupResult
    from memory import MemoryStore

log = logging.getLogger(__name__)


def epoch_of(naive_utc: datetime) -> float:
    """Seconds since the epoch of a naive UTC datetime (how the memory stores times)."""
    return naive_utc.replace(tzinfo=UTC).timestamp()


def naive_utc(epoch_s: float) -> datetime:
    """The memory's naive UTC datetime of ``epoch_s`` seconds since the epoch."""
    return datetime.fromtimestamp(epoch_s, UTC).replace(tzinfo=None)


def _run_keys(m: RunMachine) -> dict[str, Any]:
    """The columns that name a run in every table (runs, episodic, run_results)."""
    return {
        "run_id": m.run_id,
        "campaign_id": m.spec.campaign_id,
        "object_name": m.spec.object_name,
        "condition": m.spec.condition.value,
    }


def _run_record(m: RunMachine, status: str, **columns: Any) -> Any:
    from memory.records import RunRecord

    return RunRecord(**_run_keys(m), seed=m.spec.bo_seed, status=status, **columns)


#: Retry delays after a failed write (seconds): doubled from the first up to the last.
RETRY_FIRST_S = 0.5
RETRY_MAX_S = 30.0


def is_environmental(e: BaseException) -> bool:
    """A write that failed because of where the memory lives (disk full, read-only or vanished
    file system, permissions, I/O errors, a failed commit), not because of what was written: it
    is kept and retried. Anything else (a value that cannot be stored) is a data error."""
    import duckdb

    cause = e.__cause__ if e.__cause__ is not None else e
    if isinstance(cause, OSError | duckdb.IOException | duckdb.TransactionException | duckdb.FatalException
                  | duckdb.OutOfMemoryException | duckdb.PermissionException):
        return True
    msg = str(e)
    return any(k in msg for k in ("No space left", "Could not write", "Read-only file system", "Permission denied",
                                  "Disk quota", "IO Error", "Failed to commit"))


class Recorder:
    """The loop's writes of runs and evaluations (see the module docstring).

    ``batch_max``: at most this many evaluations per transaction (``1`` writes each at once);
    ``note_error(msg)``: how a write that failed is reported (the loop's error list);
    ``clock``: monotonic seconds (the retry backoff).

    Every write goes through one ordered queue (issue 17, finding 8): when a write fails because
    of the file (:func:`is_environmental`: disk full, read-only, ...) it stays at the head of the
    queue with everything after it, :attr:`error` says what and what to do, the loop stops
    dispatching (:attr:`healthy` is False), and the queue is retried with a backoff (0.5 s
    doubling to 30 s) until it drains; then dispatch resumes by itself. Nothing is dropped and
    nothing is written out of order, so the file never shows a run's result or status ahead of
    its evaluation rows. A write refused for its data is reported and skipped, as before.
    """

    def __init__(self, store: MemoryStore, *, batch_max: int, note_error: Callable[[str], None],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.store = store
        self.batch_max = batch_max
        self._note_error = note_error
        self._clock = clock
        self._pending: list[tuple[Any, dict[str, Any] | None]] = []  # (EvaluationRecord, BO state)
        self._pending_runs: list[Any] = []  # RunRecords of runs started since the last flush
        self._ops: deque[tuple[str, Callable[[], None]]] = deque()  # writes in order, not yet done
        #: why the memory cannot be written now (None: it can); shown by `farm status`
        self.error: str | None = None
        self._retry_at = 0.0
        self._backoff = 0.0
        self.failed_writes = 0  # attempts that failed for the environment (tests, status)
        #: run id -> iterations told (first evaluation of the iteration) but not yet in the file
        self.unstored_iterations: Counter[str] = Counter()
        #: runs / campaigns whose final status is told but not yet in the file
        self.unstored_ends: set[str] = set()

    @property
    def healthy(self) -> bool:
        """Every write so far reached the file (dispatch may go on)."""
        return self.error is None and not self._ops

    @property
    def pending(self) -> int:
        """Writes (evaluations, runs, statuses) queued but not yet in the file."""
        return len(self._pending) + len(self._pending_runs) + len(self._ops)

    def record(self, m: RunMachine, cmd: Record) -> None:
        """Queue one evaluation of ``m`` with the engine's snapshot after its tell."""
        from memory.records import EvalPhase, EvaluationRecord

        rec = EvaluationRecord(
            **_run_keys(m),
            phase=EvalPhase(cmd.phase),
            iteration=cmd.iteration,
            attempt_id=cmd.attempt_id,
            params=dict(cmd.request.params),
            outcome=cmd.outcome,
            seed=cmd.request.seed,
            sim_settings=cmd.request.settings,
            worker_id=cmd.worker_id or None,
        )
        self._pending.append((rec, cmd.state))
        if rec.attempt_id == 0:
            self.unstored_iterations[rec.run_id] += 1
        if len(self._pending) >= self.batch_max:
            self.flush()

    def enqueue(self, what: str, op: Callable[[], None], *, ends: str | None = None) -> bool:
        """Write ``op`` after everything queued before it; True when the queue drained.
        ``ends``: the run or campaign id whose final status ``op`` writes (``farm status`` does
        not show it finished before that is in the file)."""
        self._stage()
        if ends is not None:
            self.unstored_ends.add(ends)

            def op_then_stored(op: Callable[[], None] = op, key: str = ends) -> None:
                op()
                self.unstored_ends.discard(key)

            op = op_then_stored
        self._ops.append((what, op))
        return self._drain()

    def flush(self, *, force: bool = False) -> bool:
        """Write the runs and evaluations queued since the last flush (runs first, one
        transaction each: :meth:`MemoryStore.put_runs`, :meth:`MemoryStore.record_evaluations`)
        and any write still waiting. Returns True when everything is in the file. While writes
        fail it retries only when the backoff allows (``force``: now).

        A result told but not yet written when the process dies is evaluated again after a
        resume (same seed, same score), exactly as one that had not arrived. If a batch fails for
        its data, each record is retried alone so that one bad record cannot take the others with
        it. Never raises (failures go to ``note_error`` and :attr:`error`).
        """
        self._stage()
        return self._drain(force=force)

    def _stage(self) -> None:
        runs, self._pending_runs = self._pending_runs, []
        if runs:
            self._ops.append((f"{len(runs)} started run(s)", lambda: self.store.put_runs(runs)))
        batch, self._pending = self._pending, []
        if batch:
            self._ops.append((f"{len(batch)} evaluation(s)", lambda: self._write_batch_and_count(batch)))

    def _drain(self, *, force: bool = False) -> bool:
        if self.error is not None and not force and self._clock() < self._retry_at:
            return False
        while self._ops:
            what, op = self._ops[0]
            try:
                op()
            except Exception as e:  # noqa: BLE001 - never out of the loop
                if is_environmental(e):
                    self._blocked(what, e)
                    return False
                log.exception("could not record %s", what)
                self._note_error(f"could not record {what}: {e}")
            self._ops.popleft()
        if self.error is not None:
            log.warning("the memory %s is writable again: every queued write is stored; dispatch resumes",
                        self.store.path)
            self.error = None
            self._backoff = 0.0
        return True

    def _blocked(self, what: str, e: Exception) -> None:
        self.failed_writes += 1
        self._backoff = RETRY_FIRST_S if self._backoff == 0 else min(RETRY_MAX_S, 2 * self._backoff)
        self._retry_at = self._clock() + self._backoff
        first = self.error is None
        self.error = (
            f"cannot write the memory {self.store.path} ({e}); {len(self._ops)} write(s) wait, none is lost: "
            "dispatch is paused and the writes are retried (every "
            f"{self._backoff:g} s, up to {RETRY_MAX_S:g} s); free disk space / make the file writable and "
            "the campaigns resume by themselves"
        )
        if first:
            log.error("%s", self.error)
            self._note_error(self.error)
        else:
            log.warning("writing %s to the memory still fails (%s); next try in %g s", what, e, self._backoff)

    def _write_batch_and_count(self, batch: list[tuple[Any, dict[str, Any] | None]]) -> None:
        self._write_batch(batch)  # raises (stays queued) when the file cannot be written
        for rec, _ in batch:
            if rec.attempt_id == 0:
                left = self.unstored_iterations[rec.run_id] - 1
                if left > 0:
                    self.unstored_iterations[rec.run_id] = left
                else:
                    del self.unstored_iterations[rec.run_id]

    def _write_batch(self, batch: list[tuple[Any, dict[str, Any] | None]]) -> None:
        try:
            self.store.record_evaluations(batch)
            return
        except Exception as e:  # noqa: BLE001 - retried one by one below
            if is_environmental(e):
                raise
            if len(batch) > 1:
                log.warning("writing %d evaluations in one transaction failed (%s); writing them one by one", len(batch), e)
            else:
                self._failed(batch[0][0], e)
                return
        for rec, state in batch:  # idempotent: a record already stored is not written again
            try:
                self.store.record_evaluation(rec, state)
            except Exception as e:  # noqa: BLE001 - the loop carries on; the others are written
                if is_environmental(e):
                    raise
                self._failed(rec, e)

    def _failed(self, rec: Any, e: Exception) -> None:
        log.exception("could not record evaluation %s/%d", rec.run_id, rec.iteration)
        self._note_error(f"could not record evaluation {rec.run_id}/{rec.iteration}: {e}")

    def run_started(self, m: RunMachine, cmd: Started, setup: SetupResult | None) -> None:
        """The run's row, ``running``, with what its set-up chose and the engine's first snapshot,
        queued: written by the next :meth:`flush` with the other runs started in the same loop
        step, in one transaction, before any evaluation (a 10,000-run campaign starts in a few
        transactions, not 10,000: issue 17, finding 6)."""
        self._pending_runs.append(
            _run_record(
                m,
                "running",
                bounds=setup.bounds if setup else None,
                similar_object=cmd.source,
                similar_distance=setup.distance if setup else None,
                setup=setup.setup_json() if setup is not None else None,
                bo_state=cmd.state,
            )
        )

    def run_finished(self, m: RunMachine, cmd: Finished) -> None:
        """The run's result (when done) and final status with the engine's last snapshot, queued
        after the run's rows (so the file never shows a result ahead of them); a run that
        finished before it ever started (set-up failed, cancelled while waiting) gets its row
        here."""
        from memory.records import RunResultRecord

        status = cmd.state.value
        if cmd.state is RunState.DONE and cmd.result is not None:
            r = cmd.result
            result = RunResultRecord(
                **_run_keys(m),
                best_params=dict(r.best_params),
                final_scores=[float(x) for x in r.final_scores],
                final_mean=float(r.final_mean),
                n_search=m.spec.budget.n_init + m.spec.budget.n_infill,
            )
            self.enqueue(f"the result of run {m.run_id}", lambda: self.store.put_run_result(result))
        snapshot = None
        if m.bo is not None:
            try:
                snapshot = m.bo.to_state()
            except Exception:  # noqa: BLE001 - an engine that failed may not snapshot
                snapshot = None
        reason = cmd.reason if cmd.state is not RunState.DONE else None
        row = _run_record(m, status, status_reason=reason)

        def write_status() -> None:
            if self.store.get_run(m.run_id) is not None:
                self.store.set_run_status(m.run_id, status, snapshot, reason=reason)
            else:
                self.store.put_run(row)

        self.enqueue(f"the status of run {m.run_id}", write_status, ends=m.run_id)


@dataclass(frozen=True)
class RunHistory:
    """What the memory holds of a run's evaluations: how many (``told``), the best search score,
    and the number of rows per iteration (``recorded``, for ``Resumed``)."""

    told: int = 0
    best: float | None = None
    recorded: dict[int, int] = field(default_factory=dict)


def run_history(store: MemoryStore, run_id: str) -> RunHistory:
    """The :class:`RunHistory` of ``run_id`` from its episodic rows."""
    evals = store.evaluations(run_id=run_id)
    recorded: dict[int, int] = {}
    for e in evals:
        recorded[e.iteration] = recorded.get(e.iteration, 0) + 1
    scores = [e.score for e in evals if e.score is not None and e.phase.value != "final"]
    return RunHistory(told=len(evals), best=max(scores) if scores else None, recorded=recorded)
