"""Mesh bytes: deterministic OBJ serialisation, parsing, statistics and user-mesh validation.

Every mesh bofarm moves around is a Wavefront OBJ in **metres**, written by :func:`to_obj_bytes`
(``v x y z`` with 6 decimals, i.e. 1 µm resolution, then ``f i j k`` with 1-based indices). The
bytes depend only on the vertex and face arrays, not on the trimesh version, so a mesh's sha256
is a stable content address.

User meshes (:func:`load_user_mesh`) are validated before anything is simulated or stored:

* unreadable / unsupported file, NaN coordinates, no triangles → :class:`MeshError`;
* extents outside 5 mm – 0.5 m after scaling → :class:`MeshError` naming the extents found and a
  scale that would fix them (millimetres → ``scale=0.001`` ...);
* open or non-manifold meshes: **repaired when that is safe** (duplicate vertices merged,
  degenerate and duplicate faces dropped, small holes filled, winding and normals made
  consistent); a mesh that is still not watertight after that is **refused** unless the caller
  passes ``allow_open=True`` (then its mass must be given, since it has no volume).

This module imports only numpy and trimesh (it lives in ``shared``: no torch, no pybullet).
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from shared.errors import MeshError
from shared.objects import NAME_RULE, ObjectRole, ObjectSpec, is_object_name

#: Smallest and largest allowed largest extent of an object (metres): the gripper opens 16–100 mm.
MIN_EXTENT_M = 0.005
MAX_EXTENT_M = 0.5
#: Vertex coordinates are written with this many decimals (metres → 1 µm).
OBJ_DECIMALS = 6

_ASCII = {"Ø": "D", "°": " deg", "×": "x", "–": "-", "³": "3", "µ": "u"}  # header comments stay ASCII

#: Largest mesh file accepted (bytes) and most faces (issue 17: 1.3 M faces took 40 s and 1.8 GB).
MAX_MESH_BYTES = 64 << 20
MAX_FACES = 200_000

_SUPPORTED = {".obj", ".stl", ".ply", ".off", ".glb", ".gltf"}


def sha256_hex(data: bytes) -> str:
    """The content address of mesh bytes."""
    return hashlib.sha256(data).hexdigest()


def to_obj_bytes(vertices: np.ndarray, faces: np.ndarray, header: str = "") -> bytes:
    """Serialise a triangle mesh as OBJ bytes, deterministically.

    vertices: (n, 3) float coordinates in metres; faces: (m, 3) int, 0-based vertex indices.
    ``header`` lines are written as ``#`` comments. Coordinates are rounded to
    :data:`OBJ_DECIMALS` decimals and ``-0.0`` is written as ``0.000000``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(f"expected (n, 3) vertices and (m, 3) faces, got {v.shape} and {f.shape}")
    v = np.round(v, OBJ_DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0
    buf = io.StringIO()
    for line in header.splitlines():
        for k, rep in _ASCII.items():
            line = line.replace(k, rep)
        buf.write("# " + line.encode("ascii", "replace").decode("ascii") + "\n")
    fmt = f"v %.{OBJ_DECIMALS}f %.{OBJ_DECIMALS}f %.{OBJ_DECIMALS}f\n"
    buf.write("".join(fmt % tuple(row) for row in v.tolist()))
    buf.write("".join("f %d %d %d\n" % tuple(row) for row in (f + 1).tolist()))
    return buf.getvalue().encode("ascii")


def parse_mesh_bytes(data: bytes, fmt: str = "obj") -> trimesh.Trimesh:
    """Load mesh bytes (as written by :func:`to_obj_bytes`, or any format trimesh reads).

    Returns a single :class:`trimesh.Trimesh` (scenes are concatenated), vertices as written
    (``process=False`` keeps vertex order, so statistics are reproducible).
    """
    if not data:
        raise MeshError("the mesh file is empty (0 bytes); export the mesh again")
    if len(data) > MAX_MESH_BYTES:
        raise MeshError(f"the mesh is {len(data)} bytes, more than {MAX_MESH_BYTES} (simplify it, e.g. "
                        f"to at most {MAX_FACES} faces)")
    _check_stl(data, fmt)
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=fmt, force="mesh", process=False)
    except ImportError as e:  # trimesh reaches for an optional decoder on garbage
        raise MeshError(f"the data is not a readable {fmt.upper()} mesh ({e.name or e}); check the file") from None
    except Exception as e:  # trimesh raises many types on malformed files
        raise MeshError(
            f"could not parse the {fmt.upper()} mesh ({type(e).__name__}: {e}); "
            "check that the file is a valid triangle mesh"
        ) from e
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"the {fmt.upper()} data holds no triangle mesh (got {type(loaded).__name__})")
    if len(loaded.faces) > MAX_FACES:
        raise MeshError(f"the mesh has {len(loaded.faces)} faces, more than {MAX_FACES}: simplify it "
                        "(e.g. Blender's Decimate or MeshLab's Quadric Edge Collapse) and add it again")
    return loaded


