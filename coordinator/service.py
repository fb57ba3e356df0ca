"""The coordinator process: queued campaigns, their BO runs, scheduling onto worker slots, resume.

Two layers:

- :class:`Coordinator` — the service loop. One thread owns every piece of state (campaigns,
  :class:`~coordinator.runmachine.RunMachine` per run, the :class:`~coordinator.scheduler.Scheduler`)
  and drains one inbox: dispatcher events (forwarded from ``Dispatcher.events``), set-ups and
  proposals computed on the proposal executor, and control requests. It executes the machines'
  commands: GP fits + CMA-ES (``BORun.ask``, ~0.1 s) and meta-learning set-ups run on a
  :class:`~concurrent.futures.ThreadPoolExecutor`, never on the loop, so dispatch never stalls;
  results go to the memory with the run's BO snapshot in one transaction
  (``MemoryStore.record_evaluation``), which is what :meth:`Coordinator.resume` restarts from.
- :class:`CoordinatorService` — the process shell: opens the Zenoh router session, the
  :class:`~coordinator.dispatch.Dispatcher`, the :class:`~coordinator.assets.AssetServer` and
  the control queryables (``bofarm/v1/control/*``), runs the loop, and closes everything.

Zenoh callbacks never touch state: the control queryables only put the query on the inbox; the
loop answers it (a Zenoh query may be replied to from another thread, then dropped).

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
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any, Protocol

from coordinator.campaign import Campaign, RunSpec, check_bo, expand_runs, parse_campaign
from coordinator.runmachine import (
    Ask,
    AskFailed,
    AskPermit,
    BOEngine,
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
)
from coordinator.scheduler import Candidate, Scheduler
from shared.errors import BofarmError, InvalidTransitionError, MetaLearningError, ProtocolError, UnknownObjectError
from shared.objects import ObjectSpec
from shared.protocol import Message
from shared.protocol_control import (
    CampaignInfo,
    CancelReply,
    CancelRequest,
    ErrorReply,
    ListReply,
    ListRequest,
    QueryReply,
    QueryRequest,
    RunInfo,
    StatusReply,
    StatusRequest,
    SubmitReply,
    SubmitRequest,
    WorkerInfo,
    decode_request,
)
from shared.space import DEFAULT_SPACE, SearchSpace

if TYPE_CHECKING:  # pragma: no cover
    import zenoh

    from memory import MemoryStore
    from shared.transport import TransportConfig

log = logging.getLogger(__name__)

Bounds = dict[str, tuple[float, float]]


# --- seams -----------------------------------------------------------------------------------
class DispatcherLike(Protocol):
    """What the loop uses of :class:`coordinator.dispatch.Dispatcher` (FARM_INTERFACE.md)."""

    events: queue.Queue[Any]

    def submit(self, job: Any) -> None: ...
    def cancel(self, job_ids: Iterable[str]) -> None: ...
    def free_slots(self) -> int: ...
    def queued(self) -> int: ...
    def workers(self) -> list[Any]: ...


class MetaLearner(Protocol):
    """Meta-learning the set-up of a run needs (runs on the set-up executor). Optional methods,
    used when present (:class:`MemoryMetaLearner` has them): ``nearest(target, candidates, k)``,
    ``source_bounds(source, method) -> BoundsChoice``, ``bounding_box(sources, margin)``,
    ``update_object(name)``; see :mod:`coordinator.meta.conditions`."""

    def most_similar(self, target: str, candidates: list[str]) -> tuple[str, float | None]: ...
    def reduced_bounds(self, source: str, seed: int) -> Bounds: ...
    def seed_points(self, source: str, k: int) -> list[dict[str, float]]: ...


BOFactory = Callable[[RunSpec, SearchSpace, "list[dict[str, float]] | None"], BOEngine]
BORestore = Callable[[dict[str, Any]], BOEngine]


def default_bo_factory(spec: RunSpec, space: SearchSpace, seed_points: list[dict[str, float]] | None) -> BOEngine:
    """A real :class:`coordinator.bo.BORun` with the campaign's budget and BO settings."""
    from coordinator.bo import BOConfig, BORun

    cfg = BOConfig(**{**spec.bo, **spec.budget.model_dump()})
    return BORun(space, cfg, seed=spec.bo_seed, seed_points=seed_points)


def default_bo_restore(state: dict[str, Any]) -> BOEngine:
    from coordinator.bo import BORun

    return BORun.from_state(state)


class ObjectResolver:
    """Object names, specs and mesh bytes the coordinator knows: the memory's objects, then the
    built-in catalogue (``shared.catalogue``). Thread-safe (read-only)."""

    def __init__(self, store: MemoryStore | None, *, use_catalogue: bool = True, extra: Iterable[ObjectSpec] = ()) -> None:
        self._specs: dict[str, ObjectSpec] = {}
        self._catalogue_names: dict[str, str] = {}  # sha256 -> name, built-in meshes
        self._store = store
        if use_catalogue:
            try:
                from shared import catalogue
            except ImportError:  # catalogue not installed in this build
                catalogue = None  # type: ignore[assignment]
            if catalogue is not None:
                for name, spec in catalogue.catalogue().items():
                    self._specs[name] = spec
                    self._catalogue_names[spec.mesh_sha256] = name
        if store is not None:
            for rec in store.list_objects():
                self._specs[rec.name] = rec.spec
        for spec in extra:
            self._specs[spec.name] = spec

    def names(self) -> set[str]:
        return set(self._specs)

    def spec(self, name: str) -> ObjectSpec | None:
        return self._specs.get(name)

    def asset(self, sha256: str) -> bytes | None:
        """Mesh bytes by hash (memory assets first, then the generated catalogue meshes)."""
        if self._store is not None and self._store.has_asset(sha256):
            return self._store.get_asset(sha256)
        name = self._catalogue_names.get(sha256)
        if name is not None:
            from shared import catalogue

            return catalogue.mesh_bytes(name)
        return None


