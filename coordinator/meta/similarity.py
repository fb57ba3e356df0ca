"""Visual similarity of objects: which known object looks most like a new one?

A :class:`SimilarityModel` turns a mesh into a fixed-length feature vector; :func:`nearest`
ranks known objects by Euclidean distance between features (the paper's rule: the most similar
known object minimises the distance). Four descriptors:

``pointnet``
    The paper's: the 1024-d max-pooled PointNet feature (:mod:`coordinator.meta.pointnet`,
    ModelNet40 checkpoint) of 1024 seeded surface points, centred and scaled into the unit
    sphere, **averaged over several samplings** (one sampling is noisy). Scale-invariant.
    PointNet is not rotation invariant, so by default (``align="pca"``) every sampled cloud is
    first turned into its principal axes (largest spread along x, smallest along z, signs by
    third moments); ``align="none"`` keeps the mesh's frame (+Z up) as the paper did.
``pointnet+scale``
    Scale-aware: the PointNet feature divided by its L2 norm, concatenated with
    ``scale_weight × log(PCA extents in metres)``. PointNet discards absolute size, which a
    gripper cares about (a 25 mm and a 32 mm elbow need different openings).
``geometric-fallback``
    Used when no PointNet checkpoint is available (chosen automatically with a logged warning,
    and labelled as such in every output): the D2 shape distribution (Osada et al. 2002:
    histogram of distances between random surface points, 32 bins on [0, 2]) and the radial
    distribution (16 bins on [0, 1]) of the normalised cloud, both as square roots of the
    probabilities (Euclidean distance ≈ Hellinger distance), plus the PCA extent ratios and the
    normalised second-moment eigenvalues. Scale-invariant.
``geometric-fallback+scale``
    The same plus ``scale_weight × log(PCA extents)``.

Which one is the default was decided by ``benchmarks/retrieval.py`` (see ``docs/similarity.md``).

Sampling: ``trimesh.sample.sample_surface`` with one ``numpy.random.Generator`` seeded by
``seed`` per feature call, so a mesh always gives the same feature. Points are centred on their
mean and divided by the largest norm (unit sphere); +Z is up (the catalogue's convention).
PCA extents (for ``+scale``) are measured on the raw sampled points, in the mesh's units
(metres), averaged over the samplings.

Every feature carries :attr:`SimilarityModel.model_version`, a string naming the descriptor,
the checkpoint's sha256 prefix and every sampling setting: features of different versions must
never be compared (semantic memory stores it beside the FLOAT[] feature).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from shared.errors import MeshError, SimilarityError
from shared.meshes import parse_mesh_bytes

log = logging.getLogger(__name__)

#: Bump when the sampling, normalisation or a descriptor's computation changes.
ALGORITHM_VERSION = 1
DESCRIPTORS = ("pointnet", "pointnet+scale", "geometric-fallback", "geometric-fallback+scale")
#: Chosen by benchmarks/retrieval.py on the catalogue pairs (docs/similarity.md).
DEFAULT_DESCRIPTOR = "pointnet+scale"
#: Used by descriptor="auto" when no checkpoint can be found.
FALLBACK_DESCRIPTOR = "geometric-fallback+scale"
#: Weight of log-extents in the +scale descriptors, per descriptor (chosen by the benchmark's
#: sweep: the weight with every sibling found and the smallest worst median margin).
DEFAULT_SCALE_WEIGHTS = {"pointnet+scale": 0.2, "geometric-fallback+scale": 0.3}
#: Orientation handling for PointNet (not rotation invariant): "pca" aligns every sampled cloud
#: with its principal axes first; "none" keeps the mesh's own frame (+Z up).
DEFAULT_ALIGN = "pca"
CHECKPOINT_ENV = "BOFARM_POINTNET_CHECKPOINT"
CHECKPOINT_NAME = "pointnet_modelnet40.t7"

_REPO_ROOT = Path(__file__).resolve().parents[2]


def default_checkpoint_path() -> Path:
    """Where the development checkpoint lives: ``<repo>/../shared/models/pointnet_modelnet40.t7``
    (in CI the repository is cloned with ``shared/`` beside it)."""
    return _REPO_ROOT.parent / "shared" / "models" / CHECKPOINT_NAME


def resolve_checkpoint(checkpoint: str | Path | None) -> tuple[Path | None, str]:
    """Find the checkpoint: explicit argument, else ``$BOFARM_POINTNET_CHECKPOINT``, else the
    development copy. Returns (path or None, where it came from). An explicit path or an env
    var naming a missing file is an error, not a silent fallback."""
    if checkpoint is not None:
        p = Path(checkpoint)
        if not p.is_file():
            raise SimilarityError(f"PointNet checkpoint {str(p)!r} does not exist; pass an existing file")
        return p, "argument"
    env = os.environ.get(CHECKPOINT_ENV)
    if env:
        p = Path(env)
        if not p.is_file():
            raise SimilarityError(
                f"${CHECKPOINT_ENV}={env!r} does not exist; point it at a PointNet checkpoint or unset it"
            )
        return p, f"${CHECKPOINT_ENV}"
    p = default_checkpoint_path()
    return (p, "default") if p.is_file() else (None, "none")


# --- geometry --------------------------------------------------------------------------------

MeshLike = trimesh.Trimesh | bytes | str | Path


def as_mesh(mesh: MeshLike) -> trimesh.Trimesh:
    """A trimesh from a Trimesh, OBJ bytes, or a mesh file path."""
    if isinstance(mesh, trimesh.Trimesh):
        return mesh
    try:
        if isinstance(mesh, bytes | bytearray):
            return parse_mesh_bytes(bytes(mesh))
        p = Path(mesh)
        if not p.is_file():
            raise SimilarityError(f"mesh file {str(p)!r} does not exist")
        return parse_mesh_bytes(p.read_bytes(), p.suffix.lstrip(".").lower() or "obj")
    except MeshError as e:
        raise SimilarityError(f"cannot sample this mesh: {e}") from e


def sample_clouds(mesh: MeshLike, n_points: int, n_samplings: int, seed: int) -> np.ndarray:
    """(n_samplings, n_points, 3) surface points in the mesh's units (area-weighted, seeded)."""
    m = as_mesh(mesh)
    if len(m.faces) == 0:
        raise SimilarityError("cannot sample a mesh without triangles; check the mesh file")
    if not np.all(np.isfinite(m.vertices)):
        raise SimilarityError("cannot sample a mesh with NaN/inf vertices; fix the mesh file")
    area = float(m.area)
    if not area > 0:
        raise SimilarityError("cannot sample a mesh whose triangles have zero total area (degenerate mesh)")
    rng = np.random.default_rng(seed)
    clouds = np.empty((n_samplings, n_points, 3))
    for i in range(n_samplings):
        pts, _ = trimesh.sample.sample_surface(m, n_points, seed=rng)
        clouds[i] = pts
    return clouds


