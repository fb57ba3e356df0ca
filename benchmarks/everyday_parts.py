"""Held-out everyday parts: simple industrial shapes the catalogue does not have.

The simulator's regime is measured on them beside the catalogue (``sim_landscape.py --heldout``)
exactly as a new user would bring them (``farm objects add``: a mesh in metres, a mass, a
friction). They are **held-out groups**: nothing in the simulator or its pipeline should be tuned
on them (docs/simulator_landscape.md says when each was first measured). The first group
(``everyday``) was looked at while simulator version 4 was developed (attempt reasons on six of
them), so it is no longer strictly held out; the second (``fresh``, added with version 5) was
never simulated before its landscape was measured.
Each mesh is built with trimesh, centred on its centre of mass (the simulator's body frame).

    python benchmarks/everyday_parts.py DIR      # write the meshes as DIR/NAME.obj and list them
"""

from __future__ import annotations

import hashlib
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from shared.objects import ObjectSpec


@dataclass(frozen=True)
class Part:
    name: str
    description: str
    density: float  # kg/m^3
    friction: float
    group: str = "everyday"  # the held-out group: "everyday" or "fresh"

    def mesh(self) -> trimesh.Trimesh:
        m = _SHAPES[self.name]()
        m.apply_translation(-m.center_mass)
        return m


def _prism(poly: np.ndarray, height: float) -> trimesh.Trimesh:
    """A polygon (counter-clockwise, m) extruded by ``height``, with the catalogue's extrusion."""
    from shared.catalogue import _extrude  # the same watertight extrusion as the catalogue's parts

    v, f = _extrude(poly, height)
    return trimesh.Trimesh(v, f, process=True)


def _l_profile(a: float, b: float, t: float, width: float) -> trimesh.Trimesh:
    """An L-shaped extrusion: legs ``a`` and ``b`` long, ``t`` thick, ``width`` deep (m)."""
    return _prism(np.array([[0, 0], [a, 0], [a, t], [t, t], [t, b], [0, b]], float), width)


def _revolve(profile_rz: list[tuple[float, float]]) -> trimesh.Trimesh:
    """A solid of revolution about z: the closed outline ``(r, z)`` (m) turned once around."""
    return trimesh.creation.revolve(np.array(profile_rz, float), sections=32)


def _t_profile(span: float, stem: float, t: float, width: float) -> trimesh.Trimesh:
    h = span / 2
    return _prism(np.array([[-h, 0], [h, 0], [h, t], [t / 2, t], [t / 2, stem], [-t / 2, stem], [-t / 2, t],
                            [-h, t]], float), width)


_SHAPES = {
    "block_small": lambda: trimesh.creation.box([0.030, 0.022, 0.018]),
    "dowel": lambda: trimesh.creation.cylinder(radius=0.008, height=0.070, sections=24),
    "puck": lambda: trimesh.creation.cylinder(radius=0.028, height=0.014, sections=32),
    "spool": lambda: trimesh.creation.cylinder(radius=0.019, height=0.045, sections=28),
    "hex_nut": lambda: trimesh.creation.annulus(r_min=0.007, r_max=0.017, height=0.014, sections=6),
    "washer": lambda: trimesh.creation.annulus(r_min=0.011, r_max=0.030, height=0.006, sections=32),
    "angle": lambda: _l_profile(0.045, 0.035, 0.005, 0.025),
    "tee": lambda: _t_profile(0.060, 0.040, 0.008, 0.020),
    # the fresh group
    "bolt": lambda: _revolve([(0, 0), (0.012, 0), (0.012, 0.008), (0.005, 0.008), (0.005, 0.058), (0, 0.058)]),
    "bushing": lambda: _revolve([(0.006, 0), (0.020, 0), (0.020, 0.005), (0.012, 0.005), (0.012, 0.035),
                                 (0.006, 0.035), (0.006, 0)]),
    "channel": lambda: _prism(np.array([[0, 0], [0.040, 0], [0.040, 0.025], [0.036, 0.025], [0.036, 0.004],
                                        [0.004, 0.004], [0.004, 0.025], [0, 0.025]], float), 0.050),
    "plate": lambda: trimesh.creation.box([0.070, 0.045, 0.008]),
    "hex_bar": lambda: trimesh.creation.cylinder(radius=0.0127, height=0.060, sections=6),
    "zee": lambda: _prism(np.array([[0, 0], [0.025, 0], [0.025, 0.031], [0.046, 0.031], [0.046, 0.035],
                                    [0.021, 0.035], [0.021, 0.004], [0, 0.004]], float), 0.030),
}

