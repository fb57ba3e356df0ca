"""``farm dashboard``: a read-only web view of a running (or stopped) farm, in a process of its own.

It reads the memory's **live copy** (``memory.live.open_readable``: ``farm.live.duckdb`` while a
coordinator holds ``farm.duckdb``, the file itself otherwise), opened afresh for each page, so a
slow page can never stall the coordinator's recording: it runs in another process and reads
another file. It asks the coordinator for the workers (slots, busy, done, failures, last seen)
over the control protocol (``StatusRequest``, the farm's security config) when one answers.

Pages (HTML rendered on the server; each refreshes itself every ``refresh_s`` seconds):

- ``/`` — campaigns with their progress (runs done, evaluations, best so far), the workers, the
  age of the copy read;
- ``/campaign/ID`` — its runs (state, evaluations, best, final mean, the similar object chosen
  per target and its distance, whether the run's bounds were reduced), the reduced bounds of each
  run beside the default ones, and the paper's figures (per-iteration performance by condition,
  final boxplot, paired means: ``coordinator.report``), rebuilt when the copy changed (at most
  every ``figures_every_s``);
- ``/campaign/ID/report/FILE`` — the full ``farm report`` of the campaign (index, tables, figures);
- ``/run/RUN_ID`` — its iterations (phase, score, status, worker, p1..p9) and the chosen point;
- anything else, an unknown campaign or run: a 404 page saying what was not found.

Only ``GET``/``HEAD``; everything shown is escaped. :class:`Dashboard` renders pages (no sockets:
``Dashboard.page(path) -> (status, content_type, body)``); :func:`serve` puts it behind a stdlib
``ThreadingHTTPServer`` bound to loopback (``serve`` refuses another address).
"""

from __future__ import annotations

import contextlib
import html
import logging
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote, unquote

from shared.errors import BofarmError
from shared.space import DEFAULT_SPACE


def sql_str(s: str) -> str:
    """A SQL string literal of ``s`` (quotes doubled)."""
    return "'" + str(s).replace("'", "''") + "'"

log = logging.getLogger(__name__)

