"""One BO run of a campaign as a pure state machine: ``RunMachine.handle(event) -> list[Command]``.

No Zenoh, DuckDB, threads or clock in here (dask's worker state machine style): the coordinator's
service loop feeds events (set-up finished, proposals computed, result arrived, job poisoned,
cancel) and executes the commands (compute a set-up or an ask off the dispatch path, submit a job,
record an evaluation with the BO state snapshot, finish the run).

Determinism: a run asks only when it has no pending iteration, and always the same number of
points for a given phase (the whole initial design, ``batch_size`` infill points, the whole final
phase), so its sequence of asks and tells does not depend on timing. Evaluation seeds come from
:meth:`RunSpec.eval_seed` (campaign seed, run index, iteration), never from the dispatch attempt.
An iteration whose evaluation failed may be re-proposed by the engine (failure policy
``repropose``): the re-proposal is a new evaluation, with job id ``{run_id}/{it}.{k}``, seed
``eval_seed(it, k)`` and record attempt id ``k`` (the k-th evaluation of that iteration).

While the machine is ``ASKING`` its BO engine is lent to the command executor (:class:`Ask`
carries it); the machine does not touch it until :class:`Proposed` or :class:`AskFailed` comes back.
When the ask ran in a proposal process on a copy restored from the engine's snapshot,
:class:`Proposed` brings that copy back and it replaces the lent engine.

State diagram::

    NEW --Start--> WAITING --SourcesDone--> PREPARING --SetupDone--> READY <-----------+
     |                                          |                      | AskPermit     |
     +--Start (no wait)-------------------------+                      v               |
                                              SetupFailed           ASKING --Proposed--> RUNNING
                                                  v                    | AskFailed    (no pending)
                                              ABORTED <----------------+       RUNNING --> DONE
    any unfinished state --Cancel--> CANCELLED
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Protocol

from coordinator.campaign import RunSpec
from shared.errors import InvalidTransitionError
from shared.evaluation import EvalOutcome, EvalRequest, EvalStatus


class RunState(str, Enum):
    NEW = "new"
    WAITING = "waiting"  # for the campaign's known runs (sources_first)
    PREPARING = "preparing"  # similarity + bounds / seed points being computed
    READY = "ready"  # no pending iteration: wants an ask
    ASKING = "asking"  # proposals being computed off the dispatch path
    RUNNING = "running"  # evaluations in flight
    DONE = "done"
    ABORTED = "aborted"
    CANCELLED = "cancelled"

    def is_finished(self) -> bool:
        return self in (RunState.DONE, RunState.ABORTED, RunState.CANCELLED)


class BOEngine(Protocol):
    """The part of :class:`coordinator.bo.BORun` the machine uses (see docs/architecture.md)."""

    def ask(self, n: int = 1) -> list[Any]: ...
    def tell(self, iteration: int, score: float) -> None: ...
    def tell_failure(self, iteration: int, reason: str) -> None: ...
    def to_state(self) -> dict[str, Any]: ...

    @property
    def phase(self) -> Any: ...

    @property
    def pending(self) -> Any: ...


# --- events ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Start:
    """The run enters the service (new, or after a restart with no BO state yet)."""

    sources_done: bool = True  # every known run of the campaign is done


@dataclass(frozen=True)
class SourcesDone:
    pass


@dataclass(frozen=True)
class SetupDone:
    """The BO engine is ready (created, or restored from its snapshot)."""

    bo: BOEngine
    source: str | None = None  # similar known object used by the condition
    message: str | None = None
    told: int = 0  # evaluations already told (restored run)
    best: float | None = None  # best observed score so far (restored run)
    recorded: dict[int, int] | None = None  # evaluations recorded per iteration (restored run)


@dataclass(frozen=True)
class Resumed(SetupDone):
    """A restarted coordinator restores the run from its stored BO state snapshot (from NEW)."""


@dataclass(frozen=True)
class SetupFailed:
    reason: str


@dataclass(frozen=True)
class AskPermit:
    """The scheduler lets this run ask now (slots are free)."""


@dataclass(frozen=True)
class Proposed:
    proposals: list[Any]  # list[coordinator.bo.Proposal]
    #: the engine after the ask when the ask ran on a restored copy of the lent engine (a
    #: proposal process, :mod:`coordinator.service.proposals`): it replaces the lent one
    bo: BOEngine | None = None


@dataclass(frozen=True)
class AskFailed:
    reason: str


@dataclass(frozen=True)
class ResultArrived:
    iteration: int
    attempt_id: int
    worker_id: str
    outcome: EvalOutcome


@dataclass(frozen=True)
class JobPoisoned:
    iteration: int
    attempt_id: int
    worker_id: str
    reason: str


@dataclass(frozen=True)
class Cancel:
    pass


Event = Start | SourcesDone | SetupDone | Resumed | SetupFailed | AskPermit | Proposed | AskFailed | ResultArrived | JobPoisoned | Cancel


# --- commands --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Setup:
    """Compute the run's set-up (similar object, reduced bounds / seed points, BO engine) off the
    dispatch path, then feed back :class:`SetupDone` or :class:`SetupFailed`."""

    run_id: str
    spec: RunSpec


@dataclass(frozen=True)
class Ask:
    """Call ``bo.ask(n)`` off the dispatch path, then feed back :class:`Proposed` / :class:`AskFailed`."""

    run_id: str
    bo: BOEngine
    n: int


@dataclass(frozen=True)
class SubmitJob:
    job_id: str  # f"{run_id}/{iteration}"
    run_id: str
    iteration: int
    phase: str
    request: EvalRequest
    priority: int


@dataclass(frozen=True)
class Record:
    """Write one evaluation (or a poisoned job) and the BO state after its tell, in one transaction.

    ``attempt_id``: the evaluation's number within its iteration (0, or k for the k-th
    re-proposal), which keys the episodic row with ``(run_id, iteration)``; the dispatcher's own
    attempt counter (re-dispatches after lost workers) is not part of the key."""

    run_id: str
    iteration: int
    attempt_id: int
    worker_id: str
    phase: str
    request: EvalRequest
    outcome: EvalOutcome
    state: dict[str, Any] | None  # None only when the engine failed and cannot snapshot


@dataclass(frozen=True)
class Started:
    """The run has its BO engine: store its initial snapshot (and source) so a restart resumes it."""

    run_id: str
    state: dict[str, Any]
    source: str | None


@dataclass(frozen=True)
class Finished:
    run_id: str
    state: RunState  # DONE / ABORTED / CANCELLED
    result: Any = None  # coordinator.bo.RunResult when DONE
    reason: str | None = None


@dataclass(frozen=True)
class CancelJobs:
    job_ids: list[str]


Command = Setup | Ask | SubmitJob | Record | Started | Finished | CancelJobs


def _phase_name(phase: Any) -> str:
    """``Phase.INFILL`` -> ``"infill"`` (works for an Enum member or a plain string)."""
    return str(phase.name if isinstance(phase, Enum) else phase).lower()


def pending_proposals(bo: BOEngine) -> list[Any]:
    """The engine's asked-but-not-told proposals, in iteration order (``pending`` may be a
    mapping iteration -> Proposal or a sequence of Proposals)."""
    p = bo.pending
    items = list(p.values()) if isinstance(p, dict) else list(p)
    return sorted(items, key=lambda x: x.iteration)


@dataclass
class RunMachine:
    """The state of one run; see the module docstring. ``object_hash``: the asset hash workers use
    to fetch the object's mesh."""

    spec: RunSpec
    object_hash: str | None = None
    state: RunState = RunState.NEW
    bo: BOEngine | None = None
    source: str | None = None
    message: str | None = None
    told: int = 0
    best: float | None = None
    final_mean: float | None = None
    pending: dict[int, SubmitJob] = field(default_factory=dict)
    phase: str | None = None
    #: evaluations recorded per iteration: > 0 when a failed one is re-proposed (new job id,
    #: new seed, next record attempt id)
    recorded: dict[int, int] = field(default_factory=dict)

    @property
    def run_id(self) -> str:
        return self.spec.run_id

    @property
    def iterations(self) -> int:
        """Iterations of the budget with an evaluation recorded: what ``farm status`` counts
        against ``budget.total`` (``told`` also counts the failed evaluations of re-proposed
        iterations, so it can pass the budget: the "61/60" of issue 17, finding 10)."""
        return len(self.recorded)

    # -- queries the scheduler uses -------------------------------------------------------
    @property
    def wants_ask(self) -> bool:
        return self.state is RunState.READY

    def next_ask_size(self) -> int:
        """How many points the next ask requests: the whole initial design in the initial phase,
        ``batch_size`` infill points, the whole final phase (the engine caps an ask at the end of
        its phase). Depends only on the engine's phase, never on timing."""
        b = self.spec.budget
        if self.phase == "initial":
            return b.n_init
        if self.phase == "infill":
            return self.spec.batch_size
        return b.n_final

    # -- the transition function ----------------------------------------------------------
    def handle(self, event: Event) -> list[Command]:
        """Apply one event; return the commands to execute. Raises :class:`InvalidTransitionError`
        for an event that the current state cannot accept (the state is then unchanged)."""
        if isinstance(event, Cancel):
            return self._cancel()
        if self.state is RunState.CANCELLED and isinstance(event, SetupDone | SetupFailed | Proposed | AskFailed):
            return []  # late answer of work started before the cancel
        handler = {
            Start: self._start,
            SourcesDone: self._sources_done,
            SetupDone: self._setup_done,
            Resumed: self._setup_done,
            SetupFailed: self._setup_failed,
            AskPermit: self._ask_permit,
            Proposed: self._proposed,
            AskFailed: self._ask_failed,
            ResultArrived: self._result,
            JobPoisoned: self._poisoned,
        }[type(event)]
        return handler(event)  # type: ignore[operator]

    def _require(self, event: object, *states: RunState) -> None:
        if self.state not in states:
            raise InvalidTransitionError(
                f"run {self.run_id}: {type(event).__name__} is not valid in state {self.state.value} "
                f"(expected {'/'.join(s.value for s in states)})"
            )

    def _start(self, ev: Start) -> list[Command]:
        self._require(ev, RunState.NEW)
        if self.spec.wait_for_sources and not ev.sources_done:
            self.state = RunState.WAITING
            self.message = "waiting for the known objects' runs"
            return []
        self.state = RunState.PREPARING
        self.message = None
        return [Setup(self.run_id, self.spec)]

    def _sources_done(self, ev: SourcesDone) -> list[Command]:
        if self.state is not RunState.WAITING:
            return []  # already past waiting: nothing to do
        self.state = RunState.PREPARING
        self.message = None
        return [Setup(self.run_id, self.spec)]

    def _setup_done(self, ev: SetupDone) -> list[Command]:
        if isinstance(ev, Resumed):
            self._require(ev, RunState.NEW)
        else:
            self._require(ev, RunState.PREPARING)
        self.bo = ev.bo
        self.source = ev.source
        self.message = ev.message
        self.told = ev.told
        self.best = ev.best
        self.recorded = dict(ev.recorded or {})
        self.phase = _phase_name(ev.bo.phase)
        cmds: list[Command] = []
        if not isinstance(ev, Resumed):
            cmds.append(Started(self.run_id, ev.bo.to_state(), ev.source))
        if self.phase in ("done", "aborted"):
            return cmds + self._finish()
        # a restored run: reissue its in-flight iterations (same iteration => same seed)
        jobs = [self._job(p) for p in pending_proposals(ev.bo)]
        if jobs:
            self.state = RunState.RUNNING
            for j in jobs:
                self.pending[j.iteration] = j
            return cmds + list(jobs)
        self.state = RunState.READY
        return cmds

    def _setup_failed(self, ev: SetupFailed) -> list[Command]:
        self._require(ev, RunState.PREPARING)
        self.state = RunState.ABORTED
        self.message = ev.reason
        return [Finished(self.run_id, RunState.ABORTED, reason=ev.reason)]

    def _ask_permit(self, ev: AskPermit) -> list[Command]:
        self._require(ev, RunState.READY)
        if self.bo is None:  # pragma: no cover - READY implies a BO engine
            raise InvalidTransitionError(f"run {self.run_id}: READY without a BO engine")
        self.state = RunState.ASKING
        return [Ask(self.run_id, self.bo, self.next_ask_size())]

    def _proposed(self, ev: Proposed) -> list[Command]:
        self._require(ev, RunState.ASKING)
        if ev.bo is not None:
            self.bo = ev.bo
        assert self.bo is not None  # noqa: S101 - invariant of ASKING, not input validation
        self.phase = _phase_name(self.bo.phase)
        if not ev.proposals:
            if self.phase in ("done", "aborted"):
                return self._finish()
            self.state = RunState.ABORTED
            self.message = "the BO engine returned no proposal although nothing was pending"
            return [Finished(self.run_id, RunState.ABORTED, reason=self.message)]
        self.state = RunState.RUNNING
        jobs = [self._job(p) for p in ev.proposals]
        for j in jobs:
            if j.iteration in self.pending:
                raise InvalidTransitionError(f"run {self.run_id}: iteration {j.iteration} proposed twice")
            self.pending[j.iteration] = j
        return list(jobs)

    def _ask_failed(self, ev: AskFailed) -> list[Command]:
        self._require(ev, RunState.ASKING)
        self.state = RunState.ABORTED
        self.message = f"BO ask failed: {ev.reason}"
        return [Finished(self.run_id, RunState.ABORTED, reason=self.message)]

    def _take(self, ev: ResultArrived | JobPoisoned) -> SubmitJob:
        self._require(ev, RunState.RUNNING)
        job = self.pending.get(ev.iteration)
        if job is None:
            raise InvalidTransitionError(f"run {self.run_id}: result for iteration {ev.iteration}, which is not pending")
        return job

    def _result(self, ev: ResultArrived) -> list[Command]:
        job = self._take(ev)
        assert self.bo is not None  # noqa: S101 - invariant of RUNNING
        out = ev.outcome
        try:
            if out.status is EvalStatus.OK and out.score is not None:
                self.bo.tell(ev.iteration, out.score)
            else:
                self.bo.tell_failure(ev.iteration, out.failure_reason or out.status.value)
        except Exception as e:  # noqa: BLE001 - the engine failed: keep the data, abort the run
            return self._engine_failed(job, ev.attempt_id, ev.worker_id, out, e)
        if out.status is EvalStatus.OK and out.score is not None and job.phase != "final":
            self.best = out.score if self.best is None else max(self.best, out.score)
        return self._after_tell(job, ev.attempt_id, ev.worker_id, out)

    def _poisoned(self, ev: JobPoisoned) -> list[Command]:
        job = self._take(ev)
        assert self.bo is not None  # noqa: S101 - invariant of RUNNING
        reason = f"job poisoned: {ev.reason}"
        outcome = EvalOutcome(status=EvalStatus.FAILED, failure_reason=reason, evaluator="dispatcher")
        try:
            self.bo.tell_failure(ev.iteration, reason)
        except Exception as e:  # noqa: BLE001
            return self._engine_failed(job, ev.attempt_id, ev.worker_id, outcome, e)
        return self._after_tell(job, ev.attempt_id, ev.worker_id, outcome)

    def _engine_failed(self, job: SubmitJob, attempt_id: int, worker_id: str, outcome: EvalOutcome, e: Exception) -> list[Command]:
        """The BO engine raised on a tell (e.g. a degenerate GP fit): the evaluation is still
        recorded (it is data), the run is aborted with the reason, its other jobs cancelled."""
        assert self.bo is not None  # noqa: S101
        del self.pending[job.iteration]
        redo = self.recorded.get(job.iteration, 0)
        self.recorded[job.iteration] = redo + 1
        self.told += 1
        try:
            state = self.bo.to_state()
        except Exception:  # noqa: BLE001 - the snapshot is best effort once the engine failed
            state = None
        cmds: list[Command] = [
            Record(self.run_id, job.iteration, redo, worker_id, job.phase, job.request, outcome, state)  # type: ignore[arg-type]
        ]
        ids = [self.pending[it].job_id for it in sorted(self.pending)]
        self.pending.clear()
        if ids:
            cmds.append(CancelJobs(ids))
        self.state = RunState.ABORTED
        self.message = f"the BO engine failed: {type(e).__name__}: {e}"
        return cmds + [Finished(self.run_id, RunState.ABORTED, reason=self.message)]

    def _after_tell(self, job: SubmitJob, attempt_id: int, worker_id: str, outcome: EvalOutcome) -> list[Command]:
        assert self.bo is not None  # noqa: S101
        del self.pending[job.iteration]
        redo = self.recorded.get(job.iteration, 0)
        self.recorded[job.iteration] = redo + 1
        self.told += 1
        self.phase = _phase_name(self.bo.phase)
        cmds: list[Command] = [
            Record(
                self.run_id,
                job.iteration,
                redo,
                worker_id,
                job.phase,
                job.request,
                outcome,
                self.bo.to_state(),
            )
        ]
        if self.phase in ("done", "aborted"):
            for it in sorted(self.pending):
                cmds.append(CancelJobs([self.pending[it].job_id]))
            self.pending.clear()
            return cmds + self._finish()
        if not self.pending:
            self.state = RunState.READY
        return cmds

    def _finish(self) -> list[Command]:
        assert self.bo is not None  # noqa: S101
        if self.phase == "done":
            self.state = RunState.DONE
            result = getattr(self.bo, "result", None)
            fs = getattr(result, "final_mean", None)
            self.final_mean = float(fs) if fs is not None else None
            return [Finished(self.run_id, RunState.DONE, result=result)]
        self.state = RunState.ABORTED
        self.message = self.message or "the BO run aborted (failure policy)"
        return [Finished(self.run_id, RunState.ABORTED, reason=self.message)]

    def _cancel(self) -> list[Command]:
        if self.state.is_finished():
            return []
        self.state = RunState.CANCELLED
        self.message = "cancelled"
        ids = [self.pending[it].job_id for it in sorted(self.pending)]
        self.pending.clear()
        cmds: list[Command] = []
        if ids:
            cmds.append(CancelJobs(ids))
        cmds.append(Finished(self.run_id, RunState.CANCELLED, reason="cancelled"))
        return cmds

    def _job(self, proposal: Any) -> SubmitJob:
        it = int(proposal.iteration)
        redo = self.recorded.get(it, 0)
        req = EvalRequest(
            object_name=self.spec.object_name,
            object_hash=self.object_hash,
            params={k: float(v) for k, v in dict(proposal.params).items()},
            seed=self.spec.eval_seed(it, redo),
            settings=self.spec.settings,
        )
        return SubmitJob(
            job_id=f"{self.run_id}/{it}" if not redo else f"{self.run_id}/{it}.{redo}",
            run_id=self.run_id,
            iteration=it,
            phase=_phase_name(proposal.phase),
            request=req,
            priority=self.spec.priority,
        )
