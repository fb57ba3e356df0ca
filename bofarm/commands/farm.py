"""CLI commands of the farm area: ``farm coordinator | submit | status | cancel | list | query | demo | info``.

A thin shell over library calls: :class:`coordinator.service.CoordinatorService`, the control
client :class:`shared.protocol_control.ControlClient`, :class:`memory.MemoryStore`. Heavy
imports (zenoh, duckdb, torch) happen inside the command functions. Errors are
:class:`shared.errors.BofarmError` subclasses, printed as one line by ``bofarm.cli.main``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:  # pragma: no cover
    from rich.console import RenderableType

    from shared.protocol_control import CampaignInfo, StatusReply, WorkerInfo

ConnectOpt = Annotated[
    str,
    typer.Option(
        "--connect",
        "-c",
        envvar="BOFARM_CONNECT",
        help="The coordinator's Zenoh endpoint (or $BOFARM_CONNECT).",
    ),
]
SecurityOpt = Annotated[
    Path | None,
    typer.Option(
        "--security",
        envvar="BOFARM_SECURITY",
        help="Security config (TLS, user/password; YAML/JSON, docs/security.md) or $BOFARM_SECURITY.",
    ),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON for scripts instead of tables.")]
WideOpt = Annotated[bool, typer.Option("--wide", help="Full run ids and every column, whatever the terminal's width.")]
TimeoutOpt = Annotated[float, typer.Option("--timeout", min=0.1, help="Seconds to wait for the coordinator's reply.")]

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def _security(path: Path | None) -> Any:
    if path is None:
        return None
    from shared.security import SecurityConfig

    return SecurityConfig.from_file(path)


def _client(connect: str, timeout: float, security: Path | None) -> Any:
    from shared.protocol_control import ControlClient

    return ControlClient(connect, timeout_s=timeout, security=_security(security))


def _request(connect: str, msg: Any, timeout: float, security: Path | None = None) -> Any:
    with _client(connect, timeout, security) as client:
        return client.request(msg)


def _fail(message: str, code: int = 1) -> None:
    from rich.console import Console

    Console(stderr=True).print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code)


# --- rendering (pure functions of the replies) -------------------------------------------------
#: narrower than this, tables take their compact layout (no progress bars, fewer columns)
NARROW_BELOW = 100


def _fmt(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


class Fit:
    """A renderable that builds its table for the width it is given: ``build(narrow)`` with
    ``narrow`` True below :data:`NARROW_BELOW` columns (unless ``wide``). Every table built here
    folds a cell that does not fit onto the next line instead of cutting it with an ellipsis,
    and gives its key columns (ids, objects, workers) the width of their longest value."""

    def __init__(self, build: Any, wide: bool = False) -> None:
        self.build, self.wide = build, wide

    def __rich_console__(self, console: Any, options: Any) -> Any:
        yield self.build(not self.wide and options.max_width < NARROW_BELOW)


def _table(title: str | None, narrow: bool, **kw: Any) -> Any:
    from rich import box
    from rich.table import Table

    if narrow:
        return Table(title=title, box=box.SIMPLE_HEAD, pad_edge=False, **kw)
    return Table(title=title, **kw)


def _key(t: Any, name: str, values: list[str], **kw: Any) -> None:
    """A key column: never narrower than its longest value (folded only if the screen is)."""
    t.add_column(name, min_width=max([len(name), *map(len, values)]), overflow="fold", **kw)


def _col(t: Any, name: str, **kw: Any) -> None:
    t.add_column(name, overflow="fold", **kw)


def render_campaigns(campaigns: list[CampaignInfo], wide: bool = False) -> RenderableType:
    """The campaigns table. Narrow: id, name, state, runs, evaluations with their percentage
    (priority only when one is set); wide: also the submission time and a progress bar."""
    from datetime import datetime

    from rich.progress_bar import ProgressBar

    def build(narrow: bool) -> Any:
        t = _table("campaigns", narrow)
        _key(t, "id", [c.campaign_id for c in campaigns], no_wrap=True)
        _col(t, "name", ratio=None)
        _col(t, "state", no_wrap=True)
        with_prio = not narrow or any(c.priority for c in campaigns)
        if with_prio:
            _col(t, "prio", justify="right")
        if not narrow:
            _col(t, "submitted")
        _col(t, "runs" if narrow else "runs done", justify="right", no_wrap=True)
        _col(t, "evals" if narrow else "evaluations", justify="right", no_wrap=True)
        if not narrow:
            _col(t, "progress")
        for c in campaigns:
            total = max(c.planned_evaluations, 1)
            evals = f"{c.evaluations}/{c.planned_evaluations}"
            cells: list[Any] = [c.campaign_id, c.name, c.state]
            if with_prio:
                cells.append(str(c.priority))
            if not narrow:
                cells.append(datetime.fromtimestamp(c.created_at).strftime("%H:%M:%S"))
            cells.append(f"{c.n_done}/{c.n_runs}")
            if narrow:
                cells.append(f"{evals} {100 * min(c.evaluations, total) // total:>3d}%")
            else:
                cells += [evals, ProgressBar(total=total, completed=min(c.evaluations, total), width=24)]
            t.add_row(*cells)
        return t

    return Fit(build, wide)


def render_runs(c: CampaignInfo, wide: bool = False) -> RenderableType:
    """One row per run; the reasons of waiting/aborted runs are listed under the table. Narrow:
    the run's index, no progress bar (``evals`` says it); wide: the full run id and a bar."""
    from rich.console import Group
    from rich.progress_bar import ProgressBar
    from rich.text import Text

    def build(narrow: bool) -> Any:
        t = _table(f"runs of {c.campaign_id}", narrow)
        ids = [r.run_id.rsplit("/", 1)[-1] if narrow else r.run_id for r in c.runs]
        _key(t, "run", ids, no_wrap=True, justify="right" if narrow else "left")
        _key(t, "object", [r.object_name for r in c.runs], no_wrap=True)
        _key(t, "cond.", [r.condition for r in c.runs], no_wrap=True)
        _col(t, "state", no_wrap=True)
        _col(t, "evals", justify="right", no_wrap=True)
        _col(t, "best", justify="right", no_wrap=True)
        _col(t, "final", justify="right", no_wrap=True)
        _key(t, "source", [r.source or "-" for r in c.runs], no_wrap=True)
        if not narrow:
            _col(t, "progress")
        notes = []
        for r, shown in zip(c.runs, ids, strict=True):
            state = r.phase if r.state in ("running", "asking", "ready") and r.phase else r.state
            if r.message and r.state in ("waiting", "aborted"):
                notes.append(f"{r.run_id.rsplit('/', 1)[-1]}: {r.message}")
            cells: list[Any] = [
                shown, r.object_name, r.condition, state,
                f"{r.iteration}/{r.total}" + (f" +{r.pending}" if r.pending else ""),
                _fmt(r.best), _fmt(r.final_mean), r.source or "-",
            ]
            if not narrow:
                cells.append(ProgressBar(total=max(r.total, 1), completed=min(r.iteration, r.total), width=16))
            t.add_row(*cells)
        if not notes:
            return t
        return Group(t, *(Text(n, style="dim") for n in sorted(set(notes))[:20]))

    return Fit(build, wide)