PARAMS = [p.name for p in DEFAULT_SPACE.parameters]
CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;max-width:80em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;padding:.2em .5em;text-align:right}
td.l,th.l{text-align:left}th{background:#f3f3f3}.bar{background:#ddd;width:10em;height:.8em;display:inline-block}
.bar>span{background:#3a7;height:100%;display:block}.dim{color:#777}.err{color:#b00}
img{max-width:100%;border:1px solid #eee;margin:.5em 0}nav a{margin-right:1em}
.figrow{display:flex;flex-wrap:wrap;gap:0 2em;align-items:flex-start}.figrow>div{flex:1 1 24em;max-width:40em}
"""


def _e(x: object) -> str:
    return html.escape("-" if x is None else str(x))


def _f(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def _table(header: list[str], rows: list[list[str]], left: int = 1) -> str:
    """An HTML table; the first ``left`` columns are left-aligned. Cells are HTML already."""
    th = "".join(f'<th class="{"l" if i < left else ""}">{_e(h)}</th>' for i, h in enumerate(header))
    body = "".join("<tr>" + "".join(f'<td class="{"l" if i < left else ""}">{c}</td>' for i, c in enumerate(r))
                   + "</tr>" for r in rows)
    return f"<table><tr>{th}</tr>{body}</table>"


def _bar(done: int, total: int) -> str:
    pct = 0 if total <= 0 else min(100, 100 * done // total)
    return f'<span class="bar" title="{pct}%"><span style="width:{pct}%"></span></span> {pct}%'


@dataclass(frozen=True)
class Page:
    status: int
    content_type: str
    body: bytes


class NotFound(BofarmError):
    """A page for something the memory does not hold."""


class Dashboard:
    """Renders the pages of the memory ``db`` (see the module docstring).

    ``workers``: a callable returning the coordinator's ``StatusReply`` (or raising when none
    answers); ``refresh_s``: the pages' self-refresh; ``figures_every_s``: a campaign's figures
    are rebuilt at most this often (they cost a second or two of CPU, in this process)."""

    def __init__(self, db: str | Path, *, workers: Callable[[], Any] | None = None, refresh_s: float = 5.0,
                 figures_every_s: float = 10.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.db = Path(db)
        self.workers = workers
        self.refresh_s = refresh_s
        self.figures_every_s = figures_every_s
        self._clock = clock
        self._dir = Path(tempfile.mkdtemp(prefix="bofarm-dashboard-"))
        self._lock = threading.Lock()
        self._reports: dict[str, tuple[float, Any]] = {}  # campaign -> (built at, Report)

    def close(self) -> None:
        shutil.rmtree(self._dir, ignore_errors=True)

    # ------------------------------------------------------------------ plumbing
    @contextlib.contextmanager
    def _memory(self) -> Iterator[tuple[Any, str | None]]:
        from memory.live import open_readable

        with open_readable(self.db) as (store, note):
            yield store, note

    @staticmethod
    def _q(store: Any, sql: str) -> list[dict[str, Any]]:
        """Rows of a read-only query (``MemoryStore.query``: checked, one SELECT) as dicts."""
        cols, rows, _ = store.query(sql, limit=100_000)
        return [dict(zip(cols, r, strict=True)) for r in rows]

    def _html(self, title: str, body: str, note: str | None) -> Page:
        src = f'<p class="dim">{_e(note)}</p>' if note else f'<p class="dim">memory {_e(self.db)}</p>'
        doc = (f'<!doctype html><html><head><meta charset="utf-8"><title>{_e(title)} · bofarm</title>'
               f'<meta http-equiv="refresh" content="{self.refresh_s:g}"><style>{CSS}</style></head><body>'
               f'<nav><a href="/">campaigns</a></nav><h1>{_e(title)}</h1>{src}{body}</body></html>')
        return Page(200, "text/html; charset=utf-8", doc.encode())

    def not_found(self, what: str) -> Page:
        doc = (f'<!doctype html><html><head><meta charset="utf-8"><title>not found · bofarm</title>'
               f'<style>{CSS}</style></head><body><nav><a href="/">campaigns</a></nav><h1>Not found</h1>'
               f'<p class="err">{_e(what)}</p></body></html>')
        return Page(404, "text/html; charset=utf-8", doc.encode())

    def page(self, path: str) -> Page:
        """The page at URL ``path`` (query string ignored). Never raises: an unknown campaign or
        run is a 404 page, a memory that cannot be read a 503 page saying why."""
        path = path.split("?", 1)[0]
        parts = [unquote(p) for p in path.strip("/").split("/")] if path.strip("/") else []
        try:
            if not parts:
                return self.home()
            if parts[0] == "campaign" and len(parts) == 2:
                return self.campaign(parts[1])
            if parts[0] == "campaign" and len(parts) == 4 and parts[2] == "report":
                return self.report_file(parts[1], parts[3])
            if parts[0] == "run" and len(parts) >= 2:
                return self.run("/".join(parts[1:]))
            return self.not_found(f"no page {path!r}: see the campaigns at /")
        except NotFound as e:
            return self.not_found(str(e))
        except BofarmError as e:
            # refreshes itself too: a memory not readable yet (a coordinator starting, before its
            # first live copy) must not leave a page that stops updating
            doc = (f'<!doctype html><html><head><meta charset="utf-8"><title>memory not readable · bofarm</title>'
                   f'<meta http-equiv="refresh" content="{self.refresh_s:g}"><style>{CSS}</style></head><body>'
                   f'<nav><a href="/">campaigns</a></nav><h1>Memory not readable</h1><p class="err">{_e(e)}</p>'
                   f'<p class="dim">tried again every {self.refresh_s:g} s</p></body></html>')
            return Page(503, "text/html; charset=utf-8", doc.encode())

    # ------------------------------------------------------------------ pages
    def home(self) -> Page:
        with self._memory() as (store, note):
            camps = self._q(store, """
                SELECT c.campaign_id, c.name, c.status, c.priority, c.created_at,
                       count(p.run_id) AS runs, count(p.run_id) FILTER (WHERE p.status = 'done') AS done,
                       coalesce(sum(p.n_evaluations), 0) AS evals, max(p.best_search_score) AS best
                FROM campaigns c LEFT JOIN run_progress p USING (campaign_id)
                GROUP BY ALL ORDER BY c.priority DESC, c.created_at""")
        planned = self._planned()
        rows = []
        for c in camps:
            cid = str(c["campaign_id"])
            total = planned.get(cid)
            evals = int(c["evals"])
            rows.append([f'<a href="/campaign/{quote(cid, safe="")}">{_e(cid)}</a>', _e(c["name"]), _e(c["status"]),
                         _e(c["priority"]), f'{c["done"]}/{c["runs"]}',
                         f"{evals}" + (f"/{total}" if total else ""),
                         _bar(evals, total) if total else "", _f(c["best"])])
        body = "<h2>Campaigns</h2>" + (_table(["id", "name", "state", "prio", "runs done", "evaluations", "progress",
                                               "best so far"], rows, left=3) if rows else "<p>no campaign yet</p>")
        body += self._workers_html()
        return self._html("bofarm farm", body, note)

    def _status(self) -> Any:
        if self.workers is None:
            return None
        try:
            return self.workers()
        except Exception as e:  # noqa: BLE001 - the coordinator is optional for the dashboard
            log.debug("no coordinator status: %s", e)
            return e

    def _planned(self) -> dict[str, int]:
        st = self._status()
        if st is None or isinstance(st, Exception) or not getattr(st, "ok", False):
            return {}
        return {c.campaign_id: c.planned_evaluations for c in st.campaigns}

    def _workers_html(self) -> str:
        st = self._status()
        if st is None:
            return "<h2>Workers</h2><p class='dim'>not asked (no coordinator given)</p>"
        if isinstance(st, Exception) or not st.ok:
            return f"<h2>Workers</h2><p class='dim'>no coordinator answered ({_e(st)})</p>"
        rows = [[_e(w.worker_id), _e(w.slots), _e(w.busy), _e(w.done), _e(w.failures),
                 "-" if w.last_seen_s is None else f"{w.last_seen_s:.0f} s ago"] for w in st.workers]
        return (f"<h2>Workers ({st.queued_jobs} jobs queued)</h2>"
                + (_table(["worker", "slots", "busy", "done", "failures", "last seen"], rows) if rows
                   else "<p>no worker connected</p>"))

    def _report(self, store: Any, cid: str) -> Any:
        """The campaign's ``farm report`` (figures, tables), rebuilt when older than figures_every_s."""
        from coordinator.report import build_report

        with self._lock:
            built = self._reports.get(cid)
            if built is not None and self._clock() - built[0] < self.figures_every_s:
                return built[1]
            out = self._dir / f"r{len(self._reports)}-{int(self._clock() * 1000)}"
            try:
                rep = build_report(store, cid, out)
            except BofarmError as e:
                rep = e
            if built is not None and not isinstance(built[1], Exception):
                shutil.rmtree(built[1].out_dir, ignore_errors=True)
            self._reports[cid] = (self._clock(), rep)
            return rep

    def campaign(self, cid: str) -> Page:
        with self._memory() as (store, note):
            c = self._q(store, f"SELECT campaign_id, name, status FROM campaigns WHERE campaign_id = {sql_str(cid)}")
            if not c:
                raise NotFound(f"no campaign {cid!r} in the memory {self.db}: see the campaigns at /")
            runs = self._q(store, """
                SELECT p.run_id, p.object_name, p.condition, p.status, p.n_evaluations, p.best_search_score,
                       r.similar_object, r.similar_distance, r.bounds, x.final_mean
                FROM run_progress p JOIN runs r USING (run_id) LEFT JOIN run_results x USING (run_id)
                WHERE p.campaign_id = """ + sql_str(cid) + " ORDER BY p.object_name, p.condition, p.run_id")
            rep = self._report(store, cid)
        rows, bounds = [], []
        for r in runs:
            b = _bounds(r["bounds"])
            reduced = b is not None and any(tuple(b.get(n, d)) != d for n, d in _default().items())
            rows.append([f'<a href="/run/{quote(str(r["run_id"]), safe="/")}">{_e(r["run_id"])}</a>',
                         _e(r["object_name"]), _e(r["condition"]), _e(r["status"]), _e(r["n_evaluations"]),
                         _f(r["best_search_score"]), _f(r["final_mean"]),
                         _e(r["similar_object"]) + (f' <span class="dim">({r["similar_distance"]:.3g})</span>'
                                                   if r["similar_distance"] is not None else ""),
                         "reduced" if reduced else "default"])
            if reduced and b is not None:
                bounds.append((str(r["run_id"]), b))
        body = f"<p>state: <b>{_e(c[0]['status'])}</b> · {len(runs)} runs · " \
               f'<a href="/campaign/{quote(cid, safe="")}/report/index.html">full report</a></p>'
        body += "<h2>Runs</h2>" + _table(["run", "object", "condition", "state", "evaluations", "best", "final mean",
                                          "similar object (distance)", "bounds"], rows, left=4)
        if bounds:
            body += "<h2>Reduced bounds beside the default ones</h2>" + _bounds_table(bounds)
        body += "<h2>Figures</h2>" + self._figures_html(cid, rep)
        return self._html(f"campaign {cid}", body, note)

    @staticmethod
    def _figures_html(cid: str, rep: Any) -> str:
        from coordinator.report import FIG5, FIG6, FIG7

        if isinstance(rep, Exception):
            return f"<p class='dim'>not yet: {_e(rep)}</p>"
        out = []
        for name, title in ((FIG5, "Per-iteration performance by condition (Fig. 5)"),
                            (FIG6, "Final performance per condition (Fig. 6)"),
                            (FIG7, "Paired mean final performance (Fig. 7)")):
            if name in rep.files:
                out.append(f'<div><h3>{_e(title)}</h3><img alt="{_e(title)}" '
                           f'src="/campaign/{quote(cid, safe="")}/report/{name}"></div>')
            else:
                out.append(f"<div><h3>{_e(title)}</h3><p class='dim'>not yet: "
                           f"{_e(rep.skipped.get(name, 'no data'))}</p></div>")
        # Fig. 5 (three panels) the page's width; Figs. 6 and 7 side by side where the window allows
        return out[0] + '<div class="figrow">' + "".join(out[1:]) + "</div>"

    def report_file(self, cid: str, name: str) -> Page:
        with self._memory() as (store, _note):
            if not self._q(store, f"SELECT 1 FROM campaigns WHERE campaign_id = {sql_str(cid)}"):
                raise NotFound(f"no campaign {cid!r} in the memory {self.db}")
            rep = self._report(store, cid)
        if isinstance(rep, Exception):
            raise NotFound(f"the report of {cid!r} is not available: {rep}")
        path = rep.files.get(name)
        if path is None:  # only the files the report wrote: no path from the URL reaches the disk
            raise NotFound(f"the report of {cid!r} has no file {name!r}")
        kinds = {".html": "text/html; charset=utf-8", ".png": "image/png", ".csv": "text/csv; charset=utf-8",
                 ".md": "text/markdown; charset=utf-8", ".json": "application/json"}
        return Page(200, kinds.get(path.suffix, "application/octet-stream"), path.read_bytes())

    def run(self, run_id: str) -> Page:
        with self._memory() as (store, note):
            r = self._q(store, """SELECT r.*, x.final_mean, x.final_scores, """
                        + ", ".join(f"x.{p} AS best_{p}" for p in PARAMS)
                        + f" FROM runs r LEFT JOIN run_results x USING (run_id) WHERE r.run_id = {sql_str(run_id)}")
            if not r:
                raise NotFound(f"no run {run_id!r} in the memory {self.db}")
            evs = self._q(store, f"""SELECT iteration, attempt_id, phase, score, status, worker_id, failure_reason,
                                           {", ".join(PARAMS)}
                                    FROM episodic WHERE run_id = {sql_str(run_id)} ORDER BY iteration, attempt_id""")
        run = r[0]
        body = (f"<p>campaign <a href='/campaign/{quote(str(run['campaign_id']), safe='')}'>{_e(run['campaign_id'])}</a>"
                f" · object <b>{_e(run['object_name'])}</b> · condition <b>{_e(run['condition'])}</b> · "
                f"state <b>{_e(run['status'])}</b>"
                + (f" · {_e(run['status_reason'])}" if run.get("status_reason") else "")
                + (f" · similar object <b>{_e(run['similar_object'])}</b>" if run.get("similar_object") else "")
                + "</p>")
        if run["final_mean"] is not None:
            body += (f"<h2>Chosen point (final mean {_f(run['final_mean'])})</h2>"
                     + _table(PARAMS, [[f"{run['best_' + p]:.4g}" for p in PARAMS]], left=0))
        else:
            scored = [e for e in evs if e["score"] is not None and e["phase"] != "final"]
            if scored:
                best = max(scored, key=lambda e: e["score"])
                body += (f"<h2>Best point so far (iteration {best['iteration']}, score {_f(best['score'])})</h2>"
                         + _table(PARAMS, [[f"{best[p]:.4g}" for p in PARAMS]], left=0))
        b = _bounds(run["bounds"])
        if b is not None:
            body += "<h2>Bounds beside the default ones</h2>" + _bounds_table([(run_id, b)])
        rows = [[_e(e["iteration"]), _e(e["attempt_id"]), _e(e["phase"]), _f(e["score"]), _e(e["status"]),
                 _e(e["worker_id"]), *(f"{e[p]:.4g}" for p in PARAMS), _e(e["failure_reason"] or "")] for e in evs]
        body += f"<h2>Iterations ({len(evs)})</h2>" + _table(
            ["iteration", "attempt", "phase", "score", "status", "worker", *PARAMS, "failure"], rows, left=0)
        return self._html(f"run {run_id}", body, note)


def _default() -> dict[str, tuple[float, float]]:
    return {p.name: (float(p.lo), float(p.hi)) for p in DEFAULT_SPACE.parameters}


def _bounds(v: Any) -> dict[str, tuple[float, float]] | None:
    import json

    if v is None:
        return None
    d = json.loads(v) if isinstance(v, str) else v
    return {k: (float(x[0]), float(x[1])) for k, x in d.items()}


def _bounds_table(runs: list[tuple[str, dict[str, tuple[float, float]]]]) -> str:
    default = _default()
    header = ["parameter", "default", *(r for r, _ in runs)]
    rows = []
    for n, (lo, hi) in default.items():
        cells = [_e(n), f"[{lo:.4g}, {hi:.4g}]"]
        for _, b in runs:
            blo, bhi = b.get(n, (lo, hi))
            s = f"[{blo:.4g}, {bhi:.4g}]"
            cells.append(f"<b>{s}</b>" if (blo, bhi) != (lo, hi) else s)
        rows.append(cells)
    return _table(header, rows, left=1)


LOOPBACK_HOSTS = ("127.0.0.1", "::1", "localhost")


def make_server(dash: Dashboard, host: str = "127.0.0.1", port: int = 8050) -> Any:
    """A ``ThreadingHTTPServer`` serving ``dash`` on ``host:port`` (loopback only: anything else
    raises :class:`shared.errors.ConfigError`; reach it from another machine through an SSH tunnel).
    ``port`` 0 picks a free port (``server.server_address``)."""
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    from shared.errors import ConfigError

    if host not in LOOPBACK_HOSTS:
        raise ConfigError(f"the dashboard listens on loopback only ({', '.join(LOOPBACK_HOSTS)}), not {host!r}: "
                          f"from another machine use an SSH tunnel (ssh -L {port}:127.0.0.1:{port} COORDINATOR)")

    class Handler(BaseHTTPRequestHandler):
        server_version = "bofarm-dashboard"

        def _send(self, head_only: bool) -> None:
            page = dash.page(self.path)
            self.send_response(page.status)
            self.send_header("Content-Type", page.content_type)
            self.send_header("Content-Length", str(len(page.body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("Content-Security-Policy", "default-src 'self'; style-src 'unsafe-inline'")
            self.end_headers()
            if not head_only:
                self.wfile.write(page.body)

        def do_GET(self) -> None:  # noqa: N802 - http.server's name
            self._send(False)

        def do_HEAD(self) -> None:  # noqa: N802
            self._send(True)

        def _read_only(self) -> None:
            self.send_error(405, "the dashboard is read-only")

        do_POST = do_PUT = do_DELETE = do_PATCH = _read_only  # noqa: N815

        def log_message(self, fmt: str, *args: Any) -> None:
            log.debug("dashboard: " + fmt, *args)

    srv = ThreadingHTTPServer((host, port), Handler)
    srv.daemon_threads = True
    return srv