class MemoryMetaLearner:
    """The default meta-learner over the memory: the similarity module
    (``coordinator.meta.similarity.SimilarityModel``, PointNet when its checkpoint is found)
    and the paper's bounds reducer (``coordinator.meta.bounds``). Features are cached in the
    memory (``object_features``), reduced bounds stored with their provenance."""

    def __init__(self, store: MemoryStore, resolver: ObjectResolver, model: Any = None) -> None:
        self.store = store
        self.resolver = resolver
        self._model = model
        self._lock = threading.Lock()

    def _feature(self, model: Any, name: str) -> Any:
        import numpy as np

        from memory.records import FeatureRecord

        def stored() -> Any:
            for rec in self.store.get_features(model.descriptor, model.model_version):
                if rec.object_name == name:
                    return np.asarray(rec.feature, dtype=float)
            return None

        f = stored()
        if f is not None:
            return f
        spec = self.resolver.spec(name)
        data = self.resolver.asset(spec.mesh_sha256) if spec is not None else None
        if data is None:
            raise MetaLearningError(f"no mesh for object {name!r}: cannot compute its shape feature")
        f = model.feature(data)
        remember_objects(self.store, self.resolver, [name])
        self.store.put_feature(
            FeatureRecord(object_name=name, descriptor=model.descriptor, model_version=model.model_version, feature=[float(x) for x in f])
        )
        return stored()  # as stored, so a later (resumed) choice computes the very same distances

    def most_similar(self, target: str, candidates: list[str]) -> tuple[str, float | None]:
        return self.nearest(target, candidates, 1)[0]

    def nearest(self, target: str, candidates: list[str], k: int) -> list[tuple[str, float | None]]:
        """The ``k`` candidates nearest to ``target`` by shape feature, nearest first."""
        from coordinator.meta.similarity import SimilarityModel

        with self._lock:
            if self._model is None:
                self._model = SimilarityModel()
            model = self._model
            q = self._feature(model, target)
            known = {c: self._feature(model, c) for c in candidates}
        return [(str(name), float(dist)) for name, dist in model.nearest(q, known, k=k)]

    def reduced_bounds(self, source: str, seed: int) -> Bounds:
        """The paper's reduced bounds of ``source`` (``seed`` is ignored: the reducer's seed
        derives from the source runs, see :func:`coordinator.meta.conditions.reduction_seed`)."""
        return dict(self.source_bounds(source, "paper").bounds)

    def source_bounds(self, source: str, method: str = "paper") -> Any:
        """Reduced bounds of ``source`` (``method`` ``paper`` or ``extension``) as a
        :class:`~coordinator.meta.conditions.BoundsChoice`: the stored ``reduced_bounds`` row
        when it was computed from the very runs that would be used now (procedural memory,
        written when the object's runs completed), else computed, stored with provenance and
        returned."""
        from coordinator.meta.bounds import BoundExtension, reduce_bounds_for_object
        from coordinator.meta.conditions import BoundsChoice, choose_source_runs, reduction_seed

        runs = choose_source_runs(self.store.list_runs(object_name=source), prefer_default=method == "paper")
        if not runs:
            raise MetaLearningError(f"known object {source!r} has no finished run to reduce bounds from")
        stored = self.store.latest_reduced_bounds(source, method)
        if stored is not None and sorted(stored.source_runs) == runs:
            return BoundsChoice(
                bounds=dict(stored.bounds), method=stored.method, bounds_id=stored.bounds_id,
                source_runs=tuple(stored.source_runs), n_total=stored.n_total, n_best=stored.n_best, reused=True,
            )
        ext = BoundExtension(hard_limits=DEFAULT_SPACE) if method == "extension" else None
        red = reduce_bounds_for_object(self.store, source, rng=reduction_seed(runs), runs=runs, extension=ext)
        bid = self.store.put_reduced_bounds(red.to_record(source))
        return BoundsChoice(
            bounds=dict(red.space.bounds()), method=red.method, bounds_id=bid, source_runs=tuple(red.source_runs),
            n_total=red.n_total, n_best=red.n_best, reused=False,
            provenance={"extended": [p.name for p in red.params if any(p.extended)]} if ext else {},
        )

    def bounding_box(self, sources: list[str], margin: float = 0.0) -> Any:
        """The bounding box (inside the default bounds) of the best search point of every
        finished run of ``sources`` (Perrone et al. 2019)."""
        from coordinator.meta.bounds import bounding_box_for_objects
        from coordinator.meta.conditions import BoundsChoice

        box = bounding_box_for_objects(self.store, sources, DEFAULT_SPACE, margin=margin)
        runs = sorted({it.run_id for name in sources for it in self.store.search_iterations(name)})
        return BoundsChoice(
            bounds=dict(box.space.bounds()), method="bbox", source_runs=tuple(runs), n_total=box.n_points,
            n_best=box.n_points, provenance={"source_objects": list(box.source_objects), "margin": box.margin,
                                             "slack_quantile": box.slack_quantile, "min_width": box.min_width},
        )

    def update_object(self, name: str) -> Any:
        """Developmental memory: after ``name``'s runs completed, recompute its reduced bounds
        (paper) from its finished runs and store them with provenance, unless the stored ones
        already come from those runs. Returns the :class:`BoundsChoice`, or None when the object
        has too little data (logged)."""
        from shared.errors import InsufficientDataError

        try:
            choice = self.source_bounds(name, "paper")
        except (InsufficientDataError, MetaLearningError) as e:
            log.info("procedural memory of %s not updated: %s", name, e)
            return None
        log.info("procedural memory of %s: reduced bounds #%s (%s)", name, choice.bounds_id,
                 "unchanged" if choice.reused else "recomputed")
        return choice

    def seed_points(self, source: str, k: int) -> list[dict[str, float]]:
        results = sorted(self.store.run_results(source), key=lambda r: (-r.final_mean, r.run_id))
        if not results:
            raise MetaLearningError(f"known object {source!r} has no finished run to seed from")
        return [dict(r.best_params) for r in results[:k]]


