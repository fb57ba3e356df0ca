"""CLI of the report area: ``farm report CAMPAIGN --out DIR [--db FILE]``.

A thin shell over :func:`coordinator.report.build_report`; matplotlib, scipy and duckdb are
imported inside the command.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from shared.errors import BofarmError

DB_OPTION = typer.Option("--db", envvar="BOFARM_DB", help="The memory file (env BOFARM_DB); opened read-only.")


def register(app: typer.Typer) -> None:
    """Add ``farm report`` to the root app."""

    @app.command("report")
    def report(
        campaign: Annotated[str, typer.Argument(metavar="CAMPAIGN", help="Campaign id, or a name only one campaign has.")],
        out: Annotated[Path, typer.Option("--out", "-o", help="Directory to write the report into (created).")],
        db: Annotated[Path, DB_OPTION] = Path("farm.duckdb"),
        seed: Annotated[int, typer.Option(help="Seed of the points' jitter in the figures.")] = 0,
    ) -> None:
        """Write the paper's figures (Fig. 5-7), tables (Table II, III) and tests for CAMPAIGN.

        Reads the DuckDB memory only (read-only). While a coordinator runs on it, reads its live copy (DB.live.duckdb, a few seconds behind) instead: no need to stop anything.

        Writes DIR/index.html tying together fig5_iterations.png, fig6_final_boxplot.png, fig7_paired_means.png, results.md/csv (Table III), bounds.md/csv (Table II), tests.md/csv, iterations.csv, runs.csv and report.json.

        Runs without final evaluations are listed and left out of the final-performance parts.
        """
        from rich.console import Console

        from coordinator.report import build_report
        from memory.live import open_readable

        err = Console(stderr=True, soft_wrap=True)
        try:
            with open_readable(db) as (mem, note):
                if note:
                    err.print(f"note: {note}", highlight=False)
                rep = build_report(mem, campaign, out, seed=seed)
        except BofarmError as e:
            err.print(f"[bold red]error:[/] {e}", highlight=False)
            raise typer.Exit(2) from None
        for r in rep.incomplete:
            err.print(f"[yellow]warning:[/] run {r.run_id} ({r.object_name}, {r.condition}) is incomplete: "
                      f"{r.why_incomplete()}; left out of the final-performance results", highlight=False)
        for item, why in rep.skipped.items():
            err.print(f"[yellow]warning:[/] not produced: {item}: {why}", highlight=False)
        typer.echo(f"report of campaign {rep.data.campaign_id} ({rep.data.name}): {len(rep.files)} files in {out}")
        typer.echo(f"open {rep.index}")
