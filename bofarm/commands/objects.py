"""CLI commands of the objects area: ``farm objects list | show | similar``."""

from __future__ import annotations

import json
from pathlib import Path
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


def _query_mesh(name: str, mem: object | None) -> bytes:
    """Mesh bytes of a catalogue/foreign object, else of an object in the memory."""
    from shared import catalogue as cat
    from shared.errors import UnknownObjectError

    try:
        return cat.mesh_bytes(name)
    except UnknownObjectError:
        if mem is None:
            raise
    rec = mem.get_object(name)  # type: ignore[attr-defined]  # UnknownObjectError when absent
    return mem.get_asset(rec.spec.mesh_sha256)  # type: ignore[attr-defined]


@objects_app.command("similar")
def similar(
    name: Annotated[str, typer.Argument(help="The query object (catalogue, foreign, or in the memory with --db).")],
    k: Annotated[int, typer.Option("-k", help="How many nearest objects to list.")] = 3,
    among: Annotated[str, typer.Option(help="Without --db: 'known' (known-role catalogue objects) or 'all' "
                                            "(every other catalogue and foreign object).")] = "known",
    db: Annotated[Path | None, typer.Option("--db", help="Compare with the objects in this memory file instead "
                                                         "(their stored features of the same model version).")] = None,
    descriptor: Annotated[str, typer.Option(help="auto, pointnet, pointnet+scale, geometric-fallback, "
                                                 "geometric-fallback+scale.")] = "auto",
    checkpoint: Annotated[str | None, typer.Option(help="PointNet checkpoint (else $BOFARM_POINTNET_CHECKPOINT, "
                                                       "else ../shared/models/pointnet_modelnet40.t7).")] = None,
    samplings: Annotated[int, typer.Option(help="Surface samplings averaged per feature.")] = 8,
    seed: Annotated[int, typer.Option(help="Sampling seed.")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """List the objects that look most like NAME, nearest first, with feature distances."""
    from rich.console import Console
    from rich.table import Table

    from coordinator.meta.similarity import SimilarityModel, memory_features
    from shared import catalogue as cat
    from shared.errors import ConfigError
    from shared.objects import ObjectRole

    if among not in ("known", "all"):
        raise ConfigError(f"--among must be 'known' or 'all', got {among!r}")
    model = SimilarityModel(descriptor=descriptor, checkpoint=checkpoint, n_samplings=samplings, seed=seed)
    families: dict[str, str | None] = {}
    sibling_of_query: str | None = None
    computed: list[str] = []
    if db is None:
        query_bytes = _query_mesh(name, None)  # UnknownObjectError before any feature work
        specs = cat.catalogue(include_foreign=True)
        sibling_of_query = specs[name].sibling
        families = {n: s.family for n, s in specs.items()}
        if among == "known":
            candidates = [n for n, s in specs.items() if s.role is ObjectRole.KNOWN and n != name]
        else:
            candidates = [n for n in specs if n != name]
        query = model.feature(query_bytes)
        known = {n: model.feature(cat.mesh_bytes(n)) for n in candidates}
    else:
        from memory import MemoryStore

        with MemoryStore.open(db, read_only=True) as mem:
            query_bytes = _query_mesh(name, mem)
            stored = memory_features(mem, model)
            known = {}
            for rec in mem.list_objects():
                if rec.name == name:
                    continue
                families[rec.name] = rec.spec.family
                if rec.name in stored:
                    known[rec.name] = stored[rec.name]
                elif mem.has_asset(rec.spec.mesh_sha256):  # no feature of this version stored yet
                    known[rec.name] = model.feature(mem.get_asset(rec.spec.mesh_sha256))
                    computed.append(rec.name)
        query = model.feature(query_bytes)
    result = model.nearest(query, known, k=k)
    info = model.describe()
    if as_json:
        typer.echo(json.dumps({"query": name, "among": "memory" if db else among, **info,
                               "computed_now": computed,
                               "nearest": [{"name": n, "distance": d, "sibling": sibling_of_query == n}
                                           for n, d in result]}, indent=2))
        return
    console = Console()
    label = info["descriptor"] + ("  [yellow](geometric fallback: no PointNet checkpoint)[/]" if info["fallback"] else "")
    console.print(f"objects most similar to [bold]{name}[/] by {label}", highlight=False)
    table = Table()
    table.add_column("rank", justify="right")
    table.add_column("name")
    table.add_column("distance", justify="right")
    table.add_column("family")
    for i, (n, d) in enumerate(result, start=1):
        table.add_row(str(i), n + (" (sibling)" if sibling_of_query == n else ""), f"{d:.4f}", families.get(n) or "")
    console.print(table)
    console.print(f"model version: {info['model_version']}", highlight=False, soft_wrap=True)
    if computed:
        console.print(f"[yellow]note:[/] no stored feature of this version for {', '.join(computed)}: computed now, not stored")


@objects_app.command("add")
def add(
    name: Annotated[str, typer.Argument(help="Name of the new object (letters, digits, _ . -).")],
    file: Annotated[Path, typer.Argument(help="Mesh file: OBJ, STL, PLY, OFF, GLB.")],
    db: Annotated[Path, typer.Option("--db", envvar="BOFARM_DB", help="The memory file (env BOFARM_DB).")] = Path("farm.duckdb"),
    scale: Annotated[float, typer.Option(help="Factor from file units to metres (0.001 for millimetres).")] = 1.0,
    mass: Annotated[float | None, typer.Option("--mass", help="Mass in kg (default: density × volume).")] = None,
    density: Annotated[float, typer.Option(help="Density in kg/m³ used when --mass is not given.")] = 1000.0,
    friction: Annotated[float, typer.Option(help="Lateral friction coefficient.")] = 0.5,
    allow_open: Annotated[bool, typer.Option("--allow-open", help="Accept a mesh that stays open after repair "
                                                                  "(needs --mass).")] = False,
    replace: Annotated[bool, typer.Option("--replace", help="Overwrite an object of that name in the memory.")] = False,
    descriptor: Annotated[str, typer.Option(help="Similarity descriptor of the stored feature (auto: the default).")] = "auto",
    checkpoint: Annotated[str | None, typer.Option(help="PointNet checkpoint.")] = None,
    samplings: Annotated[int, typer.Option(help="Surface samplings averaged per feature.")] = 8,
    seed: Annotated[int, typer.Option(help="Sampling seed.")] = 0,
) -> None:
    """Validate a mesh file and add it to the memory: object, mesh asset and similarity feature."""
    from coordinator.meta.similarity import SimilarityModel, store_object
    from memory import MemoryStore
    from shared import catalogue as cat
    from shared.errors import ConfigError, UnknownObjectError
    from shared.meshes import load_user_mesh, mesh_stats, parse_mesh_bytes

    try:
        cat.get(name)
        raise ConfigError(f"{name!r} is a built-in catalogue object; choose another name for your mesh")
    except UnknownObjectError:
        pass
    spec, data = load_user_mesh(file, name=name, scale=scale, mass_kg=mass, density_kg_m3=density,
                                friction=friction, allow_open=allow_open)
    from shared.cell import check_fits_cell

    check_fits_cell(spec.name, [e / 1000.0 for e in mesh_stats(parse_mesh_bytes(data)).extents_mm])
    model = SimilarityModel(descriptor=descriptor, checkpoint=checkpoint, n_samplings=samplings, seed=seed)
    with MemoryStore.open(db) as mem:
        feat = store_object(mem, spec, data, model, replace=replace)
    st = mesh_stats(parse_mesh_bytes(data))
    typer.echo(
        f"added {spec.name}: {'×'.join(f'{e:g}' for e in st.extents_mm)} mm, {spec.mass_kg:g} kg, "
        f"friction {spec.friction:g}, mesh {spec.mesh_sha256[:12]}, feature {feat.descriptor} "
        f"({len(feat.feature)}-d, {feat.model_version}) -> {db}"
    )


@objects_app.command("sync")
def sync(
    db: Annotated[Path, typer.Option("--db", envvar="BOFARM_DB", help="The memory file (env BOFARM_DB).")] = Path("farm.duckdb"),
    include_foreign: Annotated[bool, typer.Option("--foreign", help="Also the pybullet_data objects.")] = False,
    descriptor: Annotated[str, typer.Option(help="Similarity descriptor of the stored features (auto: the default).")] = "auto",
    checkpoint: Annotated[str | None, typer.Option(help="PointNet checkpoint.")] = None,
    samplings: Annotated[int, typer.Option(help="Surface samplings averaged per feature.")] = 8,
    seed: Annotated[int, typer.Option(help="Sampling seed.")] = 0,
) -> None:
    """Store the built-in catalogue objects (meshes, specs, features) in the memory; idempotent."""
    from coordinator.meta.similarity import SimilarityModel, store_object
    from memory import MemoryStore
    from shared import catalogue as cat

    model = SimilarityModel(descriptor=descriptor, checkpoint=checkpoint, n_samplings=samplings, seed=seed)
    with MemoryStore.open(db) as mem:
        for name, spec in cat.catalogue(include_foreign=include_foreign).items():
            store_object(mem, spec, cat.mesh_bytes(name), model, replace=True)
            typer.echo(f"stored {name}")
    typer.echo(f"features: {model.model_version}")


def register(app: typer.Typer) -> None:
    """Add this area's commands to the root app."""
    app.add_typer(objects_app, name="objects")