# --- inbox items -----------------------------------------------------------------------------
@dataclass(frozen=True)
class _SetupResult:
    run_id: str
    bo: BOEngine | None
    source: str | None = None
    distance: float | None = None
    bounds: Bounds | None = None
    error: str | None = None
    setup: Any = None  # coordinator.meta.conditions.MetaSetup


@dataclass(frozen=True)
class _AskResult:
    run_id: str
    n: int
    proposals: list[Any] | None
    error: str | None = None


@dataclass(frozen=True)
class _Control:
    endpoint: str
    payload: bytes
    reply: Callable[[Message], None]


_STOP = object()


@dataclass
class _CampaignState:
    campaign_id: str
    campaign: Campaign
    order: int
    created_at: float
    runs: list[str] = field(default_factory=list)
    state: str = "queued"


@dataclass(frozen=True)
class CoordinatorConfig:
    """Knobs of the service loop. ``job_timeout_margin_s`` is added to each evaluation's time
    limit to give the job's lease; ``proposal_threads`` compute set-ups and asks."""

    job_timeout_margin_s: float = 30.0
    proposal_threads: int = 1
    poll_s: float = 0.1
    #: results told to the BO engines are written in one transaction per loop step (at most
    #: this many per transaction; ``1`` writes each one at once, as before)
    record_batch_max: int = 256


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
        self.campaigns: dict[str, _CampaignState] = {}
        self.scheduler = Scheduler()
        self._jobs: dict[str, str] = {}  # job_id -> run_id
        self._setup_info: dict[str, _SetupResult] = {}
        self._updates: list[Future[None]] = []  # developmental memory updates in progress
        self._asking_points = 0
        self._executor = ThreadPoolExecutor(max_workers=config.proposal_threads, thread_name_prefix="bofarm-propose")
        # set-ups may load PointNet and compute features (seconds): their own thread, so that
        # they never hold up the asks of running runs
        self._setup_executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="bofarm-setup")
        self._query_executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="bofarm-query")
        self._order = 0
        self._stopped = threading.Event()
        self._pump_thread: threading.Thread | None = None
        self._pending_records: list[tuple[Any, dict[str, Any] | None]] = []  # (EvaluationRecord, state)
        self.errors: list[str] = []  # recent rejected inputs / internal errors (bounded)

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
        self._setup_executor.shutdown(wait=True, cancel_futures=True)
        self._query_executor.shutdown(wait=True, cancel_futures=True)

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
        self._flush_records()
        self._schedule()
        return n

    def drain_dispatcher(self) -> None:
        """Move waiting dispatcher events to the inbox (tests that call :meth:`step` directly)."""
        while True:
            try:
                self.inbox.put(self.dispatcher.events.get_nowait())
            except queue.Empty:
                return

    def _note_error(self, msg: str) -> None:
        self.errors.append(msg)
        del self.errors[:-100]

    # ------------------------------------------------------------------ items
    def _handle_item(self, item: Any) -> None:
        try:
            if isinstance(item, _Control):
                self._handle_control(item)
            elif isinstance(item, _SetupResult):
                self._on_setup(item)
            elif isinstance(item, _AskResult):
                self._asking_points -= item.n
                ev: Event = (
                    Proposed(item.proposals) if item.error is None else AskFailed(item.error)  # type: ignore[arg-type]
                )
                self._feed(item.run_id, ev)
            else:
                self._on_dispatch_event(item)
        except InvalidTransitionError as e:
            log.warning("ignored: %s", e)
            self._note_error(str(e))
        except Exception as e:  # noqa: BLE001 - the loop must survive any single bad item
            log.exception("coordinator: error handling %s", type(item).__name__)
            self._note_error(f"internal error handling {type(item).__name__}: {e}")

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
                self._executor.submit(self._do_ask, cmd)
            elif isinstance(cmd, Setup):
                self._setup_executor.submit(self._do_setup, cmd.spec)
            elif isinstance(cmd, Record):
                self._record(m, cmd)
            elif isinstance(cmd, Started):
                self._flush_records()
                self._started(m, cmd)
            elif isinstance(cmd, CancelJobs):
                for j in cmd.job_ids:
                    self._jobs.pop(j, None)
                self.dispatcher.cancel(cmd.job_ids)
            elif isinstance(cmd, Finished):
                self._flush_records()  # a run's rows are stored before it is marked finished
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

    def _do_setup(self, spec: RunSpec) -> None:
        """On the set-up executor: similar object(s), bounds, seed points
        (:func:`coordinator.meta.conditions.plan_setup`), then the BO engine."""
        from coordinator.meta.conditions import plan_setup

        try:
            candidates = sorted({r.object_name for r in self.store.run_results()}) if spec.condition.needs_source else []
            setup = plan_setup(spec, candidates, self.meta)
            bo = self.bo_factory(spec, setup.space(DEFAULT_SPACE), list(setup.seed_points) or None)
            self.inbox.put(_SetupResult(spec.run_id, bo, setup.source, setup.distance, setup.bounds, setup=setup))
        except Exception as e:  # noqa: BLE001 - a failed set-up aborts that run only
            if not isinstance(e, BofarmError):
                log.exception("set-up of run %s failed", spec.run_id)
            self.inbox.put(_SetupResult(spec.run_id, None, error=f"set-up failed: {e}"))

    def _update_memory(self, object_name: str) -> None:
        """On the set-up executor (before any set-up queued after it): the developmental memory
        update of an object whose runs completed (``MetaLearner.update_object`` when present)."""
        update = getattr(self.meta, "update_object", None)
        if update is None:
            return
        try:
            update(object_name)
        except Exception as e:  # noqa: BLE001 - a failed update must not stop the loop
            log.exception("procedural memory update of %s failed", object_name)
            self._note_error(f"procedural memory update of {object_name} failed: {e}")

    def _on_setup(self, res: _SetupResult) -> None:
        if res.bo is None:
            self._feed(res.run_id, SetupFailed(res.error or "set-up failed"))
            return
        self._setup_info[res.run_id] = res
        msg = res.setup.message() if res.setup is not None else (f"similar object: {res.source}" if res.source else None)
        self._feed(res.run_id, SetupDone(res.bo, source=res.source, message=msg))

    def _started(self, m: RunMachine, cmd: Started) -> None:
        from memory.records import RunRecord

        info = self._setup_info.pop(m.run_id, None)
        self.store.put_run(
            RunRecord(
                run_id=m.run_id,
                campaign_id=m.spec.campaign_id,
                object_name=m.spec.object_name,
                condition=m.spec.condition.value,
                seed=m.spec.bo_seed,
                status="running",
                bounds=info.bounds if info else None,
                similar_object=cmd.source,
                similar_distance=info.distance if info else None,
                setup=info.setup.to_json() if info is not None and info.setup is not None and info.setup.source else None,
                bo_state=cmd.state,
            )
        )
        cs = self.campaigns.get(m.spec.campaign_id)
        if cs is not None and cs.state == "queued":
            cs.state = "running"
            self.store.set_campaign_status(cs.campaign_id, "running")

    def _record(self, m: RunMachine, cmd: Record) -> None:
        from memory.records import EvalPhase, EvaluationRecord

        rec = EvaluationRecord(
            campaign_id=m.spec.campaign_id,
            run_id=m.run_id,
            object_name=m.spec.object_name,
            condition=m.spec.condition.value,
            phase=EvalPhase(cmd.phase),
            iteration=cmd.iteration,
            attempt_id=cmd.attempt_id,
            params=dict(cmd.request.params),
            outcome=cmd.outcome,
            seed=cmd.request.seed,
            sim_settings=cmd.request.settings,
            worker_id=cmd.worker_id or None,
        )
        self._pending_records.append((rec, cmd.state))
        if len(self._pending_records) >= self.config.record_batch_max:
            self._flush_records()

    def _flush_records(self) -> None:
        """Write the evaluations told since the last flush, with their BO snapshots, in one
        transaction (:meth:`MemoryStore.record_evaluations`).

        Called at the end of every loop step and before any other write of the loop (a run's
        start or end, control requests), so the file never shows a run ahead of its rows. A result
        told but not yet written when the process dies is evaluated again after a resume (same
        seed, same score), exactly as one that had not arrived. If the batch fails, each record is
        retried alone so that one bad record cannot take the others with it.
        """
        batch, self._pending_records = self._pending_records, []
        if not batch:
            return
        try:
            self.store.record_evaluations(batch)
            return
        except Exception as e:  # noqa: BLE001 - never out of the loop; retried one by one below
            if len(batch) > 1:
                log.warning("writing %d evaluations in one transaction failed (%s); writing them one by one", len(batch), e)
            else:
                log.exception("could not record evaluation %s/%d", batch[0][0].run_id, batch[0][0].iteration)
                self._note_error(f"could not record evaluation {batch[0][0].run_id}/{batch[0][0].iteration}: {e}")
                return
        for rec, state in batch:
            try:
                self.store.record_evaluation(rec, state)
            except Exception as e:  # noqa: BLE001 - the loop carries on; the others are written
                log.exception("could not record evaluation %s/%d", rec.run_id, rec.iteration)
                self._note_error(f"could not record evaluation {rec.run_id}/{rec.iteration}: {e}")

    def _finished(self, m: RunMachine, cmd: Finished) -> None:
        from memory.records import RunResultRecord

        status = cmd.state.value
        if cmd.state is RunState.DONE and cmd.result is not None:
            r = cmd.result
            self.store.put_run_result(
                RunResultRecord(
                    run_id=m.run_id,
                    campaign_id=m.spec.campaign_id,
                    object_name=m.spec.object_name,
                    condition=m.spec.condition.value,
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
        if self.store.get_run(m.run_id) is not None:
            self.store.set_run_status(m.run_id, status, snapshot)
        else:  # finished before it ever started (set-up failed, cancelled while waiting)
            from memory.records import RunRecord

            self.store.put_run(
                RunRecord(
                    run_id=m.run_id,
                    campaign_id=m.spec.campaign_id,
                    object_name=m.spec.object_name,
                    condition=m.spec.condition.value,
                    seed=m.spec.bo_seed,
                    status=status,
                )
            )
        if cmd.reason and cmd.state is RunState.ABORTED:
            log.warning("run %s aborted: %s", m.run_id, cmd.reason)
        self._after_run_finished(m)

    def _after_run_finished(self, m: RunMachine) -> None:
        cs = self.campaigns.get(m.spec.campaign_id)
        if cs is None:
            return
        runs = [self.machines[r] for r in cs.runs]
        same = [r for r in runs if r.spec.object_name == m.spec.object_name]
        if all(r.state.is_finished() for r in same) and any(r.state is RunState.DONE for r in same):
            # developmental memory: queued on the set-up executor before the set-ups that the
            # SourcesDone below starts, so those see the object's updated procedural memory
            self._updates.append(self._setup_executor.submit(self._update_memory, m.spec.object_name))
            self._updates = [f for f in self._updates if not f.done()]
        if m.spec.role == "known" and all(r.state.is_finished() for r in runs if r.spec.role == "known"):
            for r in runs:
                if r.state is RunState.WAITING:
                    self._execute(r, r.handle(SourcesDone()))
        if all(r.state.is_finished() for r in runs) and cs.state not in ("done", "cancelled"):
            cs.state = "done"
            self.store.set_campaign_status(cs.campaign_id, "done")
            self.scheduler.forget(cs.campaign_id)
            log.info("campaign %s done", cs.campaign_id)

    # ------------------------------------------------------------------ scheduling
    def capacity(self) -> int:
        """Idle worker slots not yet spoken for by queued jobs or asks in progress."""
        return self.dispatcher.free_slots() - self.dispatcher.queued() - self._asking_points

    def _schedule(self) -> None:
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
        campaign = parse_campaign(text, "toml" if fmt == "toml" else "yaml", known_objects=self.resolver.names(), where=where)
        check_bo(campaign, where)
        cid = f"{_slug(campaign.name)}-{secrets.token_hex(3)}"
        created = self.clock()
        self.store.put_campaign(
            CampaignRecord(
                campaign_id=cid,
                name=campaign.name,
                status="queued",
                priority=campaign.priority,
                config={"campaign": campaign.model_dump(mode="json", exclude_unset=True), "text": text, "format": fmt},
                created_at=datetime.fromtimestamp(created, UTC).replace(tzinfo=None),
            )
        )
        # runs are derived from the stored campaign (expand_runs is deterministic): each is
        # written when it starts (Started) or finishes, not here, so a large campaign is queued
        # in one transaction
        specs = expand_runs(campaign, cid)
        self._remember_objects(campaign)
        cs = self._add_campaign(cid, campaign, created, specs)
        known_done = not any(s.role == "known" for s in specs)
        for spec in specs:
            m = self.machines[spec.run_id]
            self._execute(m, m.handle(Start(sources_done=known_done)))
        log.info("campaign %s (%s) queued: %d runs", cid, campaign.name, len(specs))
        return cs.campaign_id, len(specs)

    def _remember_objects(self, campaign: Campaign) -> None:
        """Put the campaign's catalogue objects (spec + mesh bytes) into the semantic memory, so
        that their features, runs and bounds refer to a stored object."""
        remember_objects(self.store, self.resolver, campaign.object_names())

    def _add_campaign(self, cid: str, campaign: Campaign, created: float, specs: list[RunSpec]) -> _CampaignState:
        self._order += 1
        cs = _CampaignState(cid, campaign, self._order, created, [s.run_id for s in specs])
        self.campaigns[cid] = cs
        for spec in specs:
            self.machines[spec.run_id] = RunMachine(spec, object_hash=self._hash_of(spec.object_name))
        return cs

    def _hash_of(self, name: str) -> str | None:
        spec = self.resolver.spec(name)
        return spec.mesh_sha256 if spec is not None else None

    def cancel(self, campaign_id: str) -> int:
        """Cancel every unfinished run of a campaign; return how many were cancelled."""
        cs = self.campaigns.get(campaign_id)
        if cs is not None and cs.state in ("done", "cancelled"):
            raise UnknownObjectError(f"campaign {campaign_id!r} is already {cs.state}; nothing to cancel")
        if cs is None:
            if self.store.get_campaign(campaign_id) is not None:
                raise UnknownObjectError(f"campaign {campaign_id!r} is already finished; nothing to cancel")
            raise UnknownObjectError(f"no campaign {campaign_id!r}; `farm list` shows the campaign ids")
        n = 0
        for run_id in cs.runs:
            m = self.machines[run_id]
            if not m.state.is_finished():
                n += 1
                self._execute(m, m.handle(Cancel()))
        cs.state = "cancelled"
        self.store.set_campaign_status(campaign_id, "cancelled")
        self.scheduler.forget(campaign_id)
        return n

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
                campaign = Campaign.model_validate(rec.config["campaign"])
            except Exception as e:  # noqa: BLE001 - one unreadable campaign must not stop the others
                log.error("campaign %s cannot be resumed: %s", rec.campaign_id, e)
                self._note_error(f"campaign {rec.campaign_id} cannot be resumed: {e}")
                continue
            specs = expand_runs(campaign, rec.campaign_id)
            created = _epoch(rec.created_at) if rec.created_at else self.clock()
            cs = self._add_campaign(rec.campaign_id, campaign, created, specs)
            cs.state = rec.status
            stored = {r.run_id: r for r in self.store.list_runs(campaign_id=rec.campaign_id)}
            to_start = []
            for spec in specs:
                m = self.machines[spec.run_id]
                r = stored.get(spec.run_id)
                evals = self.store.evaluations(run_id=spec.run_id) if r is not None else []
                told = len(evals)
                recorded: dict[int, int] = {}
                for e in evals:
                    recorded[e.iteration] = recorded.get(e.iteration, 0) + 1
                scores = [e.score for e in evals if e.score is not None and e.phase.value != "final"]
                best = max(scores) if scores else None
                if r is not None and r.status in ("done", "aborted", "cancelled"):
                    m.state = RunState(r.status)
                    m.told, m.best, m.source = told, best, r.similar_object
                    res = self.store.get_run_result(spec.run_id)
                    m.final_mean = res.final_mean if res else None
                    m.phase = "done" if r.status == "done" else r.status
                elif r is not None and r.bo_state is not None:
                    bo = self.bo_restore(r.bo_state)
                    msg = f"similar object: {r.similar_object}" if r.similar_object else None
                    self._execute(m, m.handle(Resumed(bo, source=r.similar_object, message=msg, told=told, best=best, recorded=recorded)))
                else:
                    to_start.append(m)
            known_done = all(self.machines[r].state.is_finished() for r in cs.runs if self.machines[r].spec.role == "known")
            for m in to_start:
                self._execute(m, m.handle(Start(sources_done=known_done)))
            # a crash between the last run's finish and the campaign's status update
            if all(self.machines[r].state.is_finished() for r in cs.runs):
                cs.state = "done"
                self.store.set_campaign_status(cs.campaign_id, "done")
            n += 1
            log.info("campaign %s resumed", rec.campaign_id)
        return n

    # ------------------------------------------------------------------ control
    def _handle_control(self, c: _Control) -> None:
        self._flush_records()  # replies and control writes see every result told so far
        try:
            req = decode_request(c.payload, c.endpoint)
        except ProtocolError as e:
            self._note_error(f"control/{c.endpoint}: {e}")
            c.reply(ErrorReply(error=str(e)))
            return
        try:
            if isinstance(req, QueryRequest):
                self._query_executor.submit(self._answer_query, req, c.reply)
                return
            c.reply(self.answer(req))
        except Exception as e:  # noqa: BLE001 - bad input never crashes the coordinator
            log.exception("control %s failed", c.endpoint)
            c.reply(ErrorReply(error=f"internal error: {type(e).__name__}: {e}"))

    def answer(self, req: Any) -> Message:
        """The reply to one decoded control request (loop thread; queries excepted)."""
        if isinstance(req, SubmitRequest):
            try:
                cid, n = self.submit(req.text, req.format, req.filename)
            except BofarmError as e:
                self._note_error(str(e))
                return SubmitReply(ok=False, error=str(e))
            return SubmitReply(ok=True, campaign_id=cid, n_runs=n)
        if isinstance(req, CancelRequest):
            try:
                n = self.cancel(req.campaign_id)
            except BofarmError as e:
                return CancelReply(ok=False, error=str(e))
            return CancelReply(ok=True, cancelled_runs=n)
        if isinstance(req, StatusRequest):
            if req.campaign_id is not None and req.campaign_id not in self.campaigns:
                if self.store.get_campaign(req.campaign_id) is None:
                    return StatusReply(ok=False, error=f"no campaign {req.campaign_id!r}; `farm list` shows the ids")
            return StatusReply(
                ok=True,
                campaigns=self.campaign_infos(req.campaign_id, with_runs=True),
                workers=self.worker_infos(),
                queued_jobs=self.dispatcher.queued(),
            )
        if isinstance(req, ListRequest):
            return ListReply(ok=True, campaigns=self.campaign_infos(None, with_runs=False))
        return ErrorReply(error=f"unsupported request {type(req).__name__}")

    def _answer_query(self, req: QueryRequest, reply: Callable[[Message], None]) -> None:
        try:
            cols, rows, truncated = self.store.query(req.sql, req.limit)
            reply(QueryReply(ok=True, columns=cols, rows=[[_jsonable(v) for v in r] for r in rows], truncated=truncated))
        except BofarmError as e:
            reply(QueryReply(ok=False, error=str(e)))
        except Exception as e:  # noqa: BLE001
            log.exception("query failed")
            reply(QueryReply(ok=False, error=f"internal error: {type(e).__name__}: {e}"))

    def campaign_infos(self, campaign_id: str | None, with_runs: bool) -> list[CampaignInfo]:
        out = []
        live = dict(self.campaigns)
        for rec in self.store.list_campaigns():
            if campaign_id is not None and rec.campaign_id != campaign_id:
                continue
            cs = live.get(rec.campaign_id)
            if cs is not None:
                ms = [self.machines[r] for r in cs.runs]
                runs = [self._run_info(m) for m in ms] if with_runs else []
                out.append(
                    CampaignInfo(
                        campaign_id=cs.campaign_id,
                        name=cs.campaign.name,
                        state=cs.state,
                        priority=cs.campaign.priority,
                        created_at=cs.created_at,
                        n_runs=len(ms),
                        n_done=sum(m.state.is_finished() for m in ms),
                        evaluations=sum(m.told for m in ms),
                        planned_evaluations=sum(m.spec.budget.total for m in ms),
                        runs=runs,
                    )
                )
            else:  # finished before this process started: from the memory
                out.append(self._stored_campaign_info(rec, with_runs))
        return out

    def _stored_campaign_info(self, rec: Any, with_runs: bool) -> CampaignInfo:
        """A campaign that is not live (finished before this process started), from the memory."""
        cid = _sql_str(rec.campaign_id)
        per_run = {
            row[0]: (int(row[1]), row[2])
            for row in self.store.query(
                "SELECT run_id, count(*), max(CASE WHEN phase <> 'final' THEN score END) "
                f"FROM episodic WHERE campaign_id = '{cid}' GROUP BY 1",
                100_000,
            )[1]
        }
        try:
            budget_total = Campaign.model_validate(rec.config["campaign"]).budget.total
        except Exception:  # noqa: BLE001 - an old or foreign config: show what was done
            budget_total = 0
        runs_db = self.store.list_runs(campaign_id=rec.campaign_id)
        finals = {r.run_id: r.final_mean for r in self.store.run_results() if r.campaign_id == rec.campaign_id}
        runs = []
        if with_runs:
            for i, r in enumerate(runs_db):
                told, best = per_run.get(r.run_id, (0, None))
                idx = r.run_id.rsplit("/r", 1)[-1]
                runs.append(
                    RunInfo(
                        run_id=r.run_id,
                        object_name=r.object_name,
                        condition=r.condition,
                        run_index=int(idx) if idx.isdigit() else i,
                        state=r.status,
                        phase="done" if r.status == "done" else None,
                        iteration=told,
                        total=budget_total or told,
                        pending=0,
                        best=best,
                        final_mean=finals.get(r.run_id),
                        source=r.similar_object,
                    )
                )
        n_eval = sum(t for t, _ in per_run.values())
        return CampaignInfo(
            campaign_id=rec.campaign_id,
            name=rec.name,
            state=rec.status,
            priority=rec.priority,
            created_at=_epoch(rec.created_at),
            n_runs=len(runs_db),
            n_done=sum(r.status in ("done", "aborted", "cancelled") for r in runs_db),
            evaluations=n_eval,
            planned_evaluations=max(n_eval, budget_total * len(runs_db)),
            runs=runs,
        )

    def _run_info(self, m: RunMachine) -> RunInfo:
        return RunInfo(
            run_id=m.run_id,
            object_name=m.spec.object_name,
            condition=m.spec.condition.value,
            run_index=m.spec.run_index,
            state=m.state.value,
            phase=m.phase,
            iteration=m.told,
            total=m.spec.budget.total,
            pending=len(m.pending),
            best=m.best,
            final_mean=m.final_mean,
            source=m.source,
            message=m.message,
        )

    def worker_infos(self) -> list[WorkerInfo]:
        now = self.clock()
        out = []
        for w in self.dispatcher.workers():
            last = getattr(w, "last_seen", None)
            out.append(
                WorkerInfo(
                    worker_id=w.worker_id,
                    slots=w.slots,
                    busy=w.busy,
                    done=w.done,
                    failures=w.failures,
                    last_seen_s=(now - last) if last else None,
                )
            )
        return out

    def is_idle(self) -> bool:
        """Every campaign finished and the memory updated (the demo and tests wait for this)."""
        return all(cs.state in ("done", "cancelled") for cs in self.campaigns.values()) and all(
            f.done() for f in list(self._updates)
        )


def remember_objects(store: MemoryStore, resolver: ObjectResolver, names: Iterable[str]) -> None:
    """Store each named object the memory lacks (spec + mesh bytes from the resolver)."""
    from memory.records import ObjectRecord

    have = {rec.name for rec in store.list_objects()}
    for name in names:
        spec = resolver.spec(name)
        if name in have or spec is None:
            continue
        store.put_object(ObjectRecord(spec=spec), mesh_bytes=resolver.asset(spec.mesh_sha256))


def _epoch(naive_utc: datetime) -> float:
    """Seconds since the epoch of a naive UTC datetime (how the memory stores times)."""
    return naive_utc.replace(tzinfo=UTC).timestamp()


def _iteration_of(job_id: str) -> int:
    """``run/12`` or the re-proposal ``run/12.1`` -> 12."""
    return int(job_id.rsplit("/", 1)[1].split(".", 1)[0])


def _slug(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9]+", "-", name).strip("-").lower()
    return (s or "campaign")[:40]


def _sql_str(s: str) -> str:
    return s.replace("'", "''")


def _jsonable(v: Any) -> Any:
    if v is None or isinstance(v, bool | int | float | str):
        return v
    if isinstance(v, bytes | bytearray | memoryview):
        return bytes(v).hex()
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    return str(v)


# --- the process shell -----------------------------------------------------------------------
class CoordinatorService:
    """The coordinator process: Zenoh router session + dispatcher + asset server + control
    queryables around a :class:`Coordinator`. Use as a context manager, or :meth:`start` /
    :meth:`close`; :meth:`serve_forever` blocks."""

    def __init__(
        self,
        db: str,
        transport: TransportConfig,
        *,
        dispatch_config: Any = None,
        coordinator_config: CoordinatorConfig = CoordinatorConfig(),
        bo_factory: BOFactory = default_bo_factory,
        bo_restore: BORestore = default_bo_restore,
        meta: MetaLearner | None = None,
    ) -> None:
        self.db = db
        self.transport = transport
        self.dispatch_config = dispatch_config
        self.coordinator_config = coordinator_config
        self.bo_factory, self.bo_restore, self.meta = bo_factory, bo_restore, meta
        self.session: zenoh.Session | None = None
        self.store: MemoryStore | None = None
        self.dispatcher: Any = None
        self.assets: Any = None
        self.coordinator: Coordinator | None = None
        self._queryables: list[Any] = []
        self.hello: Any = None  # coordinator.hello.HelloServer (version skew refusals)
        self._thread: threading.Thread | None = None

    def start(self, *, background: bool = True) -> CoordinatorService:
        """Open everything, resume unfinished campaigns, start the loop (in a thread by default)."""
        from coordinator.assets import AssetServer
        from coordinator.dispatch import DispatchConfig, Dispatcher
        from memory import MemoryStore
        from shared import keys
        from shared.transport import open_session

        try:
            self.store = MemoryStore.open(self.db)
            self.session = open_session(self.transport)
            from coordinator.hello import HelloServer

            self.hello = HelloServer(self.session)  # first: a peer of another version is told at once
            self.dispatcher = Dispatcher(self.session, self.dispatch_config or DispatchConfig())
            resolver = ObjectResolver(self.store)
            self.assets = AssetServer(self.session, resolver.asset)
            self.coordinator = Coordinator(
                self.store,
                self.dispatcher,
                resolver=resolver,
                meta=self.meta,
                bo_factory=self.bo_factory,
                bo_restore=self.bo_restore,
                config=self.coordinator_config,
            )
            import coordinator.bo  # noqa: F401 - imported once here, not on the loop at the first submit

            self.coordinator.resume()
            for name in keys.CONTROL_NAMES:
                self._queryables.append(self.session.declare_queryable(keys.control(name), self._on_query(name)))
            self.dispatcher.start()
        except BaseException:
            self.close()
            raise
        if background:
            self._thread = threading.Thread(target=self.coordinator.run, name="bofarm-coordinator", daemon=True)
            self._thread.start()
        return self

    def _on_query(self, endpoint: str) -> Callable[[Any], None]:
        inbox = self.coordinator.inbox  # type: ignore[union-attr]

        def on_query(query: Any) -> None:  # on a Zenoh thread: hand over, never block
            payload = query.payload.to_bytes() if query.payload is not None else b""
            key = query.key_expr

            def reply(msg: Message) -> None:
                try:
                    query.reply(key, msg.encode())
                except Exception as e:  # noqa: BLE001 - the client may be gone
                    log.warning("could not reply to a %s request: %s", endpoint, e)
                finally:
                    query.drop()

            inbox.put(_Control(endpoint, payload, reply))

        return on_query

    def serve_forever(self) -> None:
        """Run the loop on this thread until :meth:`stop` (e.g. from a signal handler)."""
        if self.coordinator is None:
            self.start(background=False)
        assert self.coordinator is not None  # noqa: S101
        self.coordinator.run()

    def stop(self) -> None:
        if self.coordinator is not None:
            self.coordinator.stop()

    def close(self) -> None:
        """Stop the loop and close the dispatcher, queryables, Zenoh session and memory."""
        if self.coordinator is not None:
            self.coordinator.stop()
        if self._thread is not None:
            # the loop finishes the item it is handling (a DuckDB write, a status reply) first
            self._thread.join(timeout=30)
            if self._thread.is_alive():
                log.warning("the coordinator loop did not stop within 30 s; closing anyway")
            self._thread = None
        for q in self._queryables:
            try:
                q.undeclare()
            except Exception:  # noqa: BLE001,S110 - closing anyway
                pass
        self._queryables.clear()
        if self.hello is not None:
            _close(self.hello)
            self.hello = None
        if self.assets is not None:
            _close(self.assets)
            self.assets = None
        if self.dispatcher is not None:
            _close(self.dispatcher)
            self.dispatcher = None
        if self.coordinator is not None:
            self.coordinator.close()
        if self.session is not None:
            try:
                self.session.close()
            except Exception:  # noqa: BLE001,S110
                pass
            self.session = None
        if self.store is not None:
            self.store.close()
            self.store = None

    def __enter__(self) -> CoordinatorService:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _close(obj: Any) -> None:
    try:
        obj.close()
    except Exception as e:  # noqa: BLE001 - closing anyway
        log.warning("closing %s: %s", type(obj).__name__, e)


__all__ = [
    "Coordinator",
    "CoordinatorConfig",
    "CoordinatorService",
    "MemoryMetaLearner",
    "ObjectResolver",
    "default_bo_factory",
    "default_bo_restore",
]