def render_workers(workers: list[WorkerInfo], queued: int, wide: bool = False) -> RenderableType:
    def build(narrow: bool) -> Any:
        t = _table(f"workers ({queued} jobs queued)", narrow)
        _key(t, "worker", [w.worker_id for w in workers], no_wrap=True)
        for col in ("slots", "busy", "done", "failures"):
            _col(t, col, justify="right")
        _col(t, "last seen", justify="right", no_wrap=True)
        for w in workers:
            seen = "-" if w.last_seen_s is None else f"{w.last_seen_s:.0f} s ago"
            t.add_row(w.worker_id, str(w.slots), str(w.busy), str(w.done), str(w.failures), seen)
        return t

    return Fit(build, wide)


def render_status(reply: StatusReply, wide: bool = False) -> RenderableType:
    from rich.console import Group

    parts: list[Any] = [render_campaigns(reply.campaigns, wide)]
    parts += [render_runs(c, wide) for c in reply.campaigns if c.runs]
    parts.append(render_workers(reply.workers, reply.queued_jobs, wide))
    from rich.text import Text

    if reply.memory_error:
        parts.append(Text(f"MEMORY NOT WRITABLE: {reply.memory_error}", style="bold red"))
    if reply.security == "insecure":
        parts.append(Text("INSECURE: this coordinator admits unauthenticated clients beyond loopback: any client can "
                          "submit, read the memory and forge results (docs/security.md)", style="bold red"))
    return Group(*parts)


