"""Visual similarity against the real ModelNet40 PointNet checkpoint and the geometric fallback."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from coordinator.meta import pointnet
from coordinator.meta.similarity import (
    CHECKPOINT_ENV,
    DEFAULT_DESCRIPTOR,
    FALLBACK_DESCRIPTOR,
    SimilarityModel,
    default_checkpoint_path,
    nearest,
    normalise,
    pca_align,
    sample_clouds,
)
from shared import catalogue as cat
from shared.errors import SimilarityError

CKPT = Path(__file__).resolve().parents[2].parent / "shared" / "models" / "pointnet_modelnet40.t7"
FAST = {"n_samplings": 2}


@pytest.fixture(scope="module")
def pn() -> SimilarityModel:
    return SimilarityModel("pointnet+scale", checkpoint=CKPT, **FAST)


def test_checkpoint_is_found_beside_the_repository() -> None:
    assert default_checkpoint_path() == CKPT
    assert CKPT.is_file(), "the development checkpoint ../shared/models/pointnet_modelnet40.t7 is missing"


def test_real_checkpoint_loads_and_encodes() -> None:
    enc, sha = pointnet.load_encoder(CKPT)
    assert sha == "90ef1479ff4fa60417c226405ec687cc04e668cd2c09e669acd29301fc969af3"
    assert not enc.training
    cloud = normalise(sample_clouds(cat.mesh_bytes("ball"), 1024, 1, 0)[0])
    f = pointnet.encode(enc, cloud[None])
    assert f.shape == (1, 1024) and np.all(np.isfinite(f)) and np.all(f >= 0)  # ReLU then max-pool
    # eval mode: a batch gives the same features as its items one at a time (running BN stats)
    g = pointnet.encode(enc, np.stack([cloud, cloud[::-1]]))
    np.testing.assert_allclose(g[0], f[0], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(g[1], f[0], rtol=1e-5, atol=1e-5)  # max-pool: point order is irrelevant


def test_auto_picks_the_default_descriptor_with_a_checkpoint(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(CHECKPOINT_ENV, raising=False)
    m = SimilarityModel(**FAST)
    assert m.descriptor == DEFAULT_DESCRIPTOR == "pointnet+scale"
    assert m.checkpoint_sha256 and m.checkpoint_sha256.startswith("90ef1479ff4f")
    assert "ckpt=90ef1479ff4f" in m.model_version and "pointnet+scale" in m.model_version
    assert m.dim == 1027


def test_env_var_selects_the_checkpoint(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(CHECKPOINT_ENV, str(CKPT))
    assert SimilarityModel("pointnet", **FAST).checkpoint_path == CKPT
    monkeypatch.setenv(CHECKPOINT_ENV, str(tmp_path / "nope.t7"))
    with pytest.raises(SimilarityError, match=f"{CHECKPOINT_ENV}.*does not exist"):
        SimilarityModel(**FAST)


def test_feature_is_deterministic_and_seeded(pn: SimilarityModel) -> None:
    data = cat.mesh_bytes("elbow_large")
    a, b = pn.feature(data), pn.feature(cat.load_mesh("elbow_large"))
    np.testing.assert_array_equal(a, b)
    other = SimilarityModel("pointnet+scale", checkpoint=CKPT, n_samplings=2, seed=1)
    c = other.feature(data)
    assert not np.array_equal(a, c)
    assert np.linalg.norm(a - c) < 0.5 * np.linalg.norm(a - pn.feature(cat.mesh_bytes("ring_small")))
    assert other.model_version != pn.model_version


def test_averaging_samplings_reduces_noise() -> None:
    mesh = cat.load_mesh("pipe_long")
    spread = {}
    for s in (1, 8):
        feats = [SimilarityModel("pointnet", checkpoint=CKPT, n_samplings=s, seed=k).feature(mesh) for k in range(3)]
        spread[s] = np.mean([np.linalg.norm(feats[i] - feats[j]) for i, j in ((0, 1), (0, 2), (1, 2))])
    assert spread[8] < 0.6 * spread[1]


def test_pointnet_is_scale_invariant_and_the_combination_is_not(pn: SimilarityModel) -> None:
    plain = SimilarityModel("pointnet", checkpoint=CKPT, **FAST)
    m = cat.load_mesh("bracket_wide")
    big = m.copy()
    big.apply_scale(2.0)
    np.testing.assert_allclose(plain.feature(m), plain.feature(big), rtol=1e-4, atol=1e-4)
    fa, fb = pn.feature(m), pn.feature(big)
    np.testing.assert_allclose(fa[:1024], fb[:1024], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(fb[1024:] - fa[1024:], pn.scale_weight * np.log(2.0), atol=1e-6)


def test_pca_alignment_makes_the_feature_rotation_robust() -> None:
    m = cat.load_mesh("hammer_small")
    r = m.copy()
    t = np.eye(4)
    t[:3, :3] = trimesh.transformations.rotation_matrix(1.1, [0.3, 0.5, 0.8])[:3, :3]
    r.apply_transform(t)
    aligned = SimilarityModel("pointnet", checkpoint=CKPT, align="pca", **FAST)
    raw = SimilarityModel("pointnet", checkpoint=CKPT, align="none", **FAST)
    d_aligned = np.linalg.norm(aligned.feature(m) - aligned.feature(r))
    d_raw = np.linalg.norm(raw.feature(m) - raw.feature(r))
    assert d_aligned < 0.5 * d_raw
    c = normalise(sample_clouds(m, 1024, 1, 0)[0])
    a = pca_align(c)
    var = a.var(axis=0)
    assert var[0] >= var[1] >= var[2] and np.all(np.mean(a**3, axis=0) >= 0)


def test_sibling_retrieval_on_the_catalogue_pairs(pn: SimilarityModel) -> None:
    """Top-1 retrieval with the default descriptor (2 samplings only, for speed)."""
    feats = {n: pn.feature(cat.mesh_bytes(n)) for n in cat.names()}
    hits = 0
    for t, k in cat.pairs():
        others = {n: f for n, f in feats.items() if n != t}
        hits += nearest(feats[t], others, k=1)[0][0] == k
    assert hits == len(cat.pairs())


def test_nearest_orders_and_checks() -> None:
    known = {"a": np.array([0.0, 0.0]), "b": np.array([3.0, 4.0]), "c": np.array([1.0, 0.0]), "d": np.array([0.0, 1.0])}
    res = nearest(np.array([0.1, 0.0]), known, k=3)
    assert [n for n, _ in res] == ["a", "c", "d"]
    assert res[0][1] == pytest.approx(0.1)
    assert [n for n, _ in nearest(np.array([0.5, 0.5]), known, k=2)] == ["a", "c"]  # a, c, d tie: by name
    with pytest.raises(SimilarityError, match="no known objects"):
        nearest(np.zeros(2), {}, k=1)
    with pytest.raises(SimilarityError, match="different descriptors"):
        nearest(np.zeros(2), {"x": np.zeros(3)}, k=1)
    with pytest.raises(SimilarityError, match="k must be"):
        nearest(np.zeros(2), known, k=0)


def test_model_nearest_checks_the_dimension(pn: SimilarityModel) -> None:
    with pytest.raises(SimilarityError, match="makes \\(1027,\\)"):
        pn.nearest(np.zeros(53), {"x": np.zeros(53)})


def _save(sd: dict, path: Path) -> Path:
    torch.save(sd, path)
    return path


def test_wrong_checkpoint_layouts_are_refused(tmp_path: Path) -> None:
    good = torch.load(CKPT, map_location="cpu", weights_only=True)
    missing = {k: v for k, v in good.items() if not k.startswith("bn5")}
    with pytest.raises(SimilarityError, match=r"missing keys \['bn5.bias'.*Expected conv1..conv5"):
        pointnet.load_encoder(_save(missing, tmp_path / "missing.t7"))
    tnet = dict(good) | {"stn.conv1.weight": torch.zeros(64, 3, 1)}
    with pytest.raises(SimilarityError, match="unexpected keys.*stn.conv1.weight"):
        pointnet.load_encoder(_save(tnet, tmp_path / "tnet.t7"))
    shape = dict(good) | {"conv5.weight": torch.zeros(512, 128, 1)}
    with pytest.raises(SimilarityError, match=r"wrong shapes.*conv5.weight: \(512, 128, 1\) \(expected \(1024, 128, 1\)\)"):
        pointnet.load_encoder(_save(shape, tmp_path / "shape.t7"))
    with pytest.raises(SimilarityError, match="not a state dict"):
        pointnet.load_encoder(_save([1, 2, 3], tmp_path / "list.t7"))  # type: ignore[arg-type]
    garbage = tmp_path / "garbage.t7"
    garbage.write_bytes(b"this is not a torch file")
    with pytest.raises(SimilarityError, match="cannot read PointNet checkpoint"):
        pointnet.load_encoder(garbage)
    with pytest.raises(SimilarityError, match="does not exist"):
        SimilarityModel("pointnet", checkpoint=tmp_path / "absent.t7")
    # A wrapped, DataParallel-prefixed copy of the good one loads.
    wrapped = {"state_dict": {f"module.{k}": v for k, v in good.items()}}
    enc, _ = pointnet.load_encoder(_save(wrapped, tmp_path / "wrapped.t7"))
    assert not enc.training


def test_unsamplable_meshes(pn: SimilarityModel, tmp_path: Path) -> None:
    flat = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [2, 0, 0]], faces=[[0, 1, 2]], process=False)
    with pytest.raises(SimilarityError, match="zero total area"):
        pn.feature(flat)
    with pytest.raises(SimilarityError, match="without triangles"):
        pn.feature(trimesh.Trimesh(vertices=np.zeros((3, 3)), faces=np.zeros((0, 3), int), process=False))
    with pytest.raises(SimilarityError, match="cannot sample this mesh"):
        pn.feature(b"")
    with pytest.raises(SimilarityError, match="does not exist"):
        pn.feature(tmp_path / "nope.obj")


def test_bad_configuration() -> None:
    with pytest.raises(SimilarityError, match="unknown descriptor"):
        SimilarityModel("resnet")
    with pytest.raises(SimilarityError, match="align"):
        SimilarityModel("geometric-fallback", align="sideways")
    with pytest.raises(SimilarityError, match="n_points"):
        SimilarityModel("geometric-fallback", n_points=3)
