"""The control endpoints ``bofarm/v1/control/{submit,cancel,status,list,query}``: from a Zenoh
query to its reply.

- :func:`queryable_handler` is the Zenoh side (a Zenoh thread): it only wraps the query into a
  :class:`ControlItem` and puts it on the loop's inbox, never touching state.
- :class:`ControlHandler` is the loop side: it decodes the request
  (``shared.protocol_control.decode_request``), answers submit / cancel / status / list on the
  loop thread from what :class:`ControlTarget` (the :class:`~coordinator.service.Coordinator`)
  offers, and runs SQL queries (``MemoryStore.query``, read-only) on its own thread. Bad input
  gets an ``ErrorReply`` (or ``ok=False``), never an exception out of the loop.
- :func:`campaign_infos`, :func:`run_info`, :func:`worker_infos`: the status views, live
  campaigns from their run machines, finished ones from the memory.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from coordinator.campaign import Campaign
from coordinator.runmachine import RunMachine
from coordinator.service.recording import epoch_of
from shared.errors import BofarmError, ProtocolError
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

if TYPE_CHECKING:  # pragma: no cover
    from coordinator.service.loop import CampaignState, DispatcherLike
    from memory import MemoryStore

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ControlItem:
    """One control request on the loop's inbox: the endpoint it came on, its bytes, and how to
    reply (once; thread-safe)."""

    endpoint: str
    payload: bytes
    reply: Callable[[Message], None]


def queryable_handler(endpoint: str, put: Callable[[ControlItem], None]) -> Callable[[Any], None]:
    """The callback of the Zenoh queryable of ``endpoint``: hands each query to ``put`` (the
    loop's ``inbox.put``) as a :class:`ControlItem` whose ``reply`` answers and drops the query."""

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

        put(ControlItem(endpoint, payload, reply))

    return on_query


class ControlTarget(Protocol):
    """What the control handlers use of the loop (:class:`~coordinator.service.Coordinator`)."""

    store: MemoryStore
    dispatcher: DispatcherLike
    campaigns: Mapping[str, CampaignState]
    machines: Mapping[str, RunMachine]
    clock: Callable[[], float]

    def submit(self, text: str, fmt: str = "yaml", filename: str | None = None) -> tuple[str, int]: ...
    def cancel(self, campaign_id: str) -> int: ...
    def note_error(self, msg: str) -> None: ...


class ControlHandler:
    """Answers control requests for ``target`` (see the module docstring). :meth:`close` joins
    the query thread."""

    def __init__(self, target: ControlTarget) -> None:
        self.target = target
        self._query_executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="bofarm-query")

    def close(self) -> None:
        self._query_executor.shutdown(wait=True, cancel_futures=True)

    def handle(self, c: ControlItem) -> None:
        """Decode and answer one request (loop thread; a query is answered on the query thread)."""
        try:
            req = decode_request(c.payload, c.endpoint)
        except ProtocolError as e:
            self.target.note_error(f"control/{c.endpoint}: {e}")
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
        t = self.target
        if isinstance(req, SubmitRequest):
            try:
                cid, n = t.submit(req.text, req.format, req.filename)
            except BofarmError as e:
                t.note_error(str(e))
                return SubmitReply(ok=False, error=str(e))
            return SubmitReply(ok=True, campaign_id=cid, n_runs=n)
        if isinstance(req, CancelRequest):
            try:
                n = t.cancel(req.campaign_id)
            except BofarmError as e:
                return CancelReply(ok=False, error=str(e))
            return CancelReply(ok=True, cancelled_runs=n)
        if isinstance(req, StatusRequest):
            if req.campaign_id is not None and req.campaign_id not in t.campaigns:
                if t.store.get_campaign(req.campaign_id) is None:
                    return StatusReply(ok=False, error=f"no campaign {req.campaign_id!r}; `farm list` shows the ids")
            rec = getattr(t, "recorder", None)
            campaigns = campaign_infos(t.store, t.campaigns, t.machines, req.campaign_id, with_runs=True, recorder=rec)
            now = t.clock()
            return StatusReply(
                ok=True,
                campaigns=campaigns,
                workers=worker_infos(t.dispatcher.workers(), now),
                queued_jobs=t.dispatcher.queued(),
                memory_error=rec.error if rec is not None else None,
                security=getattr(t, "exposure", None),
            )
        if isinstance(req, ListRequest):
            return ListReply(ok=True, campaigns=campaign_infos(t.store, t.campaigns, t.machines, None, with_runs=False,
                                                               recorder=getattr(t, "recorder", None)))
        return ErrorReply(error=f"unsupported request {type(req).__name__}")

    def _answer_query(self, req: QueryRequest, reply: Callable[[Message], None]) -> None:
        """On the query thread: a read-only SQL query of the memory."""
        try:
            cfg = getattr(self.target, "config", None)
            timeout = getattr(cfg, "query_timeout_s", 30.0)
            cols, rows, truncated = self.target.store.query(req.sql, req.limit, timeout_s=timeout)
            reply(QueryReply(ok=True, columns=cols, rows=[[_jsonable(v) for v in r] for r in rows], truncated=truncated))
        except BofarmError as e:
            reply(QueryReply(ok=False, error=str(e)))
        except Exception as e:  # noqa: BLE001
            log.exception("query failed")
            reply(QueryReply(ok=False, error=f"internal error: {type(e).__name__}: {e}"))


