"""CLI commands of the memory area: ``farm export``, ``farm bounds`` and ``farm memory backup``.

Thin shells over :class:`memory.MemoryStore` and :mod:`coordinator.meta.bounds`; duckdb and
numpy are imported inside the command functions.
"""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from shared.errors import BofarmError

DB_OPTION = typer.Option("--db", envvar="BOFARM_DB", help="The memory file (env BOFARM_DB).")


class ExportFormat(str, Enum):
    parquet = "parquet"
    csv = "csv"


def _fail(e: BofarmError) -> typer.Exit:
    from rich.console import Console

    Console(stderr=True, soft_wrap=True).print(f"[bold red]error:[/] {e}", highlight=False)
    return typer.Exit(2)


def _parse_limits(items: list[str]) -> dict[str, tuple[float, float]]:
    from shared.errors import ConfigError

    out: dict[str, tuple[float, float]] = {}
    for item in items:
        try:
            name, rng = item.split("=", 1)
            lo, hi = rng.split(":", 1)
            out[name.strip()] = (float(lo), float(hi))
        except ValueError as e:
            raise ConfigError(f"--hard-limit {item!r}: write NAME=LO:HI, e.g. p1=-30:35") from e
    return out


def register(app: typer.Typer) -> None:
    """Add this area's commands to the root app."""
    mem_app = typer.Typer(name="memory", help="The memory file: online backups, exports.", no_args_is_help=True)
    app.add_typer(mem_app)

    @mem_app.command("backup")
    def backup(
        dest: Annotated[Path, typer.Argument(metavar="DEST", help="The backup file to write (a memory file).")],
        db: Annotated[Path, DB_OPTION] = Path("farm.duckdb"),
        force: Annotated[bool, typer.Option("--force", help="Overwrite DEST if it exists.")] = False,
        as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
    ) -> None:
        """Back the memory up to DEST without stopping anything.

        While a coordinator holds the file, its live copy (DB.live.duckdb, at most a few seconds behind) is copied; otherwise the file is read in one read-only transaction. DEST appears whole or not at all; start a coordinator on (a copy of) it to resume from that point.

        Example: farm memory backup backups/farm-$(date +%F).duckdb --db farm.duckdb
        """
        import json

        from memory.live import backup as do_backup

        try:
            info = do_backup(db, dest, overwrite=force)
        except BofarmError as e:
            raise _fail(e) from None
        if as_json:
            typer.echo(json.dumps({"dest": str(info.dest), "source": str(info.source), "age_s": round(info.age_s, 3),
                                   "campaigns": info.campaigns, "runs": info.runs, "evaluations": info.evaluations}))
            return
        via = f" (its live copy {info.source}, {info.age_s:.0f} s old)" if info.source != db else ""
        typer.echo(f"backed up {db}{via} to {dest}: {info.campaigns} campaign(s), {info.runs} run(s), "
                   f"{info.evaluations} evaluation(s)")

    @mem_app.command("export")
    @app.command("export")
    def export(
        relation: Annotated[str, typer.Argument(help="Table or view, e.g. final_scores, episodic.")],
        out: Annotated[Path, typer.Option("--out", "-o", help="Output file.")],
        fmt: Annotated[ExportFormat, typer.Option("--format", "-f", help="parquet or csv.")] = ExportFormat.parquet,
        db: Annotated[Path, DB_OPTION] = Path("farm.duckdb"),
        force: Annotated[bool, typer.Option("--force", help="Overwrite OUT if it exists.")] = False,
    ) -> None:
        """Export a table or view of the memory to Parquet or CSV (for pandas, R, ...).

        While a coordinator holds the file, exports from its live copy (DB.live.duckdb).
        """
        from rich.console import Console

        from memory.live import open_readable

        try:
            with open_readable(db) as (mem, note):
                if note:
                    Console(stderr=True, soft_wrap=True).print(f"note: {note}", highlight=False)
                n = mem.export(relation, out, fmt.value, overwrite=force)
        except BofarmError as e:
            raise _fail(e) from None
        typer.echo(f"wrote {n} rows of {relation} to {out} ({fmt.value})")

    @app.command("bounds")
    def bounds(
        object_name: Annotated[str, typer.Argument(metavar="OBJECT", help="The source object.")],
        db: Annotated[Path, DB_OPTION] = Path("farm.duckdb"),
        as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
        seed: Annotated[int, typer.Option(help="Seed of the DvdM Monte Carlo.")] = 0,
        nrepl: Annotated[int, typer.Option(help="Monte-Carlo replicates of the DvdM test.")] = 2000,
        keep: Annotated[float, typer.Option(help="Fraction of best iterations kept.")] = 0.35,
        alpha_dvdm: Annotated[float, typer.Option(help="Level of the DvdM uniformity test.")] = 0.15,
        alpha_wilcoxon: Annotated[float, typer.Option(help="Level of the Wilcoxon test.")] = 0.15,
        runs: Annotated[list[str] | None, typer.Option("--run", help="Use only these runs (repeatable).")] = None,
        condition: Annotated[str | None, typer.Option(help="Use only the runs of this condition.")] = None,
        hard_limit: Annotated[
            list[str] | None,
            typer.Option("--hard-limit", help="Bound extension: NAME=LO:HI hard limit (repeatable)."),
        ] = None,
        store: Annotated[bool, typer.Option("--store/--no-store", help="Save in procedural memory.")] = True,
        bbox_from: Annotated[
            list[str] | None,
            typer.Option("--bbox-from", help="Bounding box (Perrone 2019) over these objects' best "
                                             "points instead; OBJECT is then the target (repeatable)."),
        ] = None,
        per_run: Annotated[int, typer.Option(help="--bbox-from: best points taken per run.")] = 1,
        slack: Annotated[float, typer.Option(help="--bbox-from: outlier quantile (0 = min/max).")] = 0.0,
        margin: Annotated[float, typer.Option(help="--bbox-from: widen by this fraction of the width.")] = 0.0,
    ) -> None:
        """Reduce the bounds from OBJECT's search iterations (Petit et al. 2020, Algorithm 1).

        Prints the bounds the source runs used next to the reduced ones, changed bounds
        highlighted, with every p-value; stores them with provenance unless --no-store.
        """
        import json

        from coordinator.meta.bounds import BoundExtension, reduce_bounds_for_object
        from memory import MemoryStore

        if bbox_from:
            _bbox(object_name, bbox_from, db, as_json, store, per_run, slack, margin)
            return
        try:
            with MemoryStore.open(db, read_only=not store) as mem:
                ext = None
                if hard_limit:
                    its = mem.search_iterations(object_name, runs=runs)
                    from shared.space import DEFAULT_SPACE, SearchSpace

                    base = SearchSpace.from_bounds(its[0].bounds) if its else DEFAULT_SPACE
                    ext = BoundExtension(hard_limits=base.with_bounds(_parse_limits(hard_limit)))
                result = reduce_bounds_for_object(
                    mem, object_name, rng=seed, runs=runs, condition=condition, nrepl=nrepl, keep_fraction=keep,
                    alpha_dvdm=alpha_dvdm, alpha_wilcoxon=alpha_wilcoxon, extension=ext)
                bounds_id = mem.put_reduced_bounds(result.to_record()) if store else None
        except BofarmError as e:
            raise _fail(e) from None
        if as_json:
            typer.echo(json.dumps({
                "object": object_name, "bounds_id": bounds_id,
                "source_bounds": result.source_space.bounds(), "reduced_bounds": result.space.bounds(),
                "changed": result.changed, "provenance": result.provenance(),
            }, indent=2))
            return
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"Reduced bounds of {object_name}  (N = {result.n_total}, n = {result.n_best}, "
                            f"{len(result.source_runs)} runs, {result.method})")
        for col in ("param", "default", "reduced", "p DvdM", "p Wilcox", "median", "decision"):
            table.add_column(col, justify="left" if col in ("param", "decision") else "right",
                             no_wrap=True)
        for p in result.params:
            lo = f"[bold yellow]{p.new[0]:.4g}[/]" if p.new[0] != p.old[0] else f"{p.new[0]:.4g}"
            hi = f"[bold yellow]{p.new[1]:.4g}[/]" if p.new[1] != p.old[1] else f"{p.new[1]:.4g}"
            table.add_row(
                f"[bold]{p.name}*[/]" if p.changed else p.name, f"[{p.old[0]:.4g}, {p.old[1]:.4g}]",
                f"[{lo}, {hi}]", f"{p.p_dvdm:.3f}",
                "-" if p.p_wilcoxon is None else f"{p.p_wilcoxon:.2g}", f"{p.median:.2f}",
                p.decision + (" +extended lo" if p.extended[0] else "") + (" +extended hi" if p.extended[1] else ""))
        con = Console()
        if not con.is_terminal and con.width < 100:  # piped output: do not wrap the bounds
            con = Console(width=100)
        con.print(table)
        where = f"stored as bounds_id {bounds_id}" if store else "not stored (--no-store)"
        con.print(f"changed: {', '.join(result.changed) or 'none'}; {where}; {result.code_version}",
                  highlight=False)


