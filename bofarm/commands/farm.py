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
def _fmt(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def render_campaigns(campaigns: list[CampaignInfo]) -> RenderableType:
    from datetime import datetime

    from rich.progress_bar import ProgressBar
    from rich.table import Table

    t = Table(title="campaigns", expand=False)
    for col in ("id", "name", "state", "prio", "submitted", "runs done", "evaluations", "progress"):
        t.add_column(col)
    for c in campaigns:
        total = max(c.planned_evaluations, 1)
        t.add_row(
            c.campaign_id,
            c.name,
            c.state,
            str(c.priority),
            datetime.fromtimestamp(c.created_at).strftime("%H:%M:%S"),
            f"{c.n_done}/{c.n_runs}",
            f"{c.evaluations}/{c.planned_evaluations}",
            ProgressBar(total=total, completed=min(c.evaluations, total), width=24),
        )
    return t


def render_runs(c: CampaignInfo) -> RenderableType:
    """One row per run; the reasons of waiting/aborted runs are listed under the table."""
    from rich.console import Group
    from rich.progress_bar import ProgressBar
    from rich.table import Table
    from rich.text import Text

    t = Table(title=f"runs of {c.campaign_id}")
    for col in ("run", "object", "cond.", "state", "evals", "best", "final", "source", "progress"):
        t.add_column(col, no_wrap=True)
    notes = []
    for r in c.runs:
        short = r.run_id.rsplit("/", 1)[-1]
        state = r.phase if r.state in ("running", "asking", "ready") and r.phase else r.state
        if r.message and r.state in ("waiting", "aborted"):
            notes.append(f"{short}: {r.message}")
        t.add_row(
            short,
            r.object_name,
            r.condition,
            state,
            f"{r.iteration}/{r.total}" + (f" +{r.pending}" if r.pending else ""),
            _fmt(r.best),
            _fmt(r.final_mean),
            r.source or "-",
            ProgressBar(total=max(r.total, 1), completed=min(r.iteration, r.total), width=16),
        )
    if not notes:
        return t
    return Group(t, *(Text(n, style="dim") for n in sorted(set(notes))[:20]))


def render_workers(workers: list[WorkerInfo], queued: int) -> RenderableType:
    from rich.table import Table

    t = Table(title=f"workers ({queued} jobs queued)")
    for col in ("worker", "slots", "busy", "done", "failures", "last seen"):
        t.add_column(col)
    for w in workers:
        seen = "-" if w.last_seen_s is None else f"{w.last_seen_s:.0f} s ago"
        t.add_row(w.worker_id, str(w.slots), str(w.busy), str(w.done), str(w.failures), seen)
    return t


def render_status(reply: StatusReply) -> RenderableType:
    from rich.console import Group

    parts: list[Any] = [render_campaigns(reply.campaigns)]
    parts += [render_runs(c) for c in reply.campaigns if c.runs]
    parts.append(render_workers(reply.workers, reply.queued_jobs))
    from rich.text import Text

    if reply.memory_error:
        parts.append(Text(f"MEMORY NOT WRITABLE: {reply.memory_error}", style="bold red"))
    if reply.security == "insecure":
        parts.append(Text("INSECURE: this coordinator admits unauthenticated clients beyond loopback: any client can "
                          "submit, read the memory and forge results (docs/security.md)", style="bold red"))
    return Group(*parts)


def render_query(columns: list[str], rows: list[Any], fmt: str, truncated: bool) -> str | RenderableType:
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
    from rich.table import Table

    t = Table(caption=f"{len(rows)} rows" + (" (limited: use --limit for more)" if truncated else ""))
    for col in columns:
        t.add_column(col)
    for r in rows:
        t.add_row(*("NULL" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v)) for v in r))
    return t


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
        proposal_threads: Annotated[
            int, typer.Option("--proposal-threads", min=1, max=64, help="Threads computing BO proposals (GP + CMA-ES).")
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
                proposal_threads=proposal_threads, query_timeout_s=query_timeout, exposure=exposure),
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
        timeout: TimeoutOpt = 5.0,
        security: SecurityOpt = None,
    ) -> None:
        """Show campaigns, their runs (phase, iteration, best so far) and the workers.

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
                Console().print(render_status(reply))
                return
            try:
                with Live(render_status(reply), refresh_per_second=4) as live:
                    while True:
                        if json_out:
                            typer.echo(reply.model_dump_json())
                        if campaign_id and reply.campaigns and reply.campaigns[0].state in ("done", "cancelled"):
                            break
                        time.sleep(interval)
                        reply = client.request(req)
                        live.update(render_status(reply))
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
        Console().print(render_campaigns(reply.campaigns))

    @app.command()
    def query(
        sql: Annotated[str, typer.Argument(help="One read-only SQL statement (SELECT / WITH / FROM ...).")],
        db: Annotated[
            Path | None,
            typer.Option("--db", help="Memory file to open read-only when no coordinator runs (default farm.duckdb)."),
        ] = None,
        fmt: Annotated[str, typer.Option("--format", "-f", help="table | csv | json")] = "table",
        limit: Annotated[int, typer.Option("--limit", "-n", min=1, max=100_000, help="At most this many rows.")] = 1000,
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
        out = render_query(cols, [list(r) for r in rows], fmt, truncated)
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
                with Live(render_status(reply), console=console, refresh_per_second=4, transient=json_out) as live:
                    while not reply.campaigns or reply.campaigns[0].state not in ("done", "cancelled"):
                        time.sleep(0.5)
                        reply = client.request(req)
                        live.update(render_status(reply))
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
                console.print(render_query(res.columns, res.rows, "table", res.truncated))
                console.print(
                    f"done in {elapsed:.0f} s. Scores are success rates in % (mean of the final evaluations). "
                    "With so small a budget the difference between conditions is noisy: see docs/campaigns.md for "
                    "a full campaign.",
                    highlight=False,
                )
