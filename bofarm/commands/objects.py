"""CLI commands of the objects area: ``farm objects list | show | similar``."""

from __future__ import annotations

import json
from typing import Annotated

import typer

objects_app = typer.Typer(help="The object catalogue: built-in pairs, dissimilar, foreign (pybullet_data) objects.",
                          no_args_is_help=True)


def _row(name: str) -> dict:
    from shared import catalogue as cat

    spec = cat.get(name)
    st = cat.stats(name)
    doc = spec.model_dump(mode="json")
    doc.update(
        extents_mm=list(st.extents_mm),
        n_vertices=st.n_vertices,
        n_faces=st.n_faces,
        watertight=st.watertight,
        volume_cm3=None if st.volume_m3 is None else round(st.volume_m3 * 1e6, 3),
        bodies=st.bodies,
        description=cat.description(name),
    )
    return doc


@objects_app.command("list")
def list_objects(
    role: Annotated[str | None, typer.Option(help="Only this role: target, known, dissimilar, foreign.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """List the catalogue: name, role, family, sibling, extents (mm), mass (kg), friction."""
    from rich.console import Console
    from rich.table import Table

    from shared import catalogue as cat

    rows = [_row(n) for n in cat.catalogue(include_foreign=True)]
    if role is not None:
        rows = [r for r in rows if r["role"] == role]
    note = cat.foreign_unavailable_reason()
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table(title="bofarm objects")
    for col in ("name", "role", "family", "sibling", "extents mm", "mass kg", "friction", "faces", "watertight"):
        table.add_column(col, justify="right" if col in {"mass kg", "friction", "faces"} else "left", no_wrap=True)
    for r in rows:
        ext = "×".join(f"{e:g}" for e in r["extents_mm"])
        table.add_row(r["name"], r["role"], r["family"] or "", r["sibling"] or "", ext, f"{r['mass_kg']:.3f}",
                      f"{r['friction']:.2f}", str(r["n_faces"]), "yes" if r["watertight"] else "no")
    console = Console()
    console = Console(width=max(console.width, 120))  # a table wider than a pipe's default 80 columns
    console.print(table)
    if note:
        console.print(f"[yellow]note:[/] {note}")


@objects_app.command("show")
def show(
    name: Annotated[str, typer.Argument(help="Object name (see `farm objects list`).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Show one object: its spec, mesh hash and geometry."""
    from rich.console import Console

    doc = _row(name)
    if as_json:
        typer.echo(json.dumps(doc, indent=2))
        return
    console = Console()
    for k, v in doc.items():
        console.print(f"[bold]{k:>12}[/]  {v}", highlight=False)


def register(app: typer.Typer) -> None:
    """Add this area's commands to the root app."""
    app.add_typer(objects_app, name="objects")
