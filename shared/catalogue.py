"""The built-in object catalogue: deterministic meshes generated with trimesh/numpy (no downloads).

Seven pairs in the spirit of the paper's (a *target* object to learn and a similar, already
*known* sibling), plus dissimilar objects, plus the meshes shipped with ``pybullet_data`` as
*foreign* objects. Sizes suit a parallel-jaw gripper whose fingers open 16–100 mm.

=================  ============  ==============================================================
family             target        known sibling
=================  ============  ==============================================================
elbow              elbow_large   elbow_small     hollow 90° pipe elbows, Ø 32 vs Ø 25 mm
pipe               pipe_long     pipe_short      hollow pipe sections, Ø 40×120 vs Ø 34×95 mm
bracket            bracket_wide  bracket_narrow  steel L-brackets, 60×45×40 vs 50×38×32 mm
hammer             hammer_large  hammer_small    wooden handle + steel head, 218 vs 184 mm
bottle             bottle_round  bottle_flat     plastic bottles, round Ø 64 vs flattened 58×41 mm
box                box_large     box_small       wooden blocks, 80×55×35 vs 68×46×30 mm
ring               ring_large    ring_small      aluminium tori, Ø 84 vs Ø 69 mm
=================  ============  ==============================================================

Dissimilar: ``ball``, ``cone``, ``wedge``, ``cross``.

Every generated mesh is an OBJ in metres, watertight and consistently wound, with its origin at
its centre of mass (so a simulator can use the mesh frame as the inertial frame). Hammers are
two touching closed bodies (handle, head) — still watertight per body. The bytes are
byte-identical on every call (see :func:`shared.meshes.to_obj_bytes`); generation takes a few
milliseconds per object and is memoised per process.

Mass = Σ density × volume of each part (rounded to 1 g), except the bottles (partly filled
thin-walled containers: an explicit mass).
"""

from __future__ import annotations

import functools
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from shared.errors import MeshError, UnknownObjectError
from shared.meshes import mesh_stats, parse_mesh_bytes, sha256_hex, to_obj_bytes, MeshStats
from shared.objects import ObjectRole, ObjectSpec

#: Bump when any recipe changes (it is written into every mesh header, so hashes change too).
CATALOGUE_VERSION = 1

# --- geometry builders (all return (vertices (n,3) float64, faces (m,3) int64), outward winding)


