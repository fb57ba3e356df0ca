"""The service loop: queued campaigns, their BO runs, scheduling onto worker slots, resume.

:class:`Coordinator` — one thread owns every piece of state (campaigns,
:class:`~coordinator.runmachine.RunMachine` per run, the :class:`~coordinator.scheduler.Scheduler`)
and drains one inbox: dispatcher events (forwarded from ``Dispatcher.events`` by a pump thread),
set-ups and proposals computed off the loop, and control requests. It executes the machines'
commands:

- ``Setup`` -> :func:`coordinator.service.setup.set_up_run` on the set-up thread (meta-learning,
  may load PointNet); ``Ask`` -> ``BOEngine.ask`` (GP fit + CMA-ES, ~0.1 s) in the proposal
  processes (:class:`~coordinator.service.proposals.ProposalPool`, ``proposal_procs`` > 0: the
  run's snapshot goes to a child process, the engine restored from its answer comes back) or on
  the proposal thread(s) (``proposal_procs = 0``); their results come back through the inbox, so
  dispatch never stalls;
- ``SubmitJob`` / ``CancelJobs`` -> the dispatcher;
- ``Record`` / ``Started`` / ``Finished`` -> the :class:`~coordinator.service.recording.Recorder`
  (results with the run's BO snapshot, one transaction per loop step), which is what
  :meth:`Coordinator.resume` restarts from.

Control requests are answered by :class:`~coordinator.service.control.ControlHandler` on the
loop thread (after the pending results are written).

Determinism: see :mod:`coordinator.runmachine`; a resumed campaign gives the same results as an
uninterrupted one with the same seeds because the asks of a run depend only on its tells and
each evaluation's seed depends only on (campaign seed, run index, iteration).
"""

from __future__ import annotations

import logging
import queue
import re
import secrets
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as futures_wait
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from coordinator.campaign import Campaign, RunSpec, check_bo, expand_runs, from_stored_form, parse_campaign, stored_form
from coordinator.runmachine import (
    Ask,
    AskFailed,
    AskPermit,
    Cancel,
    CancelJobs,
    Command,
    Event,
    Finished,
    JobPoisoned,
    Proposed,
    Record,
    ResultArrived,
    Resumed,
    RunMachine,
    RunState,
    Setup,
    SetupDone,
    SetupFailed,
    SourcesDone,
    Start,
    Started,
    SubmitJob,
    pending_proposals,
)
from coordinator.scheduler import Candidate, Scheduler
from coordinator.service.control import ControlHandler, ControlItem
from coordinator.service.objects import ObjectResolver, remember_objects
from coordinator.service.proposals import PoolResult, ProposalPool, restore_ref
from coordinator.service.recording import Recorder, RunHistory, _run_record, epoch_of, naive_utc, run_history
from coordinator.service.setup import (
    BOFactory,
    BORestore,
    MemoryMetaLearner,
    MetaLearner,
    SetupResult,
    default_bo_factory,
    default_bo_restore,
    set_up_run,
    update_object_memory,
)
from shared.errors import InvalidTransitionError, MemoryStoreError, UnknownObjectError
from shared.protocol import Message

if TYPE_CHECKING:  # pragma: no cover
    from memory import MemoryStore
    from shared.evaluation import SimSettings

log = logging.getLogger(__name__)


class DispatcherLike(Protocol):
    """What the loop uses of :class:`coordinator.dispatch.Dispatcher` (FARM_INTERFACE.md)."""

    events: queue.Queue[Any]

    def submit(self, job: Any) -> None: ...
    def cancel(self, job_ids: Iterable[str]) -> None: ...
    def free_slots(self) -> int: ...
    def queued(self) -> int: ...
    def workers(self) -> list[Any]: ...


# --- inbox items (besides dispatcher events, SetupResult and ControlItem) ---------------------
@dataclass(frozen=True)
class _AskResult:
    run_id: str
    n: int
    proposals: list[Any] | None
    error: str | None = None
    engine: Any = None  # the engine after the ask, restored from a proposal process's answer


_STOP = object()


