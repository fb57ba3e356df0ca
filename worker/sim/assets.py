"""Mesh checking and convex decomposition, cached on disk by mesh content hash.

A mesh file (OBJ/STL/PLY, in **metres**) is checked (non-empty, finite, manifold edges, sane
scale), centred on its centre of mass, and split into at most ``max_pieces`` convex pieces with
``pybullet.vhacd`` (pieces beyond the limit are merged greedily, the pair whose merged hull adds
the least volume first), each piece cut to ``MAX_HULL_VERTICES`` hull vertices, or fewer under a
per-object vertex budget (:func:`piece_vertex_cap`). The result
lives in ``$BOFARM_CACHE_DIR/sim/<sha256>-<pieces>-v<CACHE_VERSION>/``
(default ``~/.cache/bofarm``): ``visual.obj`` (the centred mesh), ``hull_<i>.obj`` (one convex
piece each) and ``meta.json``; it is computed once per (mesh bytes, max pieces) and reused.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.cell import check_fits_cell  # noqa: F401  (re-exported: the worker checks before simulating)
from shared.errors import MeshError

#: bump when the decomposition or the cache layout changes (old entries are then ignored)
CACHE_VERSION = 5
#: each convex piece keeps at most this many hull vertices (a merged piece can have 200+; the
#: narrow phase costs grow with them: elbow heaps stepped ~27 % faster at 32 than uncapped)
MAX_HULL_VERTICES = 32
#: a hull vertex budget (SimSettings.hull_vertex_budget) never cuts a piece below this
MIN_HULL_VERTICES = 8
#: bounding-box extent limits (m): anything outside is "absurdly scaled" (mm units, km units)
MIN_EXTENT_M = 0.005
MAX_EXTENT_M = 0.5
#: V-HACD voxel resolution (100k: ~1 s for a catalogue object, thin tube walls still resolved)
VHACD_RESOLUTION = 100_000


def cache_dir() -> Path:
    """Root of bofarm's on-disk cache: ``$BOFARM_CACHE_DIR`` or ``~/.cache/bofarm``."""
    env = os.environ.get("BOFARM_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "bofarm"


@dataclass(frozen=True)
class ObjectAssets:
    """The files a simulated heap needs for one object.

    ``extents_m``: (3,) bounding-box size of the centred mesh; ``volume_m3`` its volume
    (or its convex hull's when the mesh is not closed).
    """

    sha256: str
    visual_file: Path
    hull_files: tuple[Path, ...]
    extents_m: tuple[float, float, float]
    volume_m3: float


def sha256_file(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_checked_mesh(mesh_file: Path):  # -> trimesh.Trimesh
    """Load ``mesh_file`` with trimesh and check it is usable; raise :class:`MeshError` if not.

    Checks: the file exists and parses, has faces, finite vertices, no edge shared by more than
    two faces (non-manifold), and a bounding box between 5 mm and 0.5 m (units are metres).
    """
    import trimesh

    path = Path(mesh_file)
    if not path.is_file():
        raise MeshError(f"mesh file {path} does not exist; pass the path of an OBJ/STL/PLY file")
    if path.stat().st_size == 0:
        raise MeshError(f"mesh file {path} is empty; export the object's mesh again")
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as e:  # trimesh raises many types for unreadable files
        raise MeshError(f"mesh file {path} could not be read ({type(e).__name__}: {e})") from e
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) < 4:
        raise MeshError(f"mesh file {path} has no triangles; it must describe a solid object")
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshError(f"mesh file {path} has non-finite vertex coordinates")
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    if np.any(counts > 2):
        raise MeshError(
            f"mesh file {path} is non-manifold ({int(np.sum(counts > 2))} edges are shared by more "
            "than two faces); repair it (e.g. with trimesh or Blender) before using it"
        )
    ext = mesh.extents
    if ext.max() > MAX_EXTENT_M or ext.max() < MIN_EXTENT_M:
        raise MeshError(
            f"mesh file {path} is {ext.max():.4g} units across; meshes are in metres and must be "
            f"between {MIN_EXTENT_M} and {MAX_EXTENT_M} m across (a mesh in mm must be scaled by 0.001)"
        )
    if mesh.convex_hull.volume < 1e-9:
        raise MeshError(f"mesh file {path} is flat (no volume); it must describe a solid object")
    return mesh


@contextlib.contextmanager
def _stdout_to(path: Path):
    """Redirect the process's C-level stdout (V-HACD prints progress) into ``path``."""
    import sys

    sys.stdout.flush()
    saved = os.dup(1)
    with open(path, "ab") as f:
        os.dup2(f.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


@contextlib.contextmanager
def stdout_to_stderr():
    """Send C-level prints to stdout (PyBullet's banner, ``argv[0]=``) to stderr instead, so a
    command's stdout (``farm sim eval --json``) stays clean."""
    import sys

    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _read_obj_pieces(path: Path) -> list[np.ndarray]:
    """Vertices ``(k, 3)`` of each ``o`` group of a V-HACD output OBJ."""
    pieces: list[list[list[float]]] = []
    for line in path.read_text().splitlines():
        if line.startswith("o "):
            pieces.append([])
        elif line.startswith("v "):
            if not pieces:
                pieces.append([])
            pieces[-1].append([float(x) for x in line.split()[1:4]])
    return [np.asarray(v, dtype=float) for v in pieces if len(v) >= 4]


def _hull_volume(points: np.ndarray) -> float:
    from scipy.spatial import ConvexHull, QhullError

    try:
        return float(ConvexHull(points).volume)
    except (QhullError, ValueError):
        return 0.0


def merge_pieces(pieces: list[np.ndarray], max_pieces: int) -> list[np.ndarray]:
    """Greedily merge convex pieces (vertex arrays) until at most ``max_pieces`` remain.

    Each step merges the pair whose merged convex hull adds the least volume over the two
    pieces' own hull volumes. Deterministic for a given input order.
    """
    pieces = [np.asarray(p, dtype=float) for p in pieces]
    vols = [_hull_volume(p) for p in pieces]
    while len(pieces) > max_pieces:
        best = None
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                merged = np.vstack([pieces[i], pieces[j]])
                cost = _hull_volume(merged) - vols[i] - vols[j]
                if best is None or cost < best[0]:
                    best = (cost, i, j, merged)
        assert best is not None  # len(pieces) >= 2 here
        _, i, j, merged = best
        pieces = [p for k, p in enumerate(pieces) if k not in (i, j)] + [merged]
        vols = [v for k, v in enumerate(vols) if k not in (i, j)] + [_hull_volume(merged)]
    return pieces


def reduce_hull_vertices(points: np.ndarray, max_vertices: int = MAX_HULL_VERTICES) -> np.ndarray:
    """At most ``max_vertices`` of the convex hull vertices of ``points`` ``(k, 3)``.

    Farthest-point selection among the hull vertices, starting from the one farthest from their
    centroid: the extremal corners are kept, so the reduced hull is an inner approximation that
    keeps most of the volume (see docs/simulator.md). Deterministic for a given input.
    """
    from scipy.spatial import ConvexHull, QhullError

    pts = np.asarray(points, dtype=float)
    try:
        pts = pts[ConvexHull(pts).vertices]
    except (QhullError, ValueError):
        return pts
    if len(pts) <= max_vertices:
        return pts
    d_c = ((pts - pts.mean(axis=0)) ** 2).sum(axis=1)
    idx = [int(np.argmax(d_c))]
    d = ((pts - pts[idx[0]]) ** 2).sum(axis=1)
    while len(idx) < max_vertices:
        i = int(np.argmax(d))
        idx.append(i)
        d = np.minimum(d, ((pts - pts[i]) ** 2).sum(axis=1))
    return pts[sorted(idx)]


def _render_mesh(mesh):  # trimesh.Trimesh -> trimesh.Trimesh
    """The visual (rendered) mesh: ``mesh`` as is (see docs/simulator.md, rendering cost)."""
    return mesh


def _write_hull_obj(points: np.ndarray, path: Path) -> None:
    import trimesh

    hull = trimesh.Trimesh(vertices=points).convex_hull
    hull.export(path, file_type="obj")


def piece_vertex_cap(n_pieces: int, budget: int | None) -> int:
    """Hull vertices each of ``n_pieces`` convex pieces may keep: ``MAX_HULL_VERTICES``, or less
    when the object's total ``budget`` (``SimSettings.hull_vertex_budget``; None = no budget)
    shared equally among its pieces is smaller (never under ``MIN_HULL_VERTICES``)."""
    if budget is None:
        return MAX_HULL_VERTICES
    return max(MIN_HULL_VERTICES, min(MAX_HULL_VERTICES, budget // max(1, n_pieces)))


def prepare_assets(mesh_file: Path, max_pieces: int, *, root: Path | None = None,
                   hull_vertex_budget: int | None = None) -> ObjectAssets:
    """Check ``mesh_file``, decompose it once, and return the cached asset files.

    ``hull_vertex_budget``: hull vertices of all pieces together (:func:`piece_vertex_cap`;
    ``SimSettings.hull_vertex_budget``); None: ``MAX_HULL_VERTICES`` per piece. Raises
    :class:`MeshError` for a bad mesh (before anything is simulated).
    """
    import trimesh

    with stdout_to_stderr():
        import pybullet

    sha = sha256_file(mesh_file)
    # without a budget the entry keeps its name from before the budget existed
    hv = "" if hull_vertex_budget is None else f"-b{hull_vertex_budget}"
    base = (root or cache_dir()) / "sim" / f"{sha}-{max_pieces}{hv}-v{CACHE_VERSION}"
    cached = _read_cache(base, sha)
    if cached is not None:
        return cached

    mesh = load_checked_mesh(mesh_file)
    centre = mesh.center_mass if mesh.is_volume else mesh.bounds.mean(axis=0)
    mesh.apply_translation(-centre)
    volume = float(mesh.volume) if mesh.is_volume else float(mesh.convex_hull.volume)

    base.parent.mkdir(parents=True, exist_ok=True)
    # build in a temporary sibling directory, then rename: concurrent workers never see half a cache
    tmp = Path(tempfile.mkdtemp(prefix=f".{sha[:12]}-", dir=base.parent))
    mesh.export(tmp / "mesh.obj", file_type="obj")
    _render_mesh(mesh).export(tmp / "visual.obj", file_type="obj")
    with _stdout_to(tmp / "vhacd.log"):
        pybullet.vhacd(
            str(tmp / "mesh.obj"),
            str(tmp / "vhacd.obj"),
            str(tmp / "vhacd.log"),
            resolution=VHACD_RESOLUTION,
            maxNumVerticesPerCH=64,
            concavity=0.0025,
        )
    pieces = _read_obj_pieces(tmp / "vhacd.obj") if (tmp / "vhacd.obj").is_file() else []
    if not pieces:  # V-HACD failed (degenerate input): fall back to the convex hull
        pieces = [np.asarray(mesh.convex_hull.vertices)]
    pieces = merge_pieces(pieces, max_pieces)
    cap = piece_vertex_cap(len(pieces), hull_vertex_budget)
    pieces = [reduce_hull_vertices(p, cap) for p in pieces]
    names = []
    for i, pts in enumerate(pieces):
        _write_hull_obj(pts, tmp / f"hull_{i}.obj")
        names.append(f"hull_{i}.obj")
    meta = {
        "sha256": sha,
        "hulls": names,
        "extents_m": [float(x) for x in mesh.extents],
        "volume_m3": volume,
        "trimesh": trimesh.__version__,
    }
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
    try:
        os.replace(tmp, base)
    except OSError:  # another process won the race: use its copy
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    cached = _read_cache(base, sha)
    if cached is None:
        raise MeshError(f"the decomposition cache {base} is incomplete; delete it and retry")
    return cached


def _read_cache(base: Path, sha: str) -> ObjectAssets | None:
    meta_file = base / "meta.json"
    if not meta_file.is_file():
        return None
    meta = json.loads(meta_file.read_text())
    hulls = tuple(base / h for h in meta["hulls"])
    if not (base / "visual.obj").is_file() or not all(h.is_file() for h in hulls):
        return None
    ext = meta["extents_m"]
    return ObjectAssets(sha, base / "visual.obj", hulls, (ext[0], ext[1], ext[2]), meta["volume_m3"])