def _sweep_tube(path: np.ndarray, r_out: float, r_in: float, sections: int) -> tuple[np.ndarray, np.ndarray]:
    """A hollow tube of circular section swept along a planar (z = 0) open polyline.

    path: (M, 3) centreline points in the xy plane; r_out > r_in > 0 radii (m).
    Frames: tangent T (central differences), binormal B = +z, normal N = B × T.
    """
    m = len(path)
    t = np.gradient(path, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.tile([0.0, 0.0, 1.0], (m, 1))
    n = np.cross(b, t)
    theta = 2.0 * np.pi * np.arange(sections) / sections
    u = np.cos(theta)[None, :, None] * n[:, None, :] + np.sin(theta)[None, :, None] * b[:, None, :]  # (M,K,3)
    outer = (path[:, None, :] + r_out * u).reshape(-1, 3)
    inner = (path[:, None, :] + r_in * u).reshape(-1, 3)
    k = sections
    vertices = np.vstack([outer, inner])
    off = m * k  # index offset of the inner vertices
    faces = []
    for i in range(m - 1):
        for j in range(k):
            a, bb = i * k + j, i * k + (j + 1) % k
            c, d = (i + 1) * k + j, (i + 1) * k + (j + 1) % k
            faces += [(a, bb, c), (bb, d, c)]  # outer: normal +u
            faces += [(off + a, off + c, off + bb), (off + bb, off + c, off + d)]  # inner: normal -u
    for j in range(k):  # end caps (annuli)
        o0, o1 = j, (j + 1) % k
        faces += [(o0, off + o0, o1), (o1, off + o0, off + o1)]  # start: normal -T
        e0, e1 = (m - 1) * k + j, (m - 1) * k + (j + 1) % k
        faces += [(e0, e1, off + e0), (e1, off + e1, off + e0)]  # end: normal +T
    return vertices, np.asarray(faces, dtype=np.int64)


def _elbow_path(bend_radius: float, leg: float, arc_steps: int, leg_steps: int) -> np.ndarray:
    """Centreline of a 90° elbow: a leg along +x, a quarter circle, a leg along +y."""
    legs = np.linspace(0.0, leg, leg_steps + 1)
    p1 = np.stack([legs - leg, np.zeros_like(legs), np.zeros_like(legs)], axis=1)[:-1]
    a = np.linspace(0.0, np.pi / 2, arc_steps + 1)
    p2 = np.stack([bend_radius * np.sin(a), bend_radius * (1 - np.cos(a)), np.zeros_like(a)], axis=1)
    p3 = np.stack([np.full_like(legs, bend_radius), bend_radius + legs, np.zeros_like(legs)], axis=1)[1:]
    return np.vstack([p1, p2, p3])


def _ear_clip(poly: np.ndarray) -> list[tuple[int, int, int]]:
    """Triangulate a simple counter-clockwise polygon (K, 2) by ear clipping (K small)."""
    idx = list(range(len(poly)))
    tris: list[tuple[int, int, int]] = []

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    guard = 0
    while len(idx) > 3:
        guard += 1
        if guard > 10_000:
            raise MeshError("polygon triangulation failed (not a simple CCW polygon)")
        for pos in range(len(idx)):
            i0, i1, i2 = idx[pos - 1], idx[pos], idx[(pos + 1) % len(idx)]
            a, b, c = poly[i0], poly[i1], poly[i2]
            if cross(a, b, c) <= 1e-15:
                continue  # reflex or degenerate corner
            inside = False
            for q in idx:
                if q in (i0, i1, i2):
                    continue
                p = poly[q]
                if cross(a, b, p) >= 0 and cross(b, c, p) >= 0 and cross(c, a, p) >= 0:
                    inside = True
                    break
            if not inside:
                tris.append((i0, i1, i2))
                idx.pop(pos)
                break
    tris.append((idx[0], idx[1], idx[2]))
    return tris


def _extrude(poly: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Extrude a simple CCW polygon (K, 2) in the xy plane to z ∈ [-h/2, h/2]."""
    k = len(poly)
    bottom = np.column_stack([poly, np.full(k, -height / 2)])
    top = np.column_stack([poly, np.full(k, height / 2)])
    faces: list[tuple[int, int, int]] = []
    for i, j, l in _ear_clip(poly):
        faces.append((k + i, k + j, k + l))  # top, +z
        faces.append((l, j, i))  # bottom, -z
    for i in range(k):
        i1 = (i + 1) % k
        faces += [(i, i1, k + i1), (i, k + i1, k + i)]
    return np.vstack([bottom, top]), np.asarray(faces, dtype=np.int64)


def _tm(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _cyclic_xyz_to_yzx(v: np.ndarray) -> np.ndarray:
    """Rotate so old z becomes x (an even axis permutation: winding is preserved)."""
    return v[:, [2, 0, 1]]


@dataclass(frozen=True)
class _Part:
    vertices: np.ndarray
    faces: np.ndarray
    density: float  # kg/m³


@dataclass(frozen=True)
class _Recipe:
    name: str
    role: ObjectRole
    family: str | None
    sibling: str | None
    friction: float
    build: Callable[[], list[_Part]]
    mass_kg: float | None = None  # explicit mass (else Σ density × volume)
    description: str = ""


def _elbow(d_out: float, d_in: float, bend: float, leg: float, density: float) -> Callable[[], list[_Part]]:
    def build() -> list[_Part]:
        v, f = _sweep_tube(_elbow_path(bend, leg, arc_steps=16, leg_steps=3), d_out / 2, d_in / 2, sections=24)
        return [_Part(v, f, density)]

    return build


def _pipe(d_out: float, d_in: float, length: float, density: float) -> Callable[[], list[_Part]]:
    def build() -> list[_Part]:
        xs = np.linspace(-length / 2, length / 2, 5)
        path = np.column_stack([xs, np.zeros(5), np.zeros(5)])
        v, f = _sweep_tube(path, d_out / 2, d_in / 2, sections=32)
        return [_Part(v, f, density)]

    return build


def _bracket(leg_x: float, leg_y: float, thick: float, width: float, density: float) -> Callable[[], list[_Part]]:
    def build() -> list[_Part]:
        poly = np.array([[0, 0], [leg_x, 0], [leg_x, thick], [thick, thick], [thick, leg_y], [0, leg_y]], float)
        v, f = _extrude(poly, width)
        return [_Part(v, f, density)]

    return build


def _hammer(handle_d: float, handle_len: float, head: tuple[float, float, float]) -> Callable[[], list[_Part]]:
    """Handle along +x from 0 to handle_len; head box (thickness along x, length along y)."""

    def build() -> list[_Part]:
        cyl = trimesh.creation.cylinder(radius=handle_d / 2, height=handle_len, sections=24)
        hv, hf = _tm(cyl)
        hv = _cyclic_xyz_to_yzx(hv) + np.array([handle_len / 2, 0.0, 0.0])
        tx, ly, hz = head
        box = trimesh.creation.box(extents=(tx, ly, hz))
        bv, bf = _tm(box)
        bv = bv + np.array([handle_len + tx / 2, 0.0, 0.0])
        return [_Part(hv, hf, 700.0), _Part(bv, bf, 7850.0)]

    return build


def _bottle(radius: float, height: float, y_squash: float) -> Callable[[], list[_Part]]:
    """Revolved bottle profile (radius, z): body, shoulder, neck, cap; optionally flattened in y."""

    def build() -> list[_Part]:
        r, h = radius, height
        neck = 0.2 * r + 0.007
        shoulder = [(r * (0.5 + 0.5 * math.cos(a)) + neck * (0.5 - 0.5 * math.cos(a)), 0.62 * h + 0.2 * h * a / math.pi)
                    for a in np.linspace(0.0, math.pi, 7)[1:-1]]
        profile = [(0.0, 0.0), (r * 0.9, 0.0), (r, 0.01), (r, 0.62 * h), *shoulder,
                   (neck, 0.82 * h), (neck, 0.93 * h), (neck + 0.0015, 0.93 * h), (neck + 0.0015, h), (0.0, h)]
        mesh = trimesh.creation.revolve(np.asarray(profile, float), sections=32)
        v, f = _tm(mesh)
        v = v * np.array([1.0, y_squash, 1.0])
        return [_Part(v, f, 1.0)]  # mass is explicit

    return build


def _box(ex: float, ey: float, ez: float, density: float) -> Callable[[], list[_Part]]:
    def build() -> list[_Part]:
        v, f = _tm(trimesh.creation.box(extents=(ex, ey, ez)))
        return [_Part(v, f, density)]

    return build


def _ring(major: float, minor: float, density: float) -> Callable[[], list[_Part]]:
    def build() -> list[_Part]:
        v, f = _tm(trimesh.creation.torus(major_radius=major, minor_radius=minor, major_sections=48, minor_sections=16))
        return [_Part(v, f, density)]

    return build


def _ball(d: float, density: float) -> Callable[[], list[_Part]]:
    def build() -> list[_Part]:
        v, f = _tm(trimesh.creation.icosphere(subdivisions=3, radius=d / 2))
        return [_Part(v, f, density)]

    return build


def _cone(d: float, h: float, density: float) -> Callable[[], list[_Part]]:
    def build() -> list[_Part]:
        v, f = _tm(trimesh.creation.cone(radius=d / 2, height=h, sections=32))
        return [_Part(v, f, density)]

    return build


def _wedge(base: float, rise: float, width: float, density: float) -> Callable[[], list[_Part]]:
    def build() -> list[_Part]:
        v, f = _extrude(np.array([[0, 0], [base, 0], [0, rise]], float), width)
        return [_Part(v, f, density)]

    return build


def _cross(span: float, arm: float, thick: float, density: float) -> Callable[[], list[_Part]]:
    def build() -> list[_Part]:
        s, a = span / 2, arm / 2
        poly = np.array([[a, -s], [a, -a], [s, -a], [s, a], [a, a], [a, s], [-a, s], [-a, a], [-s, a],
                         [-s, -a], [-a, -a], [-a, -s]], float)
        v, f = _extrude(poly, thick)
        return [_Part(v, f, density)]

    return build


T, K, D = ObjectRole.TARGET, ObjectRole.KNOWN, ObjectRole.DISSIMILAR

_RECIPES: tuple[_Recipe, ...] = (
    _Recipe("elbow_large", T, "elbow", "elbow_small", 0.45, _elbow(0.032, 0.024, 0.040, 0.030, 1400.0),
            description="PVC 90° elbow, Ø 32/24 mm, bend radius 40 mm, 30 mm legs"),
    _Recipe("elbow_small", K, "elbow", "elbow_large", 0.45, _elbow(0.025, 0.019, 0.032, 0.024, 1400.0),
            description="PVC 90° elbow, Ø 25/19 mm, bend radius 32 mm, 24 mm legs"),
    _Recipe("pipe_long", T, "pipe", "pipe_short", 0.45, _pipe(0.040, 0.032, 0.120, 1400.0),
            description="PVC pipe section, Ø 40/32 mm, 120 mm long"),
    _Recipe("pipe_short", K, "pipe", "pipe_long", 0.45, _pipe(0.034, 0.027, 0.095, 1400.0),
            description="PVC pipe section, Ø 34/27 mm, 95 mm long"),
    _Recipe("bracket_wide", T, "bracket", "bracket_narrow", 0.40, _bracket(0.060, 0.045, 0.006, 0.040, 7850.0),
            description="steel L-bracket, legs 60 and 45 mm, 6 mm thick, 40 mm wide"),
    _Recipe("bracket_narrow", K, "bracket", "bracket_wide", 0.40, _bracket(0.050, 0.038, 0.005, 0.032, 7850.0),
            description="steel L-bracket, legs 50 and 38 mm, 5 mm thick, 32 mm wide"),
    _Recipe("hammer_large", T, "hammer", "hammer_small", 0.55, _hammer(0.026, 0.190, (0.028, 0.100, 0.028)),
            description="hammer, Ø 26 × 190 mm wooden handle, 28×100×28 mm steel head"),
    _Recipe("hammer_small", K, "hammer", "hammer_large", 0.55, _hammer(0.022, 0.160, (0.024, 0.084, 0.024)),
            description="hammer, Ø 22 × 160 mm wooden handle, 24×84×24 mm steel head"),
    _Recipe("bottle_round", T, "bottle", "bottle_flat", 0.50, _bottle(0.032, 0.190, 1.0), mass_kg=0.30,
            description="round plastic bottle, Ø 64 × 190 mm, partly filled"),
    _Recipe("bottle_flat", K, "bottle", "bottle_round", 0.50, _bottle(0.029, 0.175, 0.7), mass_kg=0.25,
            description="flattened (detergent-style) bottle, 58 × 41 × 175 mm, partly filled"),
    _Recipe("box_large", T, "box", "box_small", 0.60, _box(0.080, 0.055, 0.035, 600.0),
            description="wooden block, 80×55×35 mm"),
    _Recipe("box_small", K, "box", "box_large", 0.60, _box(0.068, 0.046, 0.030, 600.0),
            description="wooden block, 68×46×30 mm"),
    _Recipe("ring_large", T, "ring", "ring_small", 0.40, _ring(0.034, 0.008, 2700.0),
            description="aluminium torus, Ø 84 mm, 16 mm section"),
    _Recipe("ring_small", K, "ring", "ring_large", 0.40, _ring(0.028, 0.0065, 2700.0),
            description="aluminium torus, Ø 69 mm, 13 mm section"),
    _Recipe("ball", D, None, None, 0.90, _ball(0.050, 1100.0), description="rubber ball, Ø 50 mm"),
    _Recipe("cone", D, None, None, 0.50, _cone(0.060, 0.060, 1200.0), description="plastic cone, Ø 60 × 60 mm"),
    _Recipe("wedge", D, None, None, 0.60, _wedge(0.070, 0.035, 0.040, 600.0),
            description="wooden wedge, 70 × 35 mm right triangle, 40 mm wide"),
    _Recipe("cross", D, None, None, 0.50, _cross(0.080, 0.022, 0.015, 1200.0),
            description="plastic plus-shaped plate, 80 × 80 mm, 22 mm arms, 15 mm thick"),
)

_BY_NAME = {r.name: r for r in _RECIPES}

#: Fixed unrelated pairs (target, object of another family) for the landscape benchmark.
_DISSIMILAR_PAIRS: tuple[tuple[str, str], ...] = (
    ("elbow_large", "box_small"),
    ("pipe_long", "bracket_narrow"),
    ("bracket_wide", "bottle_flat"),
    ("hammer_large", "ball"),
    ("bottle_round", "cross"),
    ("box_large", "ring_small"),
    ("ring_large", "cone"),
)


@dataclass(frozen=True)
class _Built:
    data: bytes
    mass_kg: float
    stats: MeshStats = field(compare=False)


@functools.lru_cache(maxsize=None)
def _build(name: str) -> _Built:
    """Generate one catalogue mesh (memoised per process; pure function of the recipe)."""
    r = _BY_NAME[name]
    parts = r.build()
    verts, faces, offset = [], [], 0
    mass = 0.0
    for p in parts:
        part = trimesh.Trimesh(p.vertices, p.faces, process=False)
        mass += p.density * float(part.volume)
        verts.append(p.vertices)
        faces.append(p.faces + offset)
        offset += len(p.vertices)
    mesh = trimesh.Trimesh(np.vstack(verts), np.vstack(faces), process=False)
    # Origin at the centre of mass of the (possibly multi-density) object.
    weights = []
    centres = []
    for p in parts:
        part = trimesh.Trimesh(p.vertices, p.faces, process=False)
        weights.append(p.density * float(part.volume))
        centres.append(part.center_mass)
    com = np.average(np.asarray(centres), axis=0, weights=np.asarray(weights))
    v = np.asarray(mesh.vertices) - com
    data = to_obj_bytes(v, mesh.faces, header=f"bofarm catalogue v{CATALOGUE_VERSION}: {name} (metres)\n{r.description}")
    m_kg = r.mass_kg if r.mass_kg is not None else round(mass, 3)
    stats = mesh_stats(parse_mesh_bytes(data))
    return _Built(data=data, mass_kg=m_kg, stats=stats)


def _spec_of(r: _Recipe) -> ObjectSpec:
    b = _build(r.name)
    return ObjectSpec(
        name=r.name,
        role=r.role,
        family=r.family,
        sibling=r.sibling,
        mass_kg=b.mass_kg,
        friction=r.friction,
        mesh_sha256=sha256_hex(b.data),
        mesh_format="obj",
    )


# --- foreign objects (pybullet_data) -------------------------------------------------------

#: name -> URDF path relative to pybullet_data's directory. The *visual* mesh is used (the shape
#: a person sees), scaled to metres by the URDF's mesh scale; mass and lateral friction come from
#: the URDF. These meshes are not all watertight (the duck's visual mesh is open).
FOREIGN_URDFS: dict[str, str] = {
    "duck": "duck_vhacd.urdf",
    "teddy": "teddy_vhacd.urdf",
    "mug": "objects/mug.urdf",
    "random_000": "random_urdfs/000/000.urdf",
    "random_001": "random_urdfs/001/001.urdf",
    "random_002": "random_urdfs/002/002.urdf",
}


def pybullet_data_dir() -> Path | None:
    """Directory of the ``pybullet_data`` package (data only, not the pybullet module), or None."""
    try:
        import pybullet_data  # data files only; importing it does not load pybullet
    except ImportError:
        return None
    return Path(pybullet_data.getDataPath())


_NO_PYBULLET_DATA = (
    "pybullet_data is not installed, so the foreign objects ({names}) are unavailable; "
    "install the worker extra (pip install 'bofarm[worker]', which brings pybullet and its data)"
)


@functools.lru_cache(maxsize=None)
def _build_foreign(name: str, data_dir: str) -> tuple[_Built, float, float]:
    urdf = Path(data_dir) / FOREIGN_URDFS[name]
    try:
        root = ET.parse(urdf).getroot()
    except (OSError, ET.ParseError) as e:
        raise MeshError(f"cannot read {urdf}: {e}; reinstall pybullet") from e
    mesh_el = root.find(".//visual/geometry/mesh")
    if mesh_el is None:
        raise MeshError(f"{urdf} has no visual mesh")
    scale = np.ones(3)
    if mesh_el.get("scale"):
        scale = np.array([float(s) for s in mesh_el.get("scale", "1 1 1").split()])
    mass_el = root.find(".//inertial/mass")
    mass = float(mass_el.get("value", "0.1")) if mass_el is not None else 0.1
    fr_el = root.find(".//contact/lateral_friction")
    friction = float(fr_el.get("value", "0.5")) if fr_el is not None else 0.5
    mesh_path = urdf.parent / mesh_el.get("filename", "")
    try:
        raw = mesh_path.read_bytes()
    except OSError as e:
        raise MeshError(f"cannot read {mesh_path}: {e}; reinstall pybullet") from e
    mesh = parse_mesh_bytes(raw, mesh_path.suffix.lstrip(".").lower())
    mesh.merge_vertices()
    v = np.asarray(mesh.vertices) * scale
    v = v - (v.min(axis=0) + v.max(axis=0)) / 2
    data = to_obj_bytes(v, mesh.faces, header=f"bofarm foreign object {name} (metres)\nfrom pybullet_data/{FOREIGN_URDFS[name]}")
    return _Built(data=data, mass_kg=mass, stats=mesh_stats(parse_mesh_bytes(data))), mass, friction


def foreign_objects() -> dict[str, ObjectSpec]:
    """The pybullet_data meshes as FOREIGN objects ({} when pybullet_data is not installed:
    check :func:`foreign_unavailable_reason`)."""
    d = pybullet_data_dir()
    if d is None:
        return {}
    out = {}
    for name in FOREIGN_URDFS:
        built, mass, friction = _build_foreign(name, str(d))
        out[name] = ObjectSpec(
            name=name, role=ObjectRole.FOREIGN, mass_kg=mass, friction=friction,
            mesh_sha256=sha256_hex(built.data), mesh_format="obj",
        )
    return out


def foreign_unavailable_reason() -> str | None:
    """Why there are no foreign objects (None when pybullet_data is installed)."""
    if pybullet_data_dir() is None:
        return _NO_PYBULLET_DATA.format(names=", ".join(FOREIGN_URDFS))
    return None


# --- public API ------------------------------------------------------------------------------


def catalogue(include_foreign: bool = False) -> dict[str, ObjectSpec]:
    """All built-in objects by name (targets, knowns, dissimilar), in a fixed order;
    with ``include_foreign`` also the pybullet_data objects when installed."""
    out = {r.name: _spec_of(r) for r in _RECIPES}
    if include_foreign:
        out.update(foreign_objects())
    return out


def names(include_foreign: bool = False) -> list[str]:
    """Object names in catalogue order."""
    return list(catalogue(include_foreign))


def get(name: str) -> ObjectSpec:
    """One object's spec (built-in or foreign); :class:`UnknownObjectError` otherwise."""
    if name in _BY_NAME:
        return _spec_of(_BY_NAME[name])
    if name in FOREIGN_URDFS:
        d = pybullet_data_dir()
        if d is None:
            raise UnknownObjectError(_NO_PYBULLET_DATA.format(names=name))
        return foreign_objects()[name]
    raise UnknownObjectError(
        f"unknown object {name!r}; catalogue objects: {', '.join(_BY_NAME)}; "
        f"foreign: {', '.join(FOREIGN_URDFS)} (add your own with `farm objects add NAME FILE`)"
    )


def _built(name: str) -> _Built:
    if name in _BY_NAME:
        return _build(name)
    spec = get(name)  # raises the right error for unknown / missing pybullet_data
    d = pybullet_data_dir()
    built, _, _ = _build_foreign(spec.name, str(d))
    return built


def mesh_bytes(name: str) -> bytes:
    """The OBJ bytes (metres) of a catalogue or foreign object; sha256 == spec.mesh_sha256."""
    return _built(name).data


def stats(name: str) -> MeshStats:
    """Extents, triangle count, watertightness and volume of an object's mesh."""
    return _built(name).stats


def load_mesh(name: str) -> trimesh.Trimesh:
    """The object's mesh as a fresh :class:`trimesh.Trimesh` (metres, origin at the centre of mass)."""
    return parse_mesh_bytes(mesh_bytes(name))


def write_mesh(name: str, directory: str | Path) -> Path:
    """Write the object's mesh to ``directory/<sha256>.obj`` (content addressed, atomic) and
    return the path; an existing file with the right content is reused."""
    data = mesh_bytes(name)
    digest = sha256_hex(data)
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{digest}.obj"
    if path.is_file() and sha256_hex(path.read_bytes()) == digest:
        return path
    tmp = d / f".{digest}.{os.getpid()}.tmp"
    tmp.write_bytes(data)
    os.replace(tmp, path)
    return path


def pairs() -> list[tuple[str, str]]:
    """The (target, known sibling) pairs, in catalogue order."""
    return [(r.name, r.sibling) for r in _RECIPES if r.role is ObjectRole.TARGET and r.sibling]


def dissimilar_pairs() -> list[tuple[str, str]]:
    """Fixed (target, unrelated object) pairs: each target with an object of another family."""
    return list(_DISSIMILAR_PAIRS)


def description(name: str) -> str:
    """A one-line human description of a built-in object ('' for foreign ones)."""
    r = _BY_NAME.get(name)
    return r.description if r else (f"pybullet_data/{FOREIGN_URDFS[name]}" if name in FOREIGN_URDFS else "")