def render_query(columns: list[str], rows: list[Any], fmt: str, truncated: bool,
                 wide: bool = False) -> str | RenderableType:
    import csv
    import io
    import json

    if fmt == "json":
        return json.dumps([dict(zip(columns, r, strict=True)) for r in rows], default=str)
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(columns)
        w.writerows(rows)
        return buf.getvalue().rstrip("\n")
    cells = [["NULL" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v)) for v in r] for r in rows]
    numeric = [bool(rows) and all(isinstance(r[i], int | float) or r[i] is None for r in rows)
               for i in range(len(columns))]

    def build(narrow: bool) -> Any:
        t = _table(None, narrow, caption=f"{len(rows)} rows" + (" (limited: use --limit for more)" if truncated else ""))
        for i, col in enumerate(columns):
            if numeric[i]:  # numbers are short: never folded
                t.add_column(col, justify="right", no_wrap=True, min_width=len(col))
            else:  # text: as wide as its longest short value, else folded (never cut with an ellipsis)
                _key(t, col, [c[i] for c in cells if len(c[i]) <= 48])
        for c in cells:
            t.add_row(*c)
        return t

    return Fit(build, wide)


# --- the demo ----------------------------------------------------------------------------------
DEMO_CAMPAIGN = """\
# farm demo: optimise the known object first, then its similar sibling with and without
# meta-learning (reduced bounds of the known object). A SMALL budget and few grasp attempts,
# so that it runs in a few minutes on 2 cores: the paper uses 10+20+5 evaluations of 15 attempts.
name: demo
known: [{known}]
objects: [{target}]
known_runs: 2
runs: 1
conditions: [none, bounds]
sources_first: true
budget: {{n_init: {n_init}, n_infill: {n_infill}, n_final: {n_final}}}
attempts: {attempts}
sim: {{n_instances: {instances}, time_limit_s: 300}}
seed: {seed}
"""