def normalise(cloud: np.ndarray, up_axis: str = "z") -> np.ndarray:
    """(N, 3) → centred on the mean, scaled so the farthest point has norm 1.
    ``up_axis='y'`` rotates +Z up to +Y up ((x, y, z) → (x, z, -y)) for Y-up models."""
    c = cloud - cloud.mean(axis=0)
    r = float(np.max(np.linalg.norm(c, axis=1)))
    if not r > 0:
        raise SimilarityError("all sampled points coincide; the mesh has no extent")
    c = c / r
    if up_axis == "y":
        c = np.column_stack([c[:, 0], c[:, 2], -c[:, 1]])
    return c


def pca_align(unit_cloud: np.ndarray) -> np.ndarray:
    """(N, 3) centred cloud → the same cloud in its principal axes: largest spread along x,
    smallest along z (the object lying on its broadest face, +Z up); each axis's sign is chosen
    so the third moment along it is positive (a mirror image may result, which is harmless for
    grasp similarity). Makes the PointNet feature independent of the mesh's orientation."""
    vals, vecs = np.linalg.eigh(np.cov(unit_cloud.T))
    proj = unit_cloud @ vecs[:, np.argsort(vals)[::-1]]
    skew = np.mean(proj**3, axis=0)
    return proj * np.where(skew < 0, -1.0, 1.0)


def pca_extents(cloud: np.ndarray) -> np.ndarray:
    """(N, 3) points → (3,) extents along the principal axes, largest first (rotation-invariant)."""
    c = cloud - cloud.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov(c.T))
    proj = c @ vecs
    ext = proj.max(axis=0) - proj.min(axis=0)
    return np.sort(ext)[::-1]


