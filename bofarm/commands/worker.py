"""``farm worker``: run a worker process that serves evaluation jobs to a coordinator."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add ``farm worker`` to the root app."""

    @app.command()
    def worker(
        connect: Annotated[
            list[str], typer.Option("--connect", "-c", help="Coordinator endpoint, e.g. tcp/HOST:7447 (repeatable).")
        ],
        slots: Annotated[int, typer.Option("--slots", "-n", min=1, max=1024, help="Evaluations run in parallel (one process each).")] = 1,
        evaluator: Annotated[
            str,
            typer.Option(
                "--evaluator",
                "-e",
                help="pybullet | command:CMD (params JSON on stdin, score JSON on stdout) | "
                "python:module:function | trivial[:SLEEP_S] (tests).",
            ),
        ] = "pybullet",
        worker_id: Annotated[str | None, typer.Option("--worker-id", help="Name of this worker (default HOST-PID).")] = None,
        cache_dir: Annotated[
            Path | None, typer.Option("--cache-dir", help="Asset cache (default ~/.cache/bofarm/assets).")
        ] = None,
        drain_s: Annotated[
            float, typer.Option("--drain-s", min=0, help="On SIGTERM, seconds running jobs may take before they are handed back.")
        ] = 10.0,
        lease_s: Annotated[
            float,
            typer.Option(
                "--lease-s",
                min=0.5,
                help="Zenoh lease: a silent worker host is dropped (its jobs re-dispatched) after about "
                "this long minus 0.5 s (4 s: detected in ~3.5 s; docs/operations.md).",
            ),
        ] = 4.0,
        connect_timeout_s: Annotated[
            float, typer.Option("--connect-timeout-s", help="Give up if the coordinator is unreachable this long (<0: never).")
        ] = 30.0,
        security: Annotated[
            Path | None,
            typer.Option(
                "--security",
                envvar="BOFARM_SECURITY",
                help="Security config (TLS, mutual TLS, user/password; YAML/JSON, docs/security.md) or $BOFARM_SECURITY.",
            ),
        ] = None,
    ) -> None:
        """Run a worker: evaluate the coordinator's jobs on SLOTS processes until SIGTERM.

        On SIGTERM/Ctrl-C new jobs are handed back, running ones may finish for --drain-s seconds
        and are then handed back; a second signal hands them back at once.
        """
        import sys
        import threading

        from shared.transport import TransportConfig
        from worker.node import WorkerConfig, WorkerNode, install_signal_handlers

        kw: dict[str, object] = {}
        if security is not None:
            from shared.security import SecurityConfig

            kw["security"] = SecurityConfig.from_file(security)
        transport = TransportConfig.client(
            connect, lease_s=lease_s, connect_timeout_s=None if connect_timeout_s < 0 else connect_timeout_s, **kw
        )
        node = WorkerNode(
            WorkerConfig(
                transport=transport,
                slots=slots,
                evaluator=evaluator,
                worker_id=worker_id,
                cache_dir=cache_dir,
                drain_s=drain_s,
            )
        )
        install_signal_handlers(node)

        def announce() -> None:
            if node.ready.wait():
                print(
                    f"worker {node.worker_id}: {slots} slot(s), evaluator {evaluator}, connected to "
                    f"{', '.join(connect)}{' (' + kw['security'].describe() + ')' if 'security' in kw else ''} "
                    "(SIGTERM/Ctrl-C to stop)",
                    file=sys.stderr,
                    flush=True,
                )

        threading.Thread(target=announce, daemon=True).start()
        node.run()