PARTS: tuple[Part, ...] = (
    Part("block_small", "aluminium block, 30 × 22 × 18 mm", 2700.0, 0.5),
    Part("dowel", "beech dowel, Ø 16 × 70 mm", 700.0, 0.6),
    Part("puck", "rubber puck, Ø 56 × 14 mm", 1150.0, 0.9),
    Part("spool", "plastic spool blank, Ø 38 × 45 mm", 1100.0, 0.5),
    Part("hex_nut", "large steel hex nut, 34 mm across corners, 14 mm thick, Ø 14 mm hole", 7850.0, 0.4),
    Part("washer", "aluminium washer, Ø 60 / 22 mm, 6 mm thick", 2700.0, 0.45),
    Part("angle", "aluminium angle, legs 45 and 35 mm, 5 mm thick, 25 mm wide", 2700.0, 0.45),
    Part("tee", "plastic T-profile, 60 × 40 mm, 8 mm thick, 20 mm wide", 1200.0, 0.55),
    Part("bolt", "steel bolt blank, round head Ø 24 × 8 mm, shank Ø 10 × 50 mm", 7850.0, 0.4, "fresh"),
    Part("bushing", "nylon flanged bushing, flange Ø 40 × 5 mm, body Ø 24 × 30 mm, bore Ø 12 mm", 1150.0, 0.5,
         "fresh"),
    Part("channel", "aluminium U-channel, 40 × 25 mm, 4 mm thick, 50 mm long", 2700.0, 0.45, "fresh"),
    Part("plate", "steel plate, 70 × 45 × 8 mm", 7850.0, 0.4, "fresh"),
    Part("hex_bar", "brass hex bar, 22 mm across flats, 60 mm long", 8500.0, 0.45, "fresh"),
    Part("zee", "steel Z-profile, flanges 25 mm, web 35 mm, 4 mm thick, 30 mm wide", 7850.0, 0.45, "fresh"),
)

_BY_NAME = {p.name: p for p in PARTS}


def names() -> list[str]:
    return [p.name for p in PARTS]


def is_part(name: str) -> bool:
    return name in _BY_NAME


def group(name: str) -> str:
    """The held-out group of part ``name``: ``everyday`` or ``fresh``."""
    return _BY_NAME[name].group


def write_mesh(name: str, directory: Path) -> Path:
    """Write part ``name``'s mesh (OBJ, metres) under ``directory``; its path."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.obj"
    data = _BY_NAME[name].mesh().export(file_type="obj").encode()
    if not path.exists() or path.read_bytes() != data:
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(data)
        tmp.replace(path)
    return path


def spec(name: str, directory: Path) -> ObjectSpec:
    """The part's :class:`ObjectSpec`, mass from its density and volume (its mesh under ``directory``)."""
    p = _BY_NAME[name]
    path = write_mesh(name, directory)
    mass = round(p.density * float(p.mesh().volume), 4)
    return ObjectSpec(name=name, mass_kg=mass, friction=p.friction,
                      mesh_sha256=hashlib.sha256(path.read_bytes()).hexdigest())


if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "everyday_parts")
    for n in names():
        s = spec(n, out)
        m = _BY_NAME[n].mesh()
        print(f"{n:12s} {1000 * m.extents.round(4)} mm  {1000 * s.mass_kg:.0f} g  mu {s.friction}  {write_mesh(n, out)}")
