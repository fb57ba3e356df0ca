"""``farm``: the command-line interface, a thin shell over library calls.

Each area registers its commands from its own module in :mod:`bofarm.commands`; those modules
import their heavy dependencies inside the command functions, so ``farm --help`` and
``farm worker`` never load torch or duckdb.
"""

from __future__ import annotations

from typing import Annotated

import typer

from bofarm.commands import REGISTRARS
from bofarm.logsetup import setup_logging
from shared import __version__
from shared.errors import BofarmError

app = typer.Typer(
    name="farm",
    help="bofarm: a Bayesian-optimisation farm that teaches a robot to bin-pick new objects.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"bofarm {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    verbose: Annotated[int, typer.Option("--verbose", "-v", count=True, help="More logging (-v info, -vv debug).")] = 0,
    log_json: Annotated[bool, typer.Option("--log-json", help="Log as one JSON object per line.")] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """Set up logging once for every command."""
    setup_logging(verbose, log_json)


for register in REGISTRARS:
    register(app)


def main() -> None:
    """Console entry point: project errors become a one-line message and exit code 2."""
    try:
        app()
    except BofarmError as e:
        from rich.console import Console

        Console(stderr=True).print(f"[bold red]error:[/] {e}", highlight=False)
        raise SystemExit(2) from None