def geometric_descriptor(unit_cloud: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) unit-sphere cloud → (53,) scale-invariant descriptor: sqrt D2 histogram (32),
    sqrt radial histogram (16), PCA extent ratios (2), normalised moment eigenvalues (3)."""
    n = len(unit_cloud)
    i = rng.integers(0, n, size=20_000)
    j = rng.integers(0, n, size=20_000)
    d2 = np.linalg.norm(unit_cloud[i] - unit_cloud[j], axis=1)
    h_d2, _ = np.histogram(d2, bins=32, range=(0.0, 2.0))
    radial = np.linalg.norm(unit_cloud, axis=1)
    h_r, _ = np.histogram(radial, bins=16, range=(0.0, 1.0))
    ext = pca_extents(unit_cloud)
    ratios = ext[1:] / ext[0]
    eig = np.sort(np.linalg.eigvalsh(np.cov(unit_cloud.T)))[::-1]
    eig = eig / eig.sum()
    return np.concatenate([np.sqrt(h_d2 / h_d2.sum()), np.sqrt(h_r / h_r.sum()), ratios, eig])


# --- the model -------------------------------------------------------------------------------


class SimilarityModel:
    """Mesh → feature vector, and nearest known objects by Euclidean feature distance.

    descriptor: one of :data:`DESCRIPTORS`, or ``"auto"`` (:data:`DEFAULT_DESCRIPTOR` when a
    checkpoint is found, else :data:`FALLBACK_DESCRIPTOR` with a logged warning).
    checkpoint: PointNet state-dict path (else ``$BOFARM_POINTNET_CHECKPOINT``, else
    ``../shared/models/pointnet_modelnet40.t7``). n_points: points per sampling (1024, as in
    training); n_samplings: samplings averaged per feature; seed: sampling seed;
    scale_weight: weight of log-extents in the ``+scale`` descriptors (None: the descriptor's
    default in :data:`DEFAULT_SCALE_WEIGHTS`); up_axis: ``"z"`` or ``"y"`` (only with
    align="none"); align: ``"pca"`` (default) or ``"none"`` for PointNet.
    """

    def __init__(
        self,
        descriptor: str = "auto",
        checkpoint: str | Path | None = None,
        n_points: int = 1024,
        n_samplings: int = 8,
        seed: int = 0,
        scale_weight: float | None = None,
        up_axis: str = "z",
        align: str = DEFAULT_ALIGN,
    ) -> None:
        if descriptor != "auto" and descriptor not in DESCRIPTORS:
            raise SimilarityError(f"unknown descriptor {descriptor!r}; use one of {('auto', *DESCRIPTORS)}")
        if n_points < 16 or n_samplings < 1:
            raise SimilarityError(f"need n_points >= 16 and n_samplings >= 1, got {n_points}, {n_samplings}")
        if up_axis not in ("z", "y"):
            raise SimilarityError(f"up_axis must be 'z' or 'y', got {up_axis!r}")
        if align not in ("pca", "none"):
            raise SimilarityError(f"align must be 'pca' or 'none', got {align!r}")
        if scale_weight is not None and not scale_weight >= 0:
            raise SimilarityError(f"scale_weight must be >= 0, got {scale_weight!r}")
        self.n_points = int(n_points)
        self.n_samplings = int(n_samplings)
        self.seed = int(seed)
        self.up_axis = up_axis
        self.align = align
        self._encoder: Any = None
        self.checkpoint_sha256: str | None = None
        self.checkpoint_path: Path | None = None

        wants_pointnet = descriptor in ("auto", "pointnet", "pointnet+scale")
        path, source = resolve_checkpoint(checkpoint) if wants_pointnet else (None, "unused")
        if descriptor == "auto":
            if path is None:
                descriptor = FALLBACK_DESCRIPTOR
                log.warning(
                    "no PointNet checkpoint found (argument, $%s, %s): using the %r descriptor instead "
                    "of PointNet; its features are labelled as such and are not comparable with PointNet's",
                    CHECKPOINT_ENV, default_checkpoint_path(), descriptor,
                )
            else:
                descriptor = DEFAULT_DESCRIPTOR
        elif descriptor.startswith("pointnet") and path is None:
            raise SimilarityError(
                f"descriptor {descriptor!r} needs a PointNet checkpoint: pass checkpoint=..., set "
                f"${CHECKPOINT_ENV}, or put it at {default_checkpoint_path()}; or use descriptor='geometric-fallback'"
            )
        self.descriptor: str = descriptor
        self.scale_weight: float = float(
            scale_weight if scale_weight is not None else DEFAULT_SCALE_WEIGHTS.get(descriptor, 0.0)
        )
        if descriptor.startswith("pointnet"):
            from coordinator.meta import pointnet  # torch is loaded only here

            self._encoder, self.checkpoint_sha256 = pointnet.load_encoder(path)  # type: ignore[arg-type]
            self.checkpoint_path = path
            log.info("PointNet checkpoint %s (%s), sha256 %s", path, source, self.checkpoint_sha256)

    # --- labels ---
    @property
    def is_fallback(self) -> bool:
        return self.descriptor.startswith("geometric-fallback")

    @property
    def uses_scale(self) -> bool:
        return self.descriptor.endswith("+scale")

    @property
    def dim(self) -> int:
        base = 1024 if self.descriptor.startswith("pointnet") else 53
        return base + (3 if self.uses_scale else 0)

    @property
    def model_version(self) -> str:
        """Everything that determines a feature; compare features only with an equal version."""
        parts = [self.descriptor, f"v{ALGORITHM_VERSION}"]
        if self.checkpoint_sha256:
            parts.append(f"ckpt={self.checkpoint_sha256[:12]}")
        parts += [f"pts={self.n_points}", f"samp={self.n_samplings}", f"seed={self.seed}"]
        if self.descriptor.startswith("pointnet"):
            parts += [f"align={self.align}"] + ([f"up={self.up_axis}"] if self.align == "none" else [])
        if self.uses_scale:
            parts.append(f"w={self.scale_weight:g}")
        return "/".join(parts)

    # --- features ---
    def shape_feature(self, clouds: np.ndarray) -> np.ndarray:
        """(S, N, 3) raw clouds → the scale-invariant part, averaged over the S samplings."""
        unit = np.stack([normalise(c, self.up_axis) for c in clouds])
        if self.descriptor.startswith("pointnet"):
            from coordinator.meta import pointnet

            if self.align == "pca":
                unit = np.stack([pca_align(u) for u in unit])
            return pointnet.encode(self._encoder, unit).mean(axis=0)
        rng = np.random.default_rng([self.seed, 1])
        return np.mean([geometric_descriptor(u, rng) for u in unit], axis=0)

    def feature(self, mesh: MeshLike) -> np.ndarray:
        """(dim,) float64 feature of a mesh (Trimesh, OBJ bytes or file; metres for +scale)."""
        clouds = sample_clouds(mesh, self.n_points, self.n_samplings, self.seed)
        f = self.shape_feature(clouds)
        if not self.uses_scale:
            return f
        if self.descriptor.startswith("pointnet"):
            norm = float(np.linalg.norm(f))
            if not norm > 0:
                raise SimilarityError("the PointNet feature is all zeros; the checkpoint looks broken")
            f = f / norm
        ext = np.mean([pca_extents(c) for c in clouds], axis=0)
        if not np.all(ext > 0):
            raise SimilarityError(f"the mesh is flat (PCA extents {ext}); cannot compute its size")
        return np.concatenate([f, self.scale_weight * np.log(ext)])

    def features(self, meshes: Mapping[str, MeshLike]) -> dict[str, np.ndarray]:
        """Features of several meshes by name."""
        return {name: self.feature(m) for name, m in meshes.items()}

    def nearest(self, query: np.ndarray, known: Mapping[str, np.ndarray], k: int = 3) -> list[tuple[str, float]]:
        """See :func:`nearest`; also checks the features have this model's dimension."""
        if np.asarray(query).shape != (self.dim,):
            raise SimilarityError(
                f"query feature has shape {np.asarray(query).shape}, this model ({self.model_version}) makes ({self.dim},)"
            )
        return nearest(query, known, k)

    def describe(self) -> dict[str, Any]:
        """A JSON-able summary for outputs and logs."""
        return {
            "descriptor": self.descriptor,
            "fallback": self.is_fallback,
            "model_version": self.model_version,
            "checkpoint": None if self.checkpoint_path is None else str(self.checkpoint_path),
            "checkpoint_sha256": self.checkpoint_sha256,
            "dim": self.dim,
            "align": self.align if self.descriptor.startswith("pointnet") else None,
        }