def _check_stl(data: bytes, fmt: str) -> None:
    """An STL is binary (80-byte header, uint32 count, 50 bytes a face: the size must match) or
    ASCII text starting with ``solid``; anything else is refused here with a clear message
    (trimesh would guess an encoding and fail with an unrelated error)."""
    if fmt.lower() != "stl":
        return
    if len(data) >= 84:
        n = int.from_bytes(data[80:84], "little")
        if len(data) == 84 + 50 * n:
            return  # binary STL
    head = data[:1024].lstrip()
    if head[:5].lower() == b"solid":
        try:
            data.decode("ascii")
            return
        except UnicodeDecodeError:
            pass
    raise MeshError(
        f"the STL data ({len(data)} bytes) is neither binary STL (its size does not match its face "
        "count) nor ASCII STL (text starting with 'solid'); export the mesh again")


@dataclass(frozen=True)
class MeshStats:
    """Geometry summary of a mesh (SI units)."""

    extents_m: tuple[float, float, float]  # axis-aligned bounding box sides, metres
    n_vertices: int
    n_faces: int
    watertight: bool
    volume_m3: float | None  # None when the mesh is not watertight
    bodies: int

    @property
    def extents_mm(self) -> tuple[float, float, float]:
        return tuple(round(e * 1000.0, 1) for e in self.extents_m)  # type: ignore[return-value]


def mesh_stats(mesh: trimesh.Trimesh) -> MeshStats:
    """Summarise ``mesh`` (extents, counts, watertightness, volume)."""
    watertight = bool(mesh.is_watertight and mesh.is_winding_consistent)
    return MeshStats(
        extents_m=tuple(float(x) for x in mesh.extents),  # type: ignore[arg-type]
        n_vertices=int(len(mesh.vertices)),
        n_faces=int(len(mesh.faces)),
        watertight=watertight,
        volume_m3=float(mesh.volume) if watertight else None,
        bodies=int(mesh.body_count),
    )


def _suggest_scale(largest: float) -> str:
    """A human suggestion for a unit scale that brings ``largest`` (file units) into range."""
    options = [(0.001, "millimetres"), (0.01, "centimetres"), (0.0254, "inches"), (1.0, "metres")]
    fitting = [(s, u) for s, u in options if MIN_EXTENT_M <= largest * s <= MAX_EXTENT_M]
    if fitting:
        return " or ".join(f"scale={s} if the file is in {u} (→ {largest * s * 1000:.0f} mm)" for s, u in fitting)
    target = 0.1  # a typical 10 cm object
    s = 10.0 ** round(np.log10(target / largest))
    return f"scale={s:g} (→ {largest * s * 1000:.0f} mm)"


def check_extents(extents_m: np.ndarray, scale: float, what: str) -> None:
    """Refuse extents whose largest side is outside [5 mm, 0.5 m], suggesting a scale."""
    largest = float(np.max(extents_m))
    smallest = float(np.min(extents_m))
    if MIN_EXTENT_M <= largest <= MAX_EXTENT_M:
        if smallest <= 0.0:
            raise MeshError(f"{what} is flat (extents {np.round(np.asarray(extents_m) * 1000, 2)} mm); a graspable object needs a volume")
        return
    raw = largest / scale
    raise MeshError(
        f"{what} has an absurd size: extents {[float(f'{e:.4g}') for e in np.asarray(extents_m)]} m "
        f"after scale={scale:g} (largest side {largest:g} m; allowed {MIN_EXTENT_M * 1000:g} mm to "
        f"{MAX_EXTENT_M * 1000:g} mm). Meshes must be in metres: try {_suggest_scale(raw)}"
    )