def _bbox(target: str, sources: list[str], db: Path, as_json: bool, store: bool, per_run: int,
          slack: float, margin: float) -> None:
    """``farm bounds TARGET --bbox-from A --bbox-from B``: the Perrone et al. bounding box."""
    import json

    from coordinator.meta.bounds import bounding_box_for_objects
    from memory import MemoryStore
    from shared.space import DEFAULT_SPACE

    try:
        with MemoryStore.open(db, read_only=not store) as mem:
            box = bounding_box_for_objects(mem, sources, DEFAULT_SPACE, per_run=per_run,
                                           slack_quantile=slack, margin=margin)
            runs = sorted({r.run_id for name in sources for r in mem.list_runs(object_name=name)})
            bounds_id = mem.put_reduced_bounds(box.to_record(target, source_runs=runs)) if store else None
    except BofarmError as e:
        raise _fail(e) from None
    if as_json:
        typer.echo(json.dumps({"object": target, "bounds_id": bounds_id, "method": "bbox",
                               "sources": sources, "n_points": box.n_points,
                               "source_bounds": box.source_space.bounds(),
                               "reduced_bounds": box.space.bounds()}, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"Bounding box for {target} from {', '.join(sources)}  ({box.n_points} points)")
    for col in ("param", "default", "box"):
        table.add_column(col, justify="left" if col == "param" else "right", no_wrap=True)
    for p, q in zip(box.source_space.parameters, box.space.parameters):
        table.add_row(p.name, f"[{p.lo:.4g}, {p.hi:.4g}]", f"[bold yellow][{q.lo:.4g}, {q.hi:.4g}][/]")
    con = Console()
    if not con.is_terminal and con.width < 100:
        con = Console(width=100)
    con.print(table)
    con.print(f"{'stored as bounds_id ' + str(bounds_id) if store else 'not stored (--no-store)'}; "
              f"{box.code_version}", highlight=False)