def nearest(query: np.ndarray, known: Mapping[str, np.ndarray], k: int = 3) -> list[tuple[str, float]]:
    """The k known objects nearest to ``query`` by Euclidean distance, nearest first.

    query: (d,) feature; known: name → (d,) feature (same model_version). Ties are broken by
    name so the order is deterministic. Raises :class:`SimilarityError` for an empty ``known``,
    k < 1, or a feature of another dimension.
    """
    if k < 1:
        raise SimilarityError(f"k must be >= 1, got {k}")
    if not known:
        raise SimilarityError("there are no known objects to compare with; learn or add objects first")
    q = np.asarray(query, dtype=np.float64)
    if q.ndim != 1 or not np.all(np.isfinite(q)):
        raise SimilarityError(f"the query feature must be a finite 1-D vector, got shape {q.shape}")
    out = []
    for name, f in known.items():
        v = np.asarray(f, dtype=np.float64)
        if v.shape != q.shape:
            raise SimilarityError(
                f"feature of {name!r} has shape {v.shape} but the query has {q.shape}: they come from "
                "different descriptors/model versions; recompute them with one SimilarityModel"
            )
        out.append((name, float(np.linalg.norm(v - q))))
    out.sort(key=lambda t: (t[1], t[0]))
    return out[:k]