def _repair(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Safe repairs: merge duplicate vertices, drop degenerate/duplicate faces, fill small holes,
    fix winding and normals. Returns a new mesh."""
    m = mesh.copy()
    m.merge_vertices()
    m.update_faces(m.nondegenerate_faces())
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if not m.is_watertight:
        trimesh.repair.fill_holes(m)
    trimesh.repair.fix_winding(m)
    trimesh.repair.fix_inversion(m, multibody=True)
    return m


def _open_edges_report(mesh: trimesh.Trimesh) -> str:
    edges = mesh.edges_sorted
    _, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = int(np.sum(counts == 1))
    nonmanifold = int(np.sum(counts > 2))
    return f"{boundary} boundary edges, {nonmanifold} non-manifold edges"


def load_user_mesh(
    path: str | Path,
    name: str | None = None,
    scale: float = 1.0,
    mass_kg: float | None = None,
    density_kg_m3: float = 1000.0,
    friction: float = 0.5,
    allow_open: bool = False,
) -> tuple[ObjectSpec, bytes]:
    """Validate a user's mesh file and turn it into an object (spec + OBJ bytes in metres).

    path: an OBJ/STL/PLY/OFF/GLB file; ``scale`` converts its units to metres (0.001 for mm).
    The mesh is repaired where safe (see the module docstring), translated so that its centre
    of mass (watertight) or bounding-box centre (open) is the origin, and re-serialised with
    :func:`to_obj_bytes`. ``mass_kg`` defaults to ``density_kg_m3 × volume``.

    Raises :class:`MeshError` for an unreadable, empty, absurdly scaled or (unless
    ``allow_open``) non-watertight mesh.
    """
    p = Path(path)
    obj_name = name if name is not None else p.stem
    if not is_object_name(obj_name):
        raise MeshError(f"{str(obj_name)[:80]!r} is not an object name: use {NAME_RULE}")
    if not np.isfinite(scale) or scale <= 0:
        raise MeshError(f"scale must be a positive number, got {scale!r}")
    if not p.is_file():
        raise MeshError(f"mesh file {str(p)!r} does not exist or is not a file")
    suffix = p.suffix.lower()
    if suffix not in _SUPPORTED:
        raise MeshError(
            f"unsupported mesh format {suffix or '(no extension)'!r} for {p.name}; use one of {sorted(_SUPPORTED)}"
        )
    size = p.stat().st_size
    if size > MAX_MESH_BYTES:  # before reading it
        raise MeshError(f"{p.name} is {size} bytes, more than a mesh may be ({MAX_MESH_BYTES}); simplify it "
                        f"to at most {MAX_FACES} faces")
    try:
        data = p.read_bytes()
    except OSError as e:
        raise MeshError(f"cannot read {str(p)!r}: {e}") from e
    if not data.strip():
        raise MeshError(f"{p.name} is empty; export the mesh again")
    mesh = parse_mesh_bytes(data, suffix[1:])
    if len(mesh.faces) == 0 or len(mesh.vertices) < 4:
        raise MeshError(
            f"{p.name} contains no triangles ({len(mesh.vertices)} vertices, {len(mesh.faces)} faces); "
            "a point cloud or line drawing cannot be grasped: export a triangle mesh"
        )
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshError(f"{p.name} has NaN or infinite vertex coordinates; fix the export")
    mesh = mesh.copy()
    mesh.apply_scale(scale)
    check_extents(mesh.extents, scale, f"mesh {p.name}")

    repaired = _repair(mesh)
    if len(repaired.faces) == 0:
        raise MeshError(f"{p.name} has only degenerate triangles (zero area); export the mesh again")
    watertight = bool(repaired.is_watertight and repaired.is_winding_consistent)
    if watertight and repaired.volume <= 0:
        raise MeshError(f"{p.name} encloses no volume after repair; check the face orientation")
    if not watertight and not allow_open:
        raise MeshError(
            f"{p.name} is not watertight even after repair ({_open_edges_report(repaired)}); "
            "close the holes (e.g. MeshLab 'Close Holes' or Blender's 3D-Print toolbox) and add it again, "
            "or pass allow_open=True (--allow-open) with an explicit mass"
        )
    if not watertight and mass_kg is None:
        raise MeshError(f"{p.name} is open, so it has no volume to derive a mass from: give mass_kg (--mass)")

    if watertight:
        centre = repaired.center_mass
        volume = float(repaired.volume)
    else:
        centre = repaired.bounds.mean(axis=0)
        volume = 0.0
    repaired.apply_translation(-centre)
    if mass_kg is None:
        mass_kg = round(density_kg_m3 * volume, 4)
    if not 0 < mass_kg <= 50:
        raise MeshError(
            f"the mass of {obj_name!r} would be {mass_kg:g} kg (volume {volume * 1e6:.1f} cm³ × "
            f"{density_kg_m3:g} kg/m³); give a mass between 0 and 50 kg"
        )
    if not 0 < friction <= 5:
        raise MeshError(f"friction must be in (0, 5], got {friction!r}")
    out = to_obj_bytes(
        repaired.vertices,
        repaired.faces,
        header=f"bofarm user mesh {obj_name} (metres)\nsource {p.name} scale {scale:g}",
    )
    try:
        spec = ObjectSpec(
            name=obj_name,
            role=ObjectRole.USER,
            mass_kg=float(mass_kg),
            friction=float(friction),
            mesh_sha256=sha256_hex(out),
            mesh_format="obj",
        )
    except ValueError as e:  # pydantic ValidationError is a ValueError
        raise MeshError(f"invalid object description for {obj_name!r}: {e}") from e
    return spec, out
