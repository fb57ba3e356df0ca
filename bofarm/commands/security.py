"""CLI commands of the security area: ``farm certs create|show`` and ``farm security check``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def _split(v: str | None) -> list[str]:
    return [x.strip() for x in (v or "").split(",") if x.strip()]


def register(app: typer.Typer) -> None:
    """Add this area's commands to the root app."""
    certs = typer.Typer(help="Create and inspect the farm's TLS certificates (openssl).", no_args_is_help=True)
    security = typer.Typer(help="Check a security configuration.", no_args_is_help=True)
    app.add_typer(certs, name="certs")
    app.add_typer(security, name="security")

    @certs.command("create")
    def certs_create(
        out: Annotated[Path, typer.Option("--out", help="directory for ca.pem/ca.key and one PEM pair per member")],
        coordinator_host: Annotated[
            str, typer.Option("--coordinator-host", help="host names/IPs workers use to reach the coordinator, comma separated")
        ],
        workers: Annotated[str, typer.Option("--workers", help="worker ids, comma separated (w1,w2)")] = "",
        operators: Annotated[str, typer.Option("--operators", help="operator names, comma separated (alice)")] = "",
        days: Annotated[int, typer.Option("--days", min=1, max=3650, help="validity of member certificates")] = 825,
        force: Annotated[bool, typer.Option("--force", help="re-issue member certificates that exist")] = False,
    ) -> None:
        """Create a CA (or reuse the one in OUT) and a certificate per coordinator, worker, operator.

        Run it again with new --workers to add members; existing certificates are kept unless --force.
        Copy ca.pem to every machine; ca.key stays on the machine that signs (ideally offline).
        """
        from rich.console import Console

        from shared.security import create_certificates

        bundle = create_certificates(
            out, coordinator_hosts=_split(coordinator_host), workers=_split(workers),
            operators=_split(operators), days=days, overwrite=force,
        )
        con = Console()
        con.print(f"CA: {bundle.ca_cert} (key {bundle.ca_key}: keep it off the farm machines)")
        for c in bundle.issued:
            state = "created" if c.created else "kept"
            con.print(f"{state:8} {c.identity:28} {c.cert}  {c.key}", highlight=False)

    @certs.command("show")
    def certs_show(
        cert: Annotated[Path, typer.Argument(help="a PEM certificate")],
        ca: Annotated[Path | None, typer.Option("--ca", help="verify it against this CA certificate")] = None,
    ) -> None:
        """Print a certificate's identity (CN), host names (SAN) and expiry."""
        from shared.security import inspect_certificate

        info = inspect_certificate(cert, ca)
        typer.echo(f"identity (CN): {info.subject_cn}")
        typer.echo(f"issuer:        {info.issuer_cn}")
        typer.echo(f"names (SAN):   {', '.join(info.sans) or '-'}")
        typer.echo(f"expires:       {info.not_after}")
        if info.verified_by_ca is not None:
            typer.echo(f"signed by CA:  {'yes' if info.verified_by_ca else 'NO'}")
            if not info.verified_by_ca:
                raise typer.Exit(1)

    @security.command("check")
    def security_check(
        config: Annotated[Path, typer.Argument(help="YAML/JSON security config (or a file with a `security:` section)")],
        mode: Annotated[str, typer.Option("--mode", help="router (coordinator) or client (worker/CLI)")] = "router",
        listen: Annotated[str, typer.Option("--listen", help="endpoints, comma separated")] = "",
        connect: Annotated[str, typer.Option("--connect", help="endpoints, comma separated")] = "",
        show: Annotated[bool, typer.Option("--show", help="print the Zenoh entries (passwords masked)")] = False,
    ) -> None:
        """Validate a security config for one process and the Zenoh settings it produces."""
        from shared.security import SecurityConfig, dump_json5

        sec = SecurityConfig.from_file(config)
        entries = sec.to_json5(mode, _split(listen), _split(connect))
        typer.echo(f"ok: {sec.describe()} ({len(entries)} Zenoh entries)")
        if show:
            masked = {k: ("***" if k.endswith("/password") else v) for k, v in entries.items()}
            typer.echo(dump_json5(masked))