# --- status views ----------------------------------------------------------------------------
def campaign_infos(
    store: MemoryStore,
    live: Mapping[str, CampaignState],
    machines: Mapping[str, RunMachine],
    campaign_id: str | None,
    with_runs: bool,
    recorder: Any = None,
) -> list[CampaignInfo]:
    """Every campaign of the memory (or only ``campaign_id``), in the memory's order: the live
    ones from their run machines, the others (finished before this process started) from the
    memory. ``with_runs``: include each run's :class:`RunInfo`.

    Nothing is shown that is not in the file (issue 17, finding 8): with the ``recorder`` (the
    loop's :class:`~coordinator.service.recording.Recorder`), iterations told but not yet written
    are not counted, and a run or campaign whose final status is not yet written is shown as
    ``storing`` (not done)."""
    out = []
    unstored = getattr(recorder, "unstored_iterations", {})
    ends = getattr(recorder, "unstored_ends", set())
    live = dict(live)
    for rec in store.list_campaigns():
        if campaign_id is not None and rec.campaign_id != campaign_id:
            continue
        cs = live.get(rec.campaign_id)
        if cs is not None:
            ms = [machines[r] for r in cs.runs]
            out.append(
                CampaignInfo(
                    campaign_id=cs.campaign_id,
                    name=cs.campaign.name,
                    state="storing" if cs.campaign_id in ends else cs.state,
                    priority=cs.campaign.priority,
                    created_at=cs.created_at,
                    n_runs=len(ms),
                    n_done=sum(m.state.is_finished() and m.run_id not in ends for m in ms),
                    evaluations=sum(m.iterations - unstored.get(m.run_id, 0) for m in ms),
                    planned_evaluations=sum(m.spec.budget.total for m in ms),
                    runs=[run_info(m, unstored.get(m.run_id, 0), m.run_id in ends) for m in ms] if with_runs else [],
                )
            )
        else:
            out.append(stored_campaign_info(store, rec, with_runs))
    return out


def stored_campaign_info(store: MemoryStore, rec: Any, with_runs: bool) -> CampaignInfo:
    """A campaign that is not live (finished before this process started), from the memory."""
    cid = _sql_str(rec.campaign_id)
    per_run = {
        row[0]: (int(row[1]), row[2])
        for row in store.query(
            "SELECT run_id, count(DISTINCT iteration), max(CASE WHEN phase <> 'final' THEN score END) "
            f"FROM episodic WHERE campaign_id = '{cid}' GROUP BY 1",
            100_000,
        )[1]
    }
    try:
        budget_total = Campaign.model_validate(rec.config["campaign"]).budget.total
    except Exception:  # noqa: BLE001 - an old or foreign config: show what was done
        budget_total = 0
    runs_db = store.list_runs(campaign_id=rec.campaign_id)
    finals = {r.run_id: r.final_mean for r in store.run_results() if r.campaign_id == rec.campaign_id}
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
        created_at=epoch_of(rec.created_at),
        n_runs=len(runs_db),
        n_done=sum(r.status in ("done", "aborted", "cancelled") for r in runs_db),
        evaluations=n_eval,
        planned_evaluations=max(n_eval, budget_total * len(runs_db)),
        runs=runs,
    )


def run_info(m: RunMachine, unstored: int = 0, end_unstored: bool = False) -> RunInfo:
    """A live run's :class:`RunInfo`, from its machine; ``unstored``: its iterations told but not
    yet in the file (not counted); ``end_unstored``: its final status is not yet in the file
    (shown as ``storing``)."""
    return RunInfo(
        run_id=m.run_id,
        object_name=m.spec.object_name,
        condition=m.spec.condition.value,
        run_index=m.spec.run_index,
        state="storing" if end_unstored else m.state.value,
        phase=m.phase,
        iteration=m.iterations - unstored,
        total=m.spec.budget.total,
        pending=len(m.pending),
        best=m.best,
        final_mean=m.final_mean,
        source=m.source,
        message=m.message,
    )


def worker_infos(workers: list[Any], now: float) -> list[WorkerInfo]:
    """:class:`WorkerInfo` of the dispatcher's ``workers()`` (``WorkerStatus``), ``now`` in the
    clock of their ``last_seen``."""
    out = []
    for w in workers:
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
