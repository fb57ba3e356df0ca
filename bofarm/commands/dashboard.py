"""CLI of the dashboard: ``farm dashboard [--db FILE] [--port N]``.

A thin shell over :mod:`coordinator.dashboard`; its imports happen inside the command.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer


class _Status:
    """The coordinator's ``StatusReply`` for the dashboard: one control session kept open (a
    lock: the server's threads share it), reopened after a failure at most every ``retry_s``."""

    def __init__(self, connect: str, security: Any, retry_s: float = 5.0) -> None:
        import threading

        self.connect, self.security, self.retry_s = connect, security, retry_s
        self._client: Any = None
        self._failed_at: float | None = None
        self._lock = threading.Lock()

    def __call__(self) -> Any:
        import time

        from shared.protocol_control import ControlClient, StatusRequest

        with self._lock:
            if self._client is None:
                if self._failed_at is not None and time.monotonic() - self._failed_at < self.retry_s:
                    raise ConnectionError(f"no coordinator answered on {self.connect} (retried every {self.retry_s:g} s)")
                self._client = ControlClient(self.connect, timeout_s=3.0, connect_timeout_s=1.0, security=self.security)
            try:
                return self._client.request(StatusRequest())
            except Exception:
                self.close_client()
                self._failed_at = time.monotonic()
                raise

    def close_client(self) -> None:
        if self._client is not None:
            try:
                self._client.close()
            except Exception:  # noqa: BLE001,S110 - closing anyway
                pass
            self._client = None


def register(app: typer.Typer) -> None:
    """Add ``farm dashboard`` to the root app."""

    @app.command("dashboard")
    def dashboard(
        db: Annotated[Path, typer.Option("--db", envvar="BOFARM_DB", help="The memory file (its live copy is read while a coordinator holds it).")] = Path("farm.duckdb"),
        port: Annotated[int, typer.Option("--port", min=0, max=65535, help="Port on 127.0.0.1 (0: a free one).")] = 8050,
        host: Annotated[str, typer.Option("--host", help="Loopback address to bind: 127.0.0.1, ::1 or localhost.")] = "127.0.0.1",
        connect: Annotated[str, typer.Option("--connect", "-c", envvar="BOFARM_CONNECT", help="The coordinator, asked for the workers ('' : do not ask).")] = "tcp/127.0.0.1:7447",
        security: Annotated[Path | None, typer.Option("--security", envvar="BOFARM_SECURITY", help="Security config for --connect (docs/security.md).")] = None,
        refresh: Annotated[float, typer.Option("--refresh", min=1, max=3600, help="Seconds between the pages' refreshes.")] = 5.0,
        nice: Annotated[int, typer.Option("--nice", min=0, max=19, help="Run this much nicer than the shell (the coordinator keeps the CPU).")] = 10,
    ) -> None:
        """A read-only web dashboard of the farm: campaigns and their progress, runs, figures, workers.

        Runs in its own process and reads the memory's live copy (never the coordinator's connection), so it cannot slow the coordinator down; asks the coordinator only for the workers. Listens on loopback only: from another machine, tunnel (ssh -L 8050:127.0.0.1:8050 COORDINATOR).

        Example: farm dashboard --db farm.duckdb  (then open http://127.0.0.1:8050/)
        """
        from rich.console import Console

        from coordinator.dashboard import Dashboard, make_server
        from shared.errors import BofarmError

        import os

        err = Console(stderr=True, soft_wrap=True)
        if nice and hasattr(os, "nice"):  # its figures cost CPU: under contention the coordinator comes first
            os.nice(nice)
        sec = None
        if security is not None:
            from shared.security import SecurityConfig

            sec = SecurityConfig.from_file(security)
        status = _Status(connect, sec) if connect else None
        dash = Dashboard(db, workers=status, refresh_s=refresh)
        try:
            srv = make_server(dash, host, port)
        except (BofarmError, OSError) as e:
            dash.close()
            err.print(f"[bold red]error:[/] {e}", highlight=False)
            raise typer.Exit(2) from None
        h, p = srv.server_address[:2]
        url = f"http://{'[' + h + ']' if ':' in str(h) else h}:{p}/"
        err.print(f"dashboard of {db} on {url} (read-only; Ctrl-C stops)", highlight=False)
        import signal

        def _term(signum: int, frame: Any) -> None:
            raise KeyboardInterrupt  # SIGTERM stops it as Ctrl-C does: its temporary figures are removed

        signal.signal(signal.SIGTERM, _term)
        try:
            srv.serve_forever(poll_interval=0.5)
        except KeyboardInterrupt:
            pass
        finally:
            srv.server_close()
            if status is not None:
                status.close_client()
            dash.close()
