"""The record path: the runs' results and BO snapshots written to the memory, and read back on resume.

:class:`Recorder` is the loop's writer of the ``runs``, ``episodic`` and ``run_results`` tables
(the loop thread only; the coordinator is the memory's only writer):

- :meth:`Recorder.record` takes a machine's ``Record`` command (an evaluation told to the engine,
  with the engine's snapshot after the tell) and queues it; :meth:`Recorder.flush` writes the
  queue in one transaction (``MemoryStore.record_evaluations``). The loop flushes at the end of
  every step and before any other write (a control request); :meth:`run_started` and
  :meth:`run_finished` flush first themselves, so the file never shows a run ahead of its rows.
- :meth:`Recorder.run_started` / :meth:`Recorder.run_finished` write the run's row (with what its
  set-up chose, its status and final snapshot) and its result.

:func:`run_history` is the read side used by ``Coordinator.resume``.
"""

from __future__ import annotations

import logging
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


class Recorder:
    """The loop's writes of runs and evaluations (see the module docstring).

    ``batch_max``: at most this many evaluations per transaction (``1`` writes each at once);
    ``note_error(msg)``: how a write that failed is reported (the loop's error list).
    """

    def __init__(self, store: MemoryStore, *, batch_max: int, note_error: Callable[[str], None]) -> None:
        self.store = store
        self.batch_max = batch_max
        self._note_error = note_error
        self._pending: list[tuple[Any, dict[str, Any] | None]] = []  # (EvaluationRecord, BO state)
        self._pending_runs: list[Any] = []  # RunRecords of runs started since the last flush

    @property
    def pending(self) -> int:
        """Evaluations told but not yet written."""
        return len(self._pending)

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
        if len(self._pending) >= self.batch_max:
            self.flush()

    def flush(self) -> None:
        """Write the evaluations queued since the last flush, with their BO snapshots, in one
        transaction (:meth:`MemoryStore.record_evaluations`).

        A result told but not yet written when the process dies is evaluated again after a
        resume (same seed, same score), exactly as one that had not arrived. If the batch fails,
        each record is retried alone so that one bad record cannot take the others with it.
        Never raises (failures go to ``note_error``).
        """
        runs, self._pending_runs = self._pending_runs, []
        if runs:
            # runs started in this step: one transaction, before any of their evaluations
            try:
                self.store.put_runs(runs)
            except Exception as e:  # noqa: BLE001 - never out of the loop
                log.exception("could not record %d started runs", len(runs))
                self._note_error(f"could not record {len(runs)} started runs: {e}")
        batch, self._pending = self._pending, []
        if not batch:
            return
        try:
            self.store.record_evaluations(batch)
            return
        except Exception as e:  # noqa: BLE001 - never out of the loop; retried one by one below
            if len(batch) > 1:
                log.warning("writing %d evaluations in one transaction failed (%s); writing them one by one", len(batch), e)
            else:
                self._failed(batch[0][0], e)
                return
        for rec, state in batch:
            try:
                self.store.record_evaluation(rec, state)
            except Exception as e:  # noqa: BLE001 - the loop carries on; the others are written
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
        """The run's result (when done) and final status with the engine's last snapshot; a run
        that finished before it ever started (set-up failed, cancelled while waiting) gets its
        row here."""
        from memory.records import RunResultRecord

        self.flush()  # a run's rows are stored before it is marked finished
        status = cmd.state.value
        if cmd.state is RunState.DONE and cmd.result is not None:
            r = cmd.result
            self.store.put_run_result(
                RunResultRecord(
                    **_run_keys(m),
                    best_params=dict(r.best_params),
                    final_scores=[float(x) for x in r.final_scores],
                    final_mean=float(r.final_mean),
                    n_search=m.spec.budget.n_init + m.spec.budget.n_infill,
                )
            )
        snapshot = None
        if m.bo is not None:
            try:
                snapshot = m.bo.to_state()
            except Exception:  # noqa: BLE001 - an engine that failed may not snapshot
                snapshot = None
        reason = cmd.reason if cmd.state is not RunState.DONE else None
        if self.store.get_run(m.run_id) is not None:
            self.store.set_run_status(m.run_id, status, snapshot, reason=reason)
        else:
            self.store.put_run(_run_record(m, status, status_reason=reason))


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