# --- semantic memory -------------------------------------------------------------------------
# memory (duckdb) is imported lazily: the similarity maths above needs neither.


def memory_records(spec: Any, mesh_bytes: bytes, model: SimilarityModel, cloud_points: int = 1024) -> tuple[Any, Any]:
    """The semantic-memory rows of an object: (``memory.ObjectRecord``, ``memory.FeatureRecord``).

    spec: its :class:`shared.objects.ObjectSpec`; mesh_bytes: its mesh (sha256 must match);
    the record carries the axis-aligned extents (m), one seeded normalised point cloud
    (``cloud_points`` × 3, unit sphere) and the feature with its descriptor and model version.
    Everything is computed before anything is written, so a failure writes nothing.
    """
    from memory.records import FeatureRecord, ObjectRecord

    mesh = as_mesh(mesh_bytes)
    feature = model.feature(mesh)
    cloud = normalise(sample_clouds(mesh, cloud_points, 1, model.seed)[0])
    obj = ObjectRecord(
        spec=spec,
        extents=tuple(float(e) for e in mesh.extents),
        point_cloud=[tuple(float(x) for x in p) for p in np.round(cloud, 6)],
    )
    feat = FeatureRecord(
        object_name=spec.name,
        descriptor=model.descriptor,
        model_version=model.model_version,
        feature=[float(x) for x in feature],
    )
    return obj, feat


def store_object(store: Any, spec: Any, mesh_bytes: bytes, model: SimilarityModel, replace: bool = False) -> Any:
    """Put an object, its mesh (as an asset) and its feature into a ``memory.MemoryStore``.

    Refuses (:class:`shared.errors.ConfigError`) to overwrite an object already in the memory
    unless ``replace``. Returns the stored ``FeatureRecord``.
    """
    from shared.errors import ConfigError, UnknownObjectError

    try:
        store.get_object(spec.name)
        exists = True
    except UnknownObjectError:
        exists = False
    if exists and not replace:
        raise ConfigError(f"object {spec.name!r} is already in the memory {store.path}; pass --replace to overwrite it")
    obj, feat = memory_records(spec, mesh_bytes, model)
    store.put_object(obj, mesh_bytes=mesh_bytes, features=[feat])  # one transaction: all or nothing
    return feat


def memory_features(store: Any, model: SimilarityModel) -> dict[str, np.ndarray]:
    """Stored features of ``model``'s exact descriptor and model version, by object name."""
    return {
        r.object_name: np.asarray(r.feature, dtype=np.float64)
        for r in store.get_features(model.descriptor, model.model_version)
    }