@dataclass
class CampaignState:
    """A live campaign: its runs (ids, in order) and status (``queued``/``running``/``done``/
    ``cancelled``); ``order`` breaks priority ties (older first)."""

    campaign_id: str
    campaign: Campaign
    order: int
    created_at: float
    runs: list[str] = field(default_factory=list)
    state: str = "queued"


@dataclass(frozen=True)
class CoordinatorConfig:
    """Knobs of the service loop. ``job_timeout_margin_s`` is added to each evaluation's time
    limit to give the job's lease; ``proposal_procs`` child processes compute asks
    (:mod:`coordinator.service.proposals`), or with ``proposal_procs = 0`` the loop's own
    ``proposal_threads`` do (one core at most: the GIL)."""

    job_timeout_margin_s: float = 30.0
    proposal_threads: int = 1
    #: proposal processes (0: asks on ``proposal_threads`` threads of this process); ``farm
    #: coordinator`` defaults to min(4, cores)
    proposal_procs: int = 0
    #: an ask not answered by its proposal process within this time is recomputed in a new one
    proposal_timeout_s: float = 120.0
    poll_s: float = 0.1
    #: results told to the BO engines are written in one transaction per loop step (at most
    #: this many per transaction; ``1`` writes each one at once, as before)
    record_batch_max: int = 256
    #: a user SQL query (``farm query``) is interrupted after this many seconds
    query_timeout_s: float = 30.0
    #: DuckDB memory limit of the coordinator's database (user queries included; issue 17)
    query_memory_limit: str = "2GB"
    #: how the coordinator is reachable ("loopback", "authenticated", "insecure", ...), for status
    exposure: str | None = None


