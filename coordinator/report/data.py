"""What a report needs, read from the memory by SQL (read-only ``MemoryStore.query``).

:func:`load_campaign_data` returns a :class:`CampaignData`: the campaign, its runs with their
role (target / known, from the stored campaign file), their final performance (mean of the OK
final evaluations, from the episodic table), every scored evaluation of every run, and the
bounds each meta-learning run searched in. Nothing here draws or computes statistics.

Sources (tables of docs/schema.md): ``campaigns`` (config = the validated campaign file, stored
by the coordinator as ``{"campaign": {...}, "text": ..., "format": ...}``), ``runs`` (condition,
status, bounds used, similar object), ``episodic`` (one row per evaluation attempt),
``reduced_bounds`` (procedural memory, for N and n of the bounds a run used).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from memory import MemoryStore
from memory.records import PARAM_NAMES, Bounds
from shared.errors import ReportError, UnknownCampaignError
from shared.space import DEFAULT_SPACE

#: the Budget defaults of the campaign format (coordinator.campaign.Budget)
DEFAULT_BUDGET = {"n_init": 10, "n_infill": 20, "n_final": 5}
#: the condition without meta-learning
BASELINE = "none"

_MAX_ROWS = 1_000_000


def sql_str(s: str) -> str:
    """A SQL string literal (quotes doubled)."""
    return "'" + s.replace("'", "''") + "'"


def _rows(store: MemoryStore, sql: str) -> list[dict[str, Any]]:
    cols, rows, truncated = store.query(sql, limit=_MAX_ROWS)
    if truncated:
        raise ReportError(f"more than {_MAX_ROWS} rows for one report query; report a smaller campaign")
    return [dict(zip(cols, r)) for r in rows]


@dataclass(frozen=True)
class Evaluation:
    """One scored evaluation (the last OK attempt of an iteration). ``score`` in %."""

    run_id: str
    object_name: str
    condition: str
    phase: str  # initial | infill | final
    iteration: int  # 0-based within the run
    score: float


@dataclass(frozen=True)
class RunInfo:
    """One run of the campaign and its final performance.

    ``final_scores``: the OK final evaluations in iteration order; ``final_mean`` their mean
    (None when there are none); ``complete``: the run is done, or has every expected final
    evaluation; only complete runs enter the results table, figures 6-7 and the statistics.
    """

    run_id: str
    object_name: str
    condition: str
    role: str  # target | known
    status: str
    similar_object: str | None
    similar_distance: float | None
    bounds: Bounds | None
    n_scored: int
    n_failed: int
    final_scores: tuple[float, ...]
    n_final_expected: int
    #: the run's meta-learning set-up (``runs.setup``, coordinator.meta.conditions.MetaSetup.to_json)
    setup: dict[str, Any] | None = None

    @property
    def final_mean(self) -> float | None:
        return sum(self.final_scores) / len(self.final_scores) if self.final_scores else None

    @property
    def complete(self) -> bool:
        if not self.final_scores:
            return False
        return self.status == "done" or len(self.final_scores) >= self.n_final_expected

    def why_incomplete(self) -> str:
        return (f"status {self.status!r}, {len(self.final_scores)}/{self.n_final_expected} final "
                f"evaluations, {self.n_scored} scored evaluations")


@dataclass(frozen=True)
class BoundsUsed:
    """Bounds a meta-learning run searched in, grouped by source object (Table II rows).

    ``bounds_id``/``n_total``/``n_best``/``method`` come from the ``reduced_bounds`` row with
    the same object and bounds, when the memory has one (None otherwise).
    """

    source: str
    bounds: Bounds
    targets: tuple[str, ...]
    run_ids: tuple[str, ...]
    bounds_id: int | None = None
    method: str | None = None
    n_total: int | None = None
    n_best: int | None = None


@dataclass
class CampaignData:
    """Everything a report of one campaign shows, as read from the memory."""

    campaign_id: str
    name: str
    status: str
    created_at: Any
    config: dict[str, Any]
    targets: list[str]  # target objects, in campaign order
    known: list[str]  # objects optimised as sources by the campaign itself
    conditions: list[str]  # of target runs; the baseline ("none") first
    n_init: int
    n_infill: int
    n_final: int
    runs: list[RunInfo]
    evaluations: list[Evaluation]
    bounds_used: list[BoundsUsed] = field(default_factory=list)
    default_bounds: Bounds = field(default_factory=DEFAULT_SPACE.bounds)

    def target_runs(self, complete_only: bool = True) -> list[RunInfo]:
        return [r for r in self.runs if r.role == "target" and (r.complete or not complete_only)]

    @property
    def incomplete(self) -> list[RunInfo]:
        return [r for r in self.runs if not r.complete]


def known_campaigns(store: MemoryStore) -> list[tuple[str, str, str]]:
    """``(campaign_id, name, status)`` of every campaign in the memory, oldest first."""
    rows = _rows(store, "SELECT campaign_id, name, status FROM campaigns ORDER BY created_at, campaign_id")
    return [(r["campaign_id"], r["name"], r["status"]) for r in rows]


def resolve_campaign(store: MemoryStore, campaign: str) -> str:
    """The campaign id of ``campaign`` (an id, or a name that exactly one campaign has).

    Raises :class:`UnknownCampaignError` listing the campaigns the memory holds.
    """
    known = known_campaigns(store)
    if any(cid == campaign for cid, _, _ in known):
        return campaign
    by_name = [cid for cid, name, _ in known if name == campaign]
    if len(by_name) == 1:
        return by_name[0]
    listing = "\n".join(f"  {cid}  ({name}, {status})" for cid, name, status in known) or "  (none)"
    if len(by_name) > 1:
        raise UnknownCampaignError(
            f"{len(by_name)} campaigns are named {campaign!r}; give one id:\n{listing}")
    raise UnknownCampaignError(
        f"no campaign {campaign!r} in the memory {store.path}; campaigns it holds (id, name, status):\n{listing}")


def _bounds(s: str | None) -> Bounds | None:
    if s is None:
        return None
    return {k: (float(v[0]), float(v[1])) for k, v in json.loads(s).items()}


def _same_bounds(a: Bounds, b: Bounds, tol: float = 1e-9) -> bool:
    return set(a) == set(b) and all(
        math.isclose(a[k][0], b[k][0], abs_tol=tol) and math.isclose(a[k][1], b[k][1], abs_tol=tol) for k in a)


def load_campaign_data(store: MemoryStore, campaign: str) -> CampaignData:
    """Read one campaign (id or unique name) from ``store``; see :class:`CampaignData`."""
    cid = resolve_campaign(store, campaign)
    q = sql_str(cid)
    c = _rows(store, f"SELECT campaign_id, name, status, config, created_at FROM campaigns WHERE campaign_id = {q}")[0]
    raw = json.loads(c["config"]) if c["config"] else {}
    cfg: dict[str, Any] = raw.get("campaign", raw) if isinstance(raw, dict) else {}
    budget = {**DEFAULT_BUDGET, **(cfg.get("budget") or {})}
    known = [str(o) for o in cfg.get("known", [])]

    # every scored evaluation; a re-dispatched or re-proposed iteration counts once (its last OK attempt)
    ev_rows = _rows(store, f"""
        SELECT run_id, object_name, condition, phase, iteration, score
        FROM episodic
        WHERE campaign_id = {q} AND status = 'ok' AND score IS NOT NULL
        QUALIFY row_number() OVER (PARTITION BY run_id, iteration ORDER BY attempt_id DESC) = 1
        ORDER BY run_id, iteration""")
    evaluations = [Evaluation(r["run_id"], r["object_name"], r["condition"], r["phase"], int(r["iteration"]),
                              float(r["score"])) for r in ev_rows]

    run_rows = _rows(store, f"""
        SELECT r.run_id, r.object_name, r.condition, r.status, r.similar_object, r.similar_distance,
               r.bounds, {_setup_column(store)} AS setup,
               (SELECT count(*) FROM episodic e WHERE e.run_id = r.run_id AND e.status <> 'ok') AS n_failed
        FROM runs r WHERE r.campaign_id = {q} ORDER BY r.created_at, r.run_id""")
    finals: dict[str, list[float]] = {}
    scored: dict[str, int] = {}
    for e in evaluations:
        scored[e.run_id] = scored.get(e.run_id, 0) + 1
        if e.phase == "final":
            finals.setdefault(e.run_id, []).append(e.score)

    # phase boundaries: from the data where it has both phases, else from the campaign budget
    inits = [e.iteration for e in evaluations if e.phase == "initial"]
    n_init = max(inits) + 1 if inits else int(budget["n_init"])
    search = [e.iteration for e in evaluations if e.phase in ("initial", "infill")]
    n_infill = (max(search) + 1 - n_init) if search and max(search) + 1 > n_init else int(budget["n_infill"])

    runs = []
    for r in run_rows:
        role = "known" if r["object_name"] in known else "target"
        runs.append(RunInfo(
            run_id=r["run_id"], object_name=r["object_name"], condition=r["condition"], role=role,
            status=r["status"], similar_object=r["similar_object"], similar_distance=r["similar_distance"],
            bounds=_bounds(r["bounds"]), n_scored=scored.get(r["run_id"], 0), n_failed=int(r["n_failed"]),
            final_scores=tuple(finals.get(r["run_id"], [])), n_final_expected=int(budget["n_final"]),
            setup=_setup(r["setup"])))

    # runs the campaign file expands to but the coordinator has not stored yet (it writes a run
    # when the run starts): listed as "not started"
    have = {r.run_id for r in runs}
    for run_id, obj, cond, role in expected_runs(cfg, cid):
        if run_id not in have:
            runs.append(RunInfo(
                run_id=run_id, object_name=obj, condition=cond, role=role, status="not started",
                similar_object=None, similar_distance=None, bounds=None, n_scored=0, n_failed=0,
                final_scores=(), n_final_expected=int(budget["n_final"])))

    targets = [str(o) for o in cfg.get("objects", [])]
    seen = {r.object_name for r in runs if r.role == "target"}
    targets = [t for t in targets if t in seen] + sorted(seen - set(targets))
    conds = sorted({r.condition for r in runs if r.role == "target"}, key=lambda s: (s != BASELINE, s))
    order = [str(x) for x in cfg.get("conditions", [])]
    conds.sort(key=lambda s: (s != BASELINE, order.index(s) if s in order else len(order), s))

    return CampaignData(
        campaign_id=cid, name=c["name"], status=c["status"], created_at=c["created_at"], config=cfg,
        targets=targets, known=[k for k in known if any(r.object_name == k for r in runs)],
        conditions=conds, n_init=n_init, n_infill=n_infill, n_final=int(budget["n_final"]),
        runs=runs, evaluations=evaluations, bounds_used=_bounds_used(store, runs))


def expected_runs(cfg: dict[str, Any], campaign_id: str) -> list[tuple[str, str, str, str]]:
    """``(run_id, object, condition, role)`` of every run the stored campaign file expands to
    (``coordinator.campaign.expand_runs``, deterministic); [] when the config is not a campaign
    file of this version (e.g. written by another tool)."""
    from pydantic import ValidationError

    from coordinator.campaign import Campaign, expand_runs

    try:
        campaign = Campaign.model_validate(cfg)
    except (ValidationError, ValueError, TypeError):
        return []
    return [(s.run_id, s.object_name, s.condition.value, s.role) for s in expand_runs(campaign, campaign_id)]


def _setup_column(store: MemoryStore) -> str:
    """``r.setup`` where the memory has that column (schema v3), else NULL."""
    cols = store.query("SELECT column_name FROM information_schema.columns WHERE table_name = 'runs'", 100)[1]
    return "r.setup" if any(c[0] == "setup" for c in cols) else "NULL"


def _setup(v: Any) -> dict[str, Any] | None:
    if v is None:
        return None
    return v if isinstance(v, dict) else json.loads(v)


def _source_label(r: RunInfo) -> str:
    """The Table II label of a run's bounds: the source object, or for a bounding box the objects
    it spans (``box(a, b)``)."""
    assert r.similar_object is not None  # noqa: S101 - callers filter
    if r.condition == "box":
        objs = [str(x["object"]) for x in (r.setup or {}).get("similar", [])] or [r.similar_object]
        return f"box({', '.join(objs)})"
    return r.similar_object


def _bounds_used(store: MemoryStore, runs: list[RunInfo]) -> list[BoundsUsed]:
    """Table II rows: the runs' bounds grouped by source label and ``reduced_bounds`` row (from
    ``runs.setup.bounds_id`` where recorded, else the latest row of the source with equal bounds)."""
    groups: list[tuple[str, int | None, Bounds, list[RunInfo]]] = []
    for r in runs:
        if r.bounds is None or r.similar_object is None:
            continue
        label = _source_label(r)
        bid = (r.setup or {}).get("bounds_id")
        for src, gid, b, members in groups:
            if src == label and gid == bid and _same_bounds(b, r.bounds):
                members.append(r)
                break
        else:
            groups.append((label, bid, r.bounds, [r]))
    out = []
    for src, bid, b, members in sorted(groups, key=lambda g: (g[0], g[1] or 0)):
        match = None
        setup = members[0].setup or {}
        if members[0].condition == "box":  # a bounding box is not a reduced_bounds row
            match = {"bounds_id": None, "method": "bbox", "n_total": setup.get("bounds_n_total"),
                     "n_best": setup.get("bounds_n_best")}
        where = f"bounds_id = {int(bid)}" if bid is not None else f"object_name = {sql_str(src)}"
        for row in [] if match else _rows(store, f"""SELECT bounds_id, method, bounds, n_total, n_best FROM reduced_bounds
                                    WHERE {where} ORDER BY created_at DESC, bounds_id DESC"""):
            rb = _bounds(row["bounds"])
            if rb is not None and _same_bounds(rb, b, tol=1e-6):
                match = row
                break
        out.append(BoundsUsed(
            source=src, bounds={n: b[n] for n in PARAM_NAMES if n in b},
            targets=tuple(sorted({m.object_name for m in members})), run_ids=tuple(m.run_id for m in members),
            bounds_id=match["bounds_id"] if match else None, method=match["method"] if match else None,
            n_total=match["n_total"] if match else None, n_best=match["n_best"] if match else None))
    return out
