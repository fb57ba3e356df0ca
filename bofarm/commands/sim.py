"""CLI commands of the sim area: ``farm sim eval`` and ``farm sim show``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

sim_app = typer.Typer(help="Run the PyBullet bin-picking simulator by hand.", no_args_is_help=True)


def _parse_params(items: list[str] | None) -> dict[str, float]:
    """``["p3=40", ...]`` over the documented default point (the centre of the default box)."""
    from shared.errors import SearchSpaceError
    from worker.sim import DEFAULT_POINT

    params = dict(DEFAULT_POINT)
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep:
            raise SearchSpaceError(f"--param {item!r} is not NAME=VALUE (e.g. --param p3=40)")
        try:
            params[name.strip()] = float(value)
        except ValueError as e:
            raise SearchSpaceError(f"--param {item!r}: {value!r} is not a number") from e
    from shared.space import DEFAULT_SPACE

    return DEFAULT_SPACE.validate_point(params)


def _object(name: str):  # -> (ObjectSpec, Path)
    from shared import catalogue
    from worker.sim.assets import cache_dir

    spec = catalogue.get(name)  # UnknownObjectError lists the known names
    return spec, catalogue.write_mesh(name, cache_dir() / "meshes")


def _settings(attempts: int, instances: int, time_limit: float):
    from shared.evaluation import SimSettings

    return SimSettings(attempts=attempts, n_instances=instances, time_limit_s=time_limit)


ParamOpt = Annotated[
    list[str] | None,
    typer.Option("--param", "-p", help="NAME=VALUE, repeatable; unspecified parameters take the default point "
                 "(centre of the default box)."),
]


@sim_app.command("eval")
def eval_cmd(
    obj: Annotated[str, typer.Argument(help="Catalogue object name (see `farm objects list`).")],
    param: ParamOpt = None,
    seed: Annotated[int, typer.Option(help="Evaluation seed (heap, noise, shakes).")] = 0,
    attempts: Annotated[int, typer.Option(help="Grasp attempts.")] = 15,
    instances: Annotated[int, typer.Option(help="Objects in the heap.")] = 10,
    time_limit: Annotated[float, typer.Option(help="Wall-clock limit (s).")] = 120.0,
    json_out: Annotated[bool, typer.Option("--json", help="Print the EvalOutcome as JSON.")] = False,
) -> None:
    """Evaluate one parameter point on a heap of OBJECT: score and every attempt."""
    from shared.evaluation import EvalRequest
    from worker.sim import evaluate

    params = _parse_params(param)
    spec, mesh = _object(obj)
    req = EvalRequest(object_name=obj, params=params, seed=seed, settings=_settings(attempts, instances, time_limit))
    out = evaluate(req, spec, mesh)
    if json_out:
        typer.echo(out.model_dump_json(indent=1))
        return
    from rich.console import Console
    from rich.table import Table

    con = Console()
    score = "—" if out.score is None else f"{out.score:.1f}"
    con.print(f"[bold]{obj}[/] seed {seed}: status {out.status.value}, score [bold]{score}[/] "
              f"({out.cpu_s:.2f} s CPU, settings {out.settings_fingerprint})")
    if out.failure_reason:
        con.print(f"[red]{out.failure_reason}[/]")
    table = Table()
    for col in ("#", "status", "reason", "sim s", "wall s"):
        table.add_column(col)
    for a in out.attempts:
        table.add_row(str(a.index), a.status.value, a.reason or "", f"{a.sim_time_s:.2f}", f"{a.wall_s:.3f}")
    con.print(table)
    con.print("params: " + " ".join(f"{k}={v:g}" for k, v in params.items()))


@sim_app.command("show")
def show_cmd(
    obj: Annotated[str, typer.Argument(help="Catalogue object name.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="PNG file to write.")] = Path("scene.png"),
    param: ParamOpt = None,
    seed: Annotated[int, typer.Option(help="Evaluation seed: the heap shown is that evaluation's first.")] = 0,
    instances: Annotated[int, typer.Option(help="Objects in the heap.")] = 10,
) -> None:
    """Render the settled heap of OBJECT with the grasp candidates the parameters give."""
    from worker.sim.scene import snapshot

    params = _parse_params(param)
    spec, mesh = _object(obj)
    scene = snapshot(spec, mesh, params, seed, _settings(1, instances, 120.0))
    draw_scene(scene, out, title=f"{obj}, seed {seed}")
    best = scene.detection.best
    typer.echo(f"wrote {out}: {len(scene.detection.candidates)} candidates, "
               f"{len(scene.detection.rejected)} rejected peaks"
               + (f"; best at ({best.x_mm:.0f}, {best.y_mm:.0f}) mm, top {best.top_mm:.0f} mm" if best else ""))


def draw_scene(scene, out: Path, title: str) -> None:
    """Two panels: the RGB picture, and the height map with finger footprints of every
    candidate (best in red, others orange), rejected peaks as crosses, the search circle."""
    import math

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    from worker.sim.pipeline import FINGER_THICKNESS_MM, FINGER_WIDTH_MM

    g = scene.geometry
    h, w = scene.height_mm.shape
    ext = (g.x0_mm, g.x0_mm + w * g.px_mm, g.y0_mm - h * g.px_mm, g.y0_mm)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 5.2))
    a1.imshow(scene.rgb)
    a1.set_title("camera (TinyRenderer)")
    a1.axis("off")
    im = a2.imshow(scene.height_mm, extent=ext, cmap="viridis", vmin=0)
    fig.colorbar(im, ax=a2, label="height above the bin floor (mm)", shrink=0.85)
    p = scene.params
    a2.add_patch(Circle(g.centre_mm, p.search_radius_mm, fill=False, ls="--", color="white", lw=1))
    for rank, c in reversed(list(enumerate(scene.detection.candidates))):
        col = "red" if rank == 0 else "orange"
        ux, uy = math.cos(c.yaw_rad), math.sin(c.yaw_rad)
        vx, vy = -uy, ux
        off = c.opening_mm / 2 + FINGER_THICKNESS_MM / 2
        for sgn in (1, -1):
            fx, fy = c.x_mm + sgn * ux * off, c.y_mm + sgn * uy * off
            t, wd = FINGER_THICKNESS_MM / 2, FINGER_WIDTH_MM / 2
            pts = [(fx + a * ux + b * vx, fy + a * uy + b * vy) for a, b in ((-t, -wd), (t, -wd), (t, wd), (-t, wd))]
            a2.add_patch(Polygon(pts, closed=True, fill=rank == 0, color=col, alpha=0.9 if rank == 0 else 0.7, lw=1.5))
        a2.plot([c.x_mm - ux * off, c.x_mm + ux * off], [c.y_mm - uy * off, c.y_mm + uy * off], color=col, lw=1)
        a2.annotate(str(rank + 1), (c.x_mm, c.y_mm), color="white", fontsize=9, ha="center", va="center",
                    weight="bold")
    for x, y, _ in scene.detection.rejected:
        a2.plot([x], [y], "x", color="white", ms=7, mew=2)
    a2.set_xlim(ext[0], ext[1])
    a2.set_ylim(ext[2], ext[3])
    a2.set_xlabel("x (mm)")
    a2.set_ylabel("y (mm)")
    best = scene.detection.best
    a2.set_title(f"height map + grasps (1 = chosen, red); x = rejected peak\n"
                 f"opening {p.opening_mm:.0f} mm, depth {p.depth_mm:.0f} mm, window {p.window_mm:.0f} mm, "
                 f"search r {p.search_radius_mm:.0f} mm" + ("" if best else " — NO CANDIDATE"), fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


def register(app: typer.Typer) -> None:
    """Add this area's commands to the root app."""
    app.add_typer(sim_app, name="sim")