class Coordinator:
    """The service loop over campaigns and runs; see the module docstring.

    ``store``: the memory (this process is its only writer); ``dispatcher``: puts jobs on workers.
    Call :meth:`resume` once, then :meth:`run` (blocking) or :meth:`step` (tests).
    """

    def __init__(
        self,
        store: MemoryStore,
        dispatcher: DispatcherLike,
        *,
        resolver: ObjectResolver | None = None,
        meta: MetaLearner | None = None,
        bo_factory: BOFactory = default_bo_factory,
        bo_restore: BORestore = default_bo_restore,
        config: CoordinatorConfig = CoordinatorConfig(),
        clock: Callable[[], float] = time.time,
        job_spec: Callable[..., Any] | None = None,
    ) -> None:
        self.store = store
        self._job_spec = job_spec  # default: coordinator.dispatch.JobSpec
        self.dispatcher = dispatcher
        self.resolver = resolver if resolver is not None else ObjectResolver(store)
        self.meta = meta if meta is not None else MemoryMetaLearner(store, self.resolver)
        self.bo_factory = bo_factory
        self.bo_restore = bo_restore
        self.config = config
        self.clock = clock
        self.inbox: queue.Queue[Any] = queue.Queue()
        self.machines: dict[str, RunMachine] = {}
        self.campaigns: dict[str, CampaignState] = {}
        self.scheduler = Scheduler()
        self._jobs: dict[str, str] = {}  # job_id -> run_id
        self._setup_info: dict[str, SetupResult] = {}  # set up, not yet started
        self._updates: list[Future[None]] = []  # developmental memory updates in progress
        self._asking_points = 0
        self._executor = ThreadPoolExecutor(max_workers=config.proposal_threads, thread_name_prefix="bofarm-propose")
        self._pool: ProposalPool | None = None
        if config.proposal_procs > 0:
            self._pool = ProposalPool(
                config.proposal_procs,
                self._pool_result,
                restore=restore_ref(bo_restore),
                timeout_s=config.proposal_timeout_s,
            )
        # set-ups may load PointNet and compute features (seconds): their own thread, so that
        # they never hold up the asks of running runs
        self._setup_executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="bofarm-setup")
        self._order = 0
        self._stopped = threading.Event()
        self._pump_thread: threading.Thread | None = None
        self.errors: list[str] = []  # recent rejected inputs / internal errors (bounded)
        self.recorder = Recorder(store, batch_max=config.record_batch_max, note_error=self.note_error)
        self.exposure = config.exposure
        self.control = ControlHandler(self)

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Stop and join every thread of the loop (pump, executors). Idempotent.

        Every thread is joined, none left to the interpreter's exit: a daemon thread that ends
        during interpreter finalisation and drops the last reference to the coordinator frees
        PyTorch tensors (the PointNet model of the meta-learner) there, and the forced unwind of
        that thread through PyTorch's C++ code aborts the process ("terminate called without an
        active exception", exit code 134; seen at the end of `farm demo`).
        """
        self._stopped.set()
        self._join_pump()
        # let the developmental memory updates finish (a lost one is recomputed on demand by the
        # next set-up that needs it, but the memory should not depend on that)
        futures_wait(list(self._updates), timeout=60)
        self._executor.shutdown(wait=True, cancel_futures=True)
        if self._pool is not None:
            self._pool.close()
        self._setup_executor.shutdown(wait=True, cancel_futures=True)
        self.control.close()

    def stop(self) -> None:
        """Ask :meth:`run` to return (thread-safe)."""
        self._stopped.set()
        self.inbox.put(_STOP)

    def run(self) -> None:
        """Process the inbox until :meth:`stop`; the event pump thread is joined before returning."""
        self._pump_thread = threading.Thread(target=self._pump, name="bofarm-events", daemon=True)
        self._pump_thread.start()
        try:
            while not self._stopped.is_set():
                self.step(self.config.poll_s)
        finally:
            self._stopped.set()
            self._join_pump()

    def _join_pump(self) -> None:
        t = self._pump_thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=5.0)  # it polls every 0.2 s
            if t.is_alive():
                log.warning("the event pump thread did not stop within 5 s")
            else:
                self._pump_thread = None

    def _pump(self) -> None:
        """Forward dispatcher events to the inbox (the only thread blocked on ``Dispatcher.events``)."""
        while not self._stopped.is_set():
            try:
                ev = self.dispatcher.events.get(timeout=0.2)
            except queue.Empty:
                continue
            self.inbox.put(ev)

    def step(self, timeout: float | None = 0.0) -> int:
        """Handle every item waiting in the inbox (waiting up to ``timeout`` for the first), then
        schedule. Returns the number of items handled."""
        n = 0
        try:
            item = self.inbox.get(timeout=timeout) if timeout else self.inbox.get_nowait()
        except queue.Empty:
            item = None
        while item is not None:
            if item is _STOP:
                break
            self._handle_item(item)
            n += 1
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                item = None
        self.recorder.flush()
        self._schedule()
        return n

    def drain_dispatcher(self) -> None:
        """Move waiting dispatcher events to the inbox (tests that call :meth:`step` directly)."""
        while True:
            try:
                self.inbox.put(self.dispatcher.events.get_nowait())
            except queue.Empty:
                return

    def note_error(self, msg: str) -> None:
        """Keep ``msg`` in :attr:`errors` (a rejected input, an internal error; the last 100)."""
        self.errors.append(msg)
        del self.errors[:-100]

    # ------------------------------------------------------------------ items
    def _handle_item(self, item: Any) -> None:
        try:
            if isinstance(item, ControlItem):
                self.recorder.flush()  # replies and control writes see every result told so far
                self.control.handle(item)
            elif isinstance(item, SetupResult):
                self._on_setup(item)
            elif isinstance(item, _AskResult):
                self._asking_points -= item.n
                ev: Event = (
                    Proposed(item.proposals, bo=item.engine) if item.error is None else AskFailed(item.error)  # type: ignore[arg-type]
                )
                self._feed(item.run_id, ev)
            else:
                self._on_dispatch_event(item)
        except InvalidTransitionError as e:
            log.warning("ignored: %s", e)
            self.note_error(str(e))
        except Exception as e:  # noqa: BLE001 - the loop must survive any single bad item
            log.exception("coordinator: error handling %s", type(item).__name__)
            self.note_error(f"internal error handling {type(item).__name__}: {e}")

    def _on_dispatch_event(self, ev: Any) -> None:
        kind = type(ev).__name__
        if kind == "JobDone":
            run_id = self._jobs.pop(ev.job_id, None)
            if run_id is None:
                log.warning("result for unknown job %s ignored", ev.job_id)
                return
            self._feed(run_id, ResultArrived(_iteration_of(ev.job_id), ev.attempt_id, ev.worker_id, ev.outcome))
        elif kind == "JobFailed":
            if not ev.poisoned:
                log.info("job %s attempt %d failed on %s (%s); re-dispatched", ev.job_id, ev.attempt_id, ev.worker_id, ev.reason)
                return
            run_id = self._jobs.pop(ev.job_id, None)
            if run_id is None:
                return
            self._feed(run_id, JobPoisoned(_iteration_of(ev.job_id), ev.attempt_id, ev.worker_id, ev.reason))
        elif kind == "ResultRejected":
            log.warning("result of %s attempt %d from %s rejected: %s", ev.job_id, ev.attempt_id, ev.worker_id, ev.reason)
        elif kind == "WorkerJoined":
            log.info("worker %s joined with %d slots", ev.worker_id, ev.slots)
        elif kind == "WorkerLost":
            log.info("worker %s lost: %s", ev.worker_id, ev.reason)
        else:
            log.warning("unknown event %r ignored", ev)

    def _feed(self, run_id: str, ev: Event) -> None:
        m = self.machines.get(run_id)
        if m is None:
            log.warning("event %s for unknown run %s ignored", type(ev).__name__, run_id)
            return
        self._execute(m, m.handle(ev))

    # ------------------------------------------------------------------ commands
    def _execute(self, m: RunMachine, cmds: list[Command]) -> None:
        for cmd in cmds:
            if isinstance(cmd, SubmitJob):
                self._submit_job(m, cmd)
            elif isinstance(cmd, Ask):
                self._asking_points += cmd.n
                if self._pool is not None:
                    self._pool_ask(cmd)
                else:
                    self._executor.submit(self._do_ask, cmd)
            elif isinstance(cmd, Setup):
                self._setup_executor.submit(self._do_setup, cmd.spec)
            elif isinstance(cmd, Record):
                self.recorder.record(m, cmd)
            elif isinstance(cmd, Started):
                self._started(m, cmd)
            elif isinstance(cmd, CancelJobs):
                for j in cmd.job_ids:
                    self._jobs.pop(j, None)
                self.dispatcher.cancel(cmd.job_ids)
            elif isinstance(cmd, Finished):
                self._finished(m, cmd)

    def _submit_job(self, m: RunMachine, cmd: SubmitJob) -> None:
        if self._job_spec is None:
            from coordinator.dispatch import JobSpec

            self._job_spec = JobSpec
        self._jobs[cmd.job_id] = m.run_id
        self.dispatcher.submit(
            self._job_spec(
                job_id=cmd.job_id,
                campaign_id=m.spec.campaign_id,
                run_id=m.run_id,
                iteration=cmd.iteration,
                request=cmd.request,
                timeout_s=cmd.request.settings.time_limit_s + self.config.job_timeout_margin_s,
                priority=cmd.priority,
                obj=self.resolver.spec(m.spec.object_name),
            )
        )

    def _do_ask(self, cmd: Ask) -> None:
        """On the proposal executor: the GP fit + CMA-ES of one ask."""
        try:
            props = cmd.bo.ask(cmd.n)
            self.inbox.put(_AskResult(cmd.run_id, cmd.n, list(props)))
        except Exception as e:  # noqa: BLE001 - any failure of the engine aborts that run only
            log.exception("ask of run %s failed", cmd.run_id)
            self.inbox.put(_AskResult(cmd.run_id, cmd.n, None, f"{type(e).__name__}: {e}"))

    def _pool_ask(self, cmd: Ask) -> None:
        """On the loop: the engine's snapshot to a proposal process (the answer comes back
        through :meth:`_pool_result`)."""
        assert self._pool is not None  # noqa: S101
        try:
            before = [int(p.iteration) for p in pending_proposals(cmd.bo)]
            self._pool.submit(cmd.run_id, cmd.n, cmd.bo.to_state(), before)
        except Exception as e:  # noqa: BLE001 - an engine that cannot snapshot aborts that run only
            log.exception("ask of run %s could not be sent to a proposal process", cmd.run_id)
            self.inbox.put(_AskResult(cmd.run_id, cmd.n, None, f"{type(e).__name__}: {e}"))

    def _pool_result(self, res: PoolResult) -> None:
        """On a proposal pool thread: the answer to the inbox."""
        self.inbox.put(_AskResult(res.key, res.n, res.proposals, res.error, engine=res.engine))

    def _do_setup(self, spec: RunSpec) -> None:
        """On the set-up executor: :func:`~coordinator.service.setup.set_up_run`, result to the inbox."""
        self.inbox.put(set_up_run(spec, self.store, self.meta, self.bo_factory))

    def _update_memory(self, object_name: str, settings: SimSettings | None = None) -> None:
        """On the set-up executor (before any set-up queued after it): the developmental memory
        update of an object whose runs completed."""
        err = update_object_memory(self.meta, object_name, settings)
        if err is not None:
            self.note_error(err)

    def _on_setup(self, res: SetupResult) -> None:
        if res.bo is None:
            self._feed(res.run_id, SetupFailed(res.error or "set-up failed"))
            return
        self._setup_info[res.run_id] = res
        self._feed(res.run_id, SetupDone(res.bo, source=res.source, message=res.message()))

    def _started(self, m: RunMachine, cmd: Started) -> None:
        self.recorder.run_started(m, cmd, self._setup_info.pop(m.run_id, None))
        cs = self.campaigns.get(m.spec.campaign_id)
        if cs is not None and cs.state == "queued":
            cs.state = "running"
            cid = cs.campaign_id
            self.recorder.enqueue(f"the status of campaign {cid}", lambda: self.store.set_campaign_status(cid, "running"))

    def _finished(self, m: RunMachine, cmd: Finished) -> None:
        self.recorder.run_finished(m, cmd)
        if cmd.reason and cmd.state is RunState.ABORTED:
            log.warning("run %s aborted: %s", m.run_id, cmd.reason)
        self._after_run_finished(m)

    def _after_run_finished(self, m: RunMachine) -> None:
        cs = self.campaigns.get(m.spec.campaign_id)
        if cs is None:
            return
        runs = self._runs(cs)
        same = [r for r in runs if r.spec.object_name == m.spec.object_name]
        if all(r.state.is_finished() for r in same) and any(r.state is RunState.DONE for r in same):
            # developmental memory: queued on the set-up executor before the set-ups that the
            # SourcesDone below starts, so those see the object's updated procedural memory
            self._updates.append(self._setup_executor.submit(self._update_memory, m.spec.object_name, m.spec.settings))
            self._updates = [f for f in self._updates if not f.done()]
        if m.spec.role == "known" and all(r.state.is_finished() for r in runs if r.spec.role == "known"):
            for r in runs:
                if r.state is RunState.WAITING:
                    self._execute(r, r.handle(SourcesDone()))
        if all(r.state.is_finished() for r in runs) and cs.state not in ("done", "cancelled"):
            cs.state = "done"
            cid = cs.campaign_id
            self.recorder.enqueue(f"the status of campaign {cid}", lambda: self.store.set_campaign_status(cid, "done"),
                                  ends=cid)
            self.scheduler.forget(cs.campaign_id)
            log.info("campaign %s done", cs.campaign_id)

    # ------------------------------------------------------------------ scheduling
    def capacity(self) -> int:
        """Idle worker slots not yet spoken for by queued jobs or asks in progress."""
        return self.dispatcher.free_slots() - self.dispatcher.queued() - self._asking_points

    def _schedule(self) -> None:
        healthy = self.recorder.healthy
        pause = getattr(self.dispatcher, "pause", None)
        if pause is not None:
            pause(not healthy)  # queued jobs are held too, not only new asks
        if not healthy:
            return  # the memory cannot be written: no new work until the queued writes are stored
        cap = self.capacity()
        if cap <= 0:
            return
        cands = []
        for m in self.machines.values():
            if m.wants_ask:
                cs = self.campaigns[m.spec.campaign_id]
                cands.append(Candidate(m.run_id, cs.campaign_id, m.spec.run_index, m.spec.priority, cs.order, m.next_ask_size()))
        for run_id in self.scheduler.pick(cands, cap):
            self._feed(run_id, AskPermit())

    # ------------------------------------------------------------------ campaigns
    def submit(self, text: str, fmt: str = "yaml", filename: str | None = None) -> tuple[str, int]:
        """Validate and queue a campaign; return ``(campaign_id, n_runs)``. Raises ConfigError /
        UnknownObjectError with the offending fields (the loop carries on)."""
        from memory.records import CampaignRecord

        where = filename or "campaign"
        if not self.recorder.flush(force=True):
            raise MemoryStoreError(f"not queued: {self.recorder.error}")
        campaign = parse_campaign(text, "toml" if fmt == "toml" else "yaml", known_objects=self.resolver.names(), where=where)
        check_bo(campaign, where)
        # run what is stored (every setting pinned), so a resumed campaign is the same campaign
        stored = stored_form(campaign)
        campaign = from_stored_form(stored)
        cid = f"{_slug(campaign.name)}-{secrets.token_hex(3)}"
        created = self.clock()
        self.store.put_campaign(
            CampaignRecord(
                campaign_id=cid,
                name=campaign.name,
                status="queued",
                priority=campaign.priority,
                config={"campaign": stored, "text": text, "format": fmt},
                created_at=naive_utc(created),
            )
        )
        # runs are derived from the stored campaign (expand_runs is deterministic): each is
        # written when it starts (Started) or finishes, not here, so a large campaign is queued
        # in one transaction
        specs = expand_runs(campaign, cid)
        # the campaign's catalogue objects (spec + mesh bytes) go to the semantic memory, so
        # that their features, runs and bounds refer to a stored object
        remember_objects(self.store, self.resolver, campaign.object_names())
        cs = self._add_campaign(cid, campaign, created, specs)
        self._start_runs(cs, self._runs(cs))
        log.info("campaign %s (%s) queued: %d runs", cid, campaign.name, len(specs))
        return cs.campaign_id, len(specs)

    def _add_campaign(self, cid: str, campaign: Campaign, created: float, specs: list[RunSpec]) -> CampaignState:
        self._order += 1
        cs = CampaignState(cid, campaign, self._order, created, [s.run_id for s in specs])
        self.campaigns[cid] = cs
        for spec in specs:
            self.machines[spec.run_id] = RunMachine(spec, object_hash=self.resolver.mesh_hash(spec.object_name))
        return cs

    def _runs(self, cs: CampaignState) -> list[RunMachine]:
        return [self.machines[r] for r in cs.runs]

    def _start_runs(self, cs: CampaignState, to_start: list[RunMachine]) -> None:
        """``Start`` each of ``to_start``; its targets wait unless every known run has finished."""
        known_done = all(m.state.is_finished() for m in self._runs(cs) if m.spec.role == "known")
        for m in to_start:
            self._execute(m, m.handle(Start(sources_done=known_done)))

    def cancel(self, campaign_id: str) -> int:
        """Cancel every unfinished run of a campaign; return how many were cancelled."""
        cs = self.campaigns.get(campaign_id)
        if cs is not None and cs.state in ("done", "cancelled"):
            raise UnknownObjectError(f"campaign {campaign_id!r} is already {cs.state}; nothing to cancel")
        if cs is None:
            if self.store.get_campaign(campaign_id) is not None:
                raise UnknownObjectError(f"campaign {campaign_id!r} is already finished; nothing to cancel")
            raise UnknownObjectError(f"no campaign {campaign_id!r}; `farm list` shows the campaign ids")
        # one pass over the runs and one transaction (issue 17, finding 6: cancelling was
        # O(runs^2) with a write per run, and a restart in between resumed part of it)
        # the evaluations told so far are stored first; nothing changes unless the cancel is stored
        if not self.recorder.flush(force=True):
            raise MemoryStoreError(f"not cancelled: {self.recorder.error}; cancel again once the memory is writable")
        ended = [self.machines[r] for r in cs.runs if not self.machines[r].state.is_finished()]
        stored = {r.run_id for r in self.store.list_runs(campaign_id=campaign_id)}
        new_rows = [_run_record(m, RunState.CANCELLED.value, status_reason="cancelled")
                    for m in ended if m.run_id not in stored]
        self.store.end_campaign(campaign_id, "cancelled", RunState.CANCELLED.value, "cancelled", new_rows)
        for m in ended:
            for cmd in m.handle(Cancel()):
                if not isinstance(cmd, Finished):  # its Finished is what end_campaign stored
                    self._execute(m, [cmd])
        cs.state = "cancelled"
        self.scheduler.forget(campaign_id)
        # the developmental memory of an object whose other runs are done (as _after_run_finished)
        runs = self._runs(cs)
        for obj in sorted({m.spec.object_name for m in ended}):
            same = [r for r in runs if r.spec.object_name == obj]
            if any(r.state is RunState.DONE for r in same):
                settings = same[0].spec.settings
                self._updates.append(self._setup_executor.submit(self._update_memory, obj, settings))
        self._updates = [f for f in self._updates if not f.done()]
        log.info("campaign %s cancelled: %d unfinished runs", campaign_id, len(ended))
        return len(ended)

    def resume(self) -> int:
        """Reload every unfinished campaign from the memory and continue its runs where they
        stopped: finished runs stay finished, a run with a BO snapshot is restored from it (its
        pending iterations are reissued with the same seeds), the others start. Returns the
        number of campaigns resumed."""
        n = 0
        for rec in sorted(self.store.list_campaigns(), key=lambda r: (r.created_at, r.campaign_id)):
            if rec.status in ("done", "cancelled"):
                continue
            try:
                campaign = from_stored_form(rec.config["campaign"])
            except Exception as e:  # noqa: BLE001 - one unreadable campaign must not stop the others
                log.error("campaign %s cannot be resumed: %s", rec.campaign_id, e)
                self.note_error(f"campaign {rec.campaign_id} cannot be resumed: {e}")
                continue
            specs = expand_runs(campaign, rec.campaign_id)
            created = epoch_of(rec.created_at) if rec.created_at else self.clock()
            cs = self._add_campaign(rec.campaign_id, campaign, created, specs)
            cs.state = rec.status
            stored = {r.run_id: r for r in self.store.list_runs(campaign_id=rec.campaign_id)}
            to_start = []
            for spec in specs:
                m = self.machines[spec.run_id]
                r = stored.get(spec.run_id)
                h = run_history(self.store, spec.run_id) if r is not None else RunHistory()
                if r is not None and r.status in ("done", "aborted", "cancelled"):
                    m.state = RunState(r.status)
                    m.told, m.best, m.source = h.told, h.best, r.similar_object
                    m.recorded = dict(h.recorded)
                    res = self.store.get_run_result(spec.run_id)
                    m.final_mean = res.final_mean if res else None
                    m.phase = "done" if r.status == "done" else r.status
                elif r is not None and r.bo_state is not None:
                    bo = self.bo_restore(r.bo_state)
                    msg = f"similar object: {r.similar_object}" if r.similar_object else None
                    resumed = Resumed(bo, source=r.similar_object, message=msg, told=h.told, best=h.best, recorded=h.recorded)
                    self._execute(m, m.handle(resumed))
                else:
                    to_start.append(m)
            self._start_runs(cs, to_start)
            # a crash between the last run's finish and the campaign's status update
            if all(m.state.is_finished() for m in self._runs(cs)):
                cs.state = "done"
                self.store.set_campaign_status(cs.campaign_id, "done")
            n += 1
            log.info("campaign %s resumed", rec.campaign_id)
        return n

    # ------------------------------------------------------------------ control
    def answer(self, req: Any) -> Message:
        """The reply to one decoded control request (loop thread; queries excepted); see
        :meth:`ControlHandler.answer <coordinator.service.control.ControlHandler.answer>`."""
        return self.control.answer(req)

    def is_idle(self) -> bool:
        """Every campaign finished and the memory updated (the demo and tests wait for this)."""
        return all(cs.state in ("done", "cancelled") for cs in self.campaigns.values()) and all(
            f.done() for f in list(self._updates)
        ) and self.recorder.healthy


def _iteration_of(job_id: str) -> int:
    """``run/12`` or the re-proposal ``run/12.1`` -> 12."""
    return int(job_id.rsplit("/", 1)[1].split(".", 1)[0])


def _slug(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9]+", "-", name).strip("-").lower()
    return (s or "campaign")[:40]