def register(app: typer.Typer) -> None:
    """Add this area's commands to the root app."""

    @app.command()
    def info() -> None:
        """Show the installed version and which optional parts are available."""
        import importlib.util

        from rich.console import Console
        from rich.table import Table

        from shared import __version__

        table = Table(title=f"bofarm {__version__}")
        table.add_column("component")
        table.add_column("needs")
        table.add_column("available")
        for comp, mod in [
            ("transport", "zenoh"),
            ("simulator (worker)", "pybullet"),
            ("memory (coordinator)", "duckdb"),
            ("BO engine (coordinator)", "cmaes"),
            ("similarity (coordinator)", "torch"),
            ("reports (coordinator)", "matplotlib"),
        ]:
            ok = importlib.util.find_spec(mod) is not None
            table.add_row(comp, mod, "[green]yes[/]" if ok else "[red]no[/]")
        Console().print(table)

    @app.command()
    def coordinator(
        db: Annotated[Path, typer.Option("--db", help="The memory file (DuckDB); this process is its only writer.")] = Path(
            "farm.duckdb"
        ),
        listen: Annotated[
            list[str] | None,
            typer.Option("--listen", "-l", help="Endpoint to listen on as the Zenoh router (repeatable)."),
        ] = None,
        connect: Annotated[
            list[str] | None,
            typer.Option("--connect", help="Connect to an external Zenoh router instead of being one (repeatable)."),
        ] = None,
        max_attempts: Annotated[
            int, typer.Option("--max-attempts", min=1, help="Failed dispatches of a job before it is poisoned.")
        ] = 3,
        proposal_procs: Annotated[
            int | None,
            typer.Option(
                "--proposal-procs", min=0, max=256,
                help="Processes computing BO proposals (GP fit + CMA-ES) in parallel; default min(4, cores); "
                "0: on --proposal-threads threads of the coordinator process (one core at most).",
            ),
        ] = None,
        proposal_timeout: Annotated[
            float,
            typer.Option("--proposal-timeout", min=0.1, max=3600,
                         help="Seconds a proposal process may take for one ask before it is replaced and the ask recomputed."),
        ] = 120.0,
        proposal_threads: Annotated[
            int, typer.Option("--proposal-threads", min=1, max=64, help="Threads computing BO proposals when --proposal-procs is 0.")
        ] = 1,
        query_timeout: Annotated[
            float, typer.Option("--query-timeout", min=0.1, max=3600, help="Seconds a `farm query` may run before it is stopped.")
        ] = 30.0,
        live_copy_interval: Annotated[
            float,
            typer.Option("--live-copy-interval", min=0, max=3600,
                         help="Seconds between refreshes of the live copy DB.live.duckdb any DuckDB client can open "
                              "(0: none)."),
        ] = 2.0,
        insecure: Annotated[
            bool,
            typer.Option(
                "--insecure",
                help="Allow listening beyond loopback without client authentication (warns on every start).",
            ),
        ] = False,
        security: SecurityOpt = None,
    ) -> None:
        """Run the coordinator (Zenoh router, memory owner, BO runs, scheduling).

        It holds every queued campaign's BO runs and schedules their evaluations onto the
        workers' slots, until Ctrl-C / SIGTERM. Restarted on the same --db it resumes every
        unfinished campaign where it stopped. While it runs, DB.live.duckdb beside the memory is a
        read-only copy at most a few seconds behind that any DuckDB client, `farm report` and
        `farm memory backup` can read.

        Closed by default: it listens on tcp/127.0.0.1:7447 only; to listen on the network give
        --security with mTLS or user/password (docs/security.md), or --insecure (warned).

        Example: farm coordinator --db farm.duckdb --listen tls/0.0.0.0:7447 --security coordinator.yaml
        """
        import logging
        import signal

        from rich.console import Console

        from coordinator.dispatch import DispatchConfig
        from coordinator.service import CoordinatorConfig, CoordinatorService
        from coordinator.service.proposals import default_procs
        from shared.transport import Mode, TransportConfig

        from shared.security import check_exposure

        sec: dict[str, Any] = {}
        if security is not None:
            sec["security"] = _security(security)
        if connect:
            transport = TransportConfig(
                mode=Mode.CLIENT, connect=tuple(connect), listen=tuple(listen or ()), connect_timeout_s=None, **sec
            )
        else:
            transport = TransportConfig.router(listen or [DEFAULT_CONNECT], **sec)
        console = Console(stderr=True)
        warning = check_exposure(transport.listen, sec.get("security"), insecure)
        if warning:
            logging.getLogger("bofarm.coordinator").warning("%s", warning)
            console.print(f"[bold red]WARNING[/] {warning}", highlight=False, soft_wrap=True)
        from shared.security import authenticates_clients, is_loopback_endpoint

        if warning:
            exposure = "insecure"
        elif authenticates_clients(sec.get("security")):
            exposure = "authenticated"
        else:
            exposure = "loopback" if all(is_loopback_endpoint(e) for e in transport.listen) else "external router"
        svc = CoordinatorService(
            str(db),
            transport,
            dispatch_config=DispatchConfig(max_attempts=max_attempts),
            coordinator_config=CoordinatorConfig(
                proposal_threads=proposal_threads,
                proposal_procs=default_procs() if proposal_procs is None else proposal_procs,
                proposal_timeout_s=proposal_timeout,
                query_timeout_s=query_timeout, exposure=exposure),
            live_copy_s=live_copy_interval or None,
        )

        def _stop(signum: int, frame: Any) -> None:
            svc.stop()

        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)
        svc.start(background=False)
        where = ", ".join(transport.listen or transport.connect)
        assert svc.coordinator is not None  # noqa: S101
        console.print(
            f"coordinator on {where}, memory {db}: {len(svc.coordinator.campaigns)} unfinished campaign(s) resumed; Ctrl-C stops",
            highlight=False,
            soft_wrap=True,
        )
        try:
            svc.serve_forever()
        finally:
            svc.close()
            console.print("coordinator stopped", highlight=False)

    @app.command()
    def submit(
        file: Annotated[Path, typer.Argument(help="Campaign file (.yaml/.yml or .toml); see docs/campaigns.md.")],
        connect: ConnectOpt = DEFAULT_CONNECT,
        json_out: JsonOpt = False,
        timeout: TimeoutOpt = 10.0,
        check: Annotated[bool, typer.Option("--check", help="Only validate the file locally; submit nothing.")] = False,
        security: SecurityOpt = None,
    ) -> None:
        """Queue a campaign on the running coordinator and print its id.

        The file is checked locally first, then by the coordinator (which also knows the objects
        of its memory). Example: farm submit examples/elbow_transfer.yaml
        """
        from coordinator.campaign import check_bo, expand_runs, format_of, load_campaign
        from shared.protocol_control import SubmitRequest

        campaign = load_campaign(file)  # reads at most MAX_CAMPAIGN_BYTES
        if check:
            from shared import catalogue

            check_bo(campaign, str(file))
            # the objects a fresh coordinator knows (built-in catalogue, as coordinator.service.objects)
            load_campaign(file, known_objects=catalogue.names())
            n = len(expand_runs(campaign, "check"))
            typer.echo(
                f"{file}: valid campaign {campaign.name!r}: {n} runs of {campaign.budget.total} evaluations "
                "(objects checked against the built-in catalogue; the coordinator also knows its memory's objects)"
            )
            return
        from coordinator.campaign import read_campaign_text

        text = read_campaign_text(file)
        reply = _request(connect, SubmitRequest(text=text, format=format_of(file), filename=str(file)), timeout, security)
        if json_out:
            typer.echo(reply.model_dump_json())
            if not reply.ok:
                raise typer.Exit(1)
            return
        if not reply.ok:
            _fail(reply.error or "the coordinator refused the campaign")
        typer.echo(reply.campaign_id)

    @app.command()
    def status(
        campaign_id: Annotated[str | None, typer.Argument(help="One campaign (default: all).")] = None,
        watch: Annotated[bool, typer.Option("--watch", "-w", help="Refresh until Ctrl-C (or the campaign ends).")] = False,
        interval: Annotated[float, typer.Option("--interval", min=0.2, help="Seconds between refreshes.")] = 2.0,
        connect: ConnectOpt = DEFAULT_CONNECT,
        json_out: JsonOpt = False,
        wide: WideOpt = False,
        timeout: TimeoutOpt = 5.0,
        security: SecurityOpt = None,
    ) -> None:
        """Show campaigns, their runs (phase, iteration, best so far) and the workers.

        Fits an 80-column terminal (below 100 columns: no progress bars, run numbers instead of
        run ids); --wide shows everything, --json all of it for scripts.

        Example: farm status --watch
        """
        import time

        from rich.console import Console
        from rich.live import Live

        from shared.protocol_control import StatusRequest

        req = StatusRequest(campaign_id=campaign_id)
        with _client(connect, timeout, security) as client:
            reply = client.request(req)
            if not reply.ok:
                _fail(reply.error or "status failed")
            if json_out and not watch:
                typer.echo(reply.model_dump_json())
                return
            if not watch:
                Console().print(render_status(reply, wide))
                return
            try:
                with Live(render_status(reply, wide), refresh_per_second=4) as live:
                    while True:
                        if json_out:
                            typer.echo(reply.model_dump_json())
                        if campaign_id and reply.campaigns and reply.campaigns[0].state in ("done", "cancelled"):
                            break
                        time.sleep(interval)
                        reply = client.request(req)
                        live.update(render_status(reply, wide))
            except KeyboardInterrupt:
                pass

    @app.command()
    def cancel(
        campaign_id: Annotated[str, typer.Argument(help="The campaign to cancel (see `farm list`).")],
        connect: ConnectOpt = DEFAULT_CONNECT,
        json_out: JsonOpt = False,
        timeout: TimeoutOpt = 5.0,
        security: SecurityOpt = None,
    ) -> None:
        """Cancel a campaign: its unfinished runs stop, their queued jobs are withdrawn.

        Example: farm cancel elbow-transfer-3fa2c1
        """
        from shared.protocol_control import CancelRequest

        reply = _request(connect, CancelRequest(campaign_id=campaign_id), timeout, security)
        if json_out:
            typer.echo(reply.model_dump_json())
            if not reply.ok:
                raise typer.Exit(1)
            return
        if not reply.ok:
            _fail(reply.error or "cancel failed")
        typer.echo(f"cancelled {campaign_id}: {reply.cancelled_runs} run(s) stopped")

    @app.command("list")
    def list_(
        connect: ConnectOpt = DEFAULT_CONNECT,
        json_out: JsonOpt = False,
        wide: WideOpt = False,
        timeout: TimeoutOpt = 5.0,
        security: SecurityOpt = None,
    ) -> None:
        """List every campaign the coordinator's memory knows (by priority, then age).

        Example: farm list --json
        """
        from rich.console import Console

        from shared.protocol_control import ListRequest

        reply = _request(connect, ListRequest(), timeout, security)
        if not reply.ok:
            _fail(reply.error or "list failed")
        if json_out:
            typer.echo(reply.model_dump_json())
            return
        Console().print(render_campaigns(reply.campaigns, wide))

    @app.command()
    def query(
        sql: Annotated[str, typer.Argument(help="One read-only SQL statement (SELECT / WITH / FROM ...).")],
        db: Annotated[
            Path | None,
            typer.Option("--db", help="Memory file to open read-only when no coordinator runs (default farm.duckdb)."),
        ] = None,
        fmt: Annotated[str, typer.Option("--format", "-f", help="table | csv | json")] = "table",
        limit: Annotated[int, typer.Option("--limit", "-n", min=1, max=100_000, help="At most this many rows.")] = 1000,
        wide: WideOpt = False,
        connect: ConnectOpt = DEFAULT_CONNECT,
        timeout: TimeoutOpt = 30.0,
        security: SecurityOpt = None,
    ) -> None:
        """Read-only SQL over the memory.

        Through the running coordinator, or, when none answers, by opening the file read-only.
        Anything but one read-only statement is refused; at most --limit rows come back.

        Example: farm query "SELECT object_name, avg(final_mean) FROM run_results GROUP BY 1" --format csv
        """
        from rich.console import Console

        from shared.errors import ReadOnlyQueryError, TransportError
        from shared.protocol_control import QueryRequest

        if fmt not in ("table", "csv", "json"):
            _fail(f"--format must be table, csv or json, not {fmt!r}", 2)
        if len(sql) > 100_000:
            raise ReadOnlyQueryError(f"the query is {len(sql)} characters long; at most 100,000 are accepted")
        try:
            reply = _request(connect, QueryRequest(sql=sql, limit=limit), timeout, security)
            if not reply.ok:
                raise ReadOnlyQueryError(reply.error or "query failed")
            cols, rows, truncated = reply.columns, reply.rows, reply.truncated
        except TransportError as e:
            path = db or Path("farm.duckdb")
            if not path.exists():
                raise TransportError(f"{e}; and there is no memory file {path} to read directly (give --db)") from e
            from memory import MemoryStore

            with MemoryStore.open(path, read_only=True) as store:
                cols, rows, truncated = store.query(sql, limit)
        out = render_query(cols, [list(r) for r in rows], fmt, truncated, wide)
        if isinstance(out, str):
            typer.echo(out)
        else:
            Console().print(out)
        if truncated and fmt != "table":
            Console(stderr=True).print(f"(limited to {limit} rows: use --limit for more)", highlight=False)

    @app.command()
    def demo(
        db: Annotated[Path | None, typer.Option("--db", help="Memory file (default: a temporary one).")] = None,
        workers: Annotated[int, typer.Option("--workers", min=1, max=64, help="Local worker processes.")] = 2,
        evaluator: Annotated[
            str, typer.Option("--evaluator", help="Workers' evaluator: pybullet (default) or trivial (instant, fake scores).")
        ] = "pybullet",
        known: Annotated[str, typer.Option("--known", help="The known object, optimised first.")] = "elbow_small",
        target: Annotated[str, typer.Option("--target", help="Its similar sibling, the new object.")] = "elbow_large",
        n_init: Annotated[int, typer.Option("--n-init", min=2)] = 8,
        n_infill: Annotated[int, typer.Option("--n-infill", min=0)] = 8,
        n_final: Annotated[int, typer.Option("--n-final", min=1)] = 3,
        attempts: Annotated[int, typer.Option("--attempts", min=1, help="Grasp attempts per evaluation.")] = 6,
        instances: Annotated[int, typer.Option("--instances", min=1, help="Objects in the heap.")] = 6,
        seed: Annotated[int, typer.Option("--seed")] = 1,
        json_out: JsonOpt = False,
        wide: WideOpt = False,
    ) -> None:
        """Run a small meta-learning campaign on this machine, with live progress.

        A coordinator (in-process router) and local worker processes optimise a known object,
        then its similar sibling with and without the known object's reduced bounds, and print
        the results.

        Example: farm demo --workers 2
        """
        import json
        import time

        from rich.console import Console
        from rich.live import Live

        from coordinator.demo import LocalFarm
        from shared.protocol_control import ControlClient, QueryRequest, StatusRequest, SubmitRequest

        text = DEMO_CAMPAIGN.format(
            known=known,
            target=target,
            n_init=n_init,
            n_infill=n_infill,
            n_final=n_final,
            attempts=attempts,
            instances=instances,
            seed=seed,
        )
        console = Console(stderr=json_out)
        import importlib.util

        if importlib.util.find_spec("coordinator.meta.similarity") is None:
            text += f"source: {{{target}: {known}}}\n"
            console.print(
                "[yellow]note:[/] the similarity module is not installed: the similar object is pinned "
                f"({target} -> {known}) instead of found by shape.",
                highlight=False,
            )
        console.print(
            f"[bold]farm demo[/]: optimise [cyan]{known}[/] (2 runs), then its sibling [cyan]{target}[/] without "
            f"(none) and with meta-learning (bounds), on {workers} local worker(s), evaluator {evaluator}.\n"
            f"Small budget for a quick demo: {n_init}+{n_infill}+{n_final} evaluations per run of {attempts} grasp "
            f"attempts on a heap of {instances} (the paper: 10+20+5 of 15 attempts).",
            highlight=False,
        )
        t0 = time.monotonic()
        with LocalFarm(db=db, workers=workers, evaluator=evaluator) as farm:
            console.print(f"coordinator on {farm.endpoint}, memory {farm.db}", highlight=False)
            farm.wait_for_workers(timeout_s=120)
            with ControlClient(farm.endpoint, timeout_s=30) as client:
                sub = client.request(SubmitRequest(text=text, format="yaml", filename="demo.yaml"))
                if not sub.ok:
                    _fail(sub.error or "the demo campaign was refused")
                cid = sub.campaign_id
                req = StatusRequest(campaign_id=cid)
                reply = client.request(req)
                with Live(render_status(reply, wide), console=console, refresh_per_second=4, transient=json_out) as live:
                    while not reply.campaigns or reply.campaigns[0].state not in ("done", "cancelled"):
                        time.sleep(0.5)
                        reply = client.request(req)
                        live.update(render_status(reply, wide))
                console.print()
                res = client.request(
                    QueryRequest(
                        sql=(
                            "SELECT r.object_name AS object, r.condition, count(*) AS runs, "
                            "round(avg(r.final_mean), 1) AS final_mean, round(min(r.final_mean), 1) AS min, "
                            "round(max(r.final_mean), 1) AS max, any_value(u.similar_object) AS source "
                            f"FROM run_results r JOIN runs u USING (run_id) WHERE r.campaign_id = '{cid}' "
                            "GROUP BY 1, 2 ORDER BY 1 DESC, 2 DESC"
                        ),
                        limit=100,
                    )
                )
            # the summary is printed before the farm is torn down (workers stopped, sessions closed)
            if not res.ok:
                _fail(res.error or "could not read the results")
            elapsed = time.monotonic() - t0
            if json_out:
                typer.echo(json.dumps({"campaign_id": cid, "elapsed_s": elapsed, "columns": res.columns, "rows": res.rows}))
            else:
                console.print(render_query(res.columns, res.rows, "table", res.truncated, wide))
                console.print(
                    f"done in {elapsed:.0f} s. Scores are success rates in % (mean of the final evaluations). "
                    "With so small a budget the difference between conditions is noisy: see docs/campaigns.md for "
                    "a full campaign.",
                    highlight=False,
                )
