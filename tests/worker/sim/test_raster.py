"""The depth rasteriser is bit-identical to simulator version 2's (the reference kept here).

Scores depend on every height pixel (the pipeline's peaks, bands and finger checks), so a
faster rasteriser must give exactly the same floats: these tests compare the bytes of the
layers drawn by :mod:`worker.sim.raster` with those of the version-2 code below on random
triangle soups and on a catalogue mesh at random poses.
"""

from __future__ import annotations

import numpy as np
import pytest

from shared import catalogue as C
from worker.sim.raster import quat_to_matrix, rasterize_box, rasterize_max, split_long_edges


# ---------------------------------------------------------------- simulator version 2 (reference)
def _v2_rasterize_max(tris_mm, shape, x0_mm, y0_mm, px_mm, out):
    h, w = shape
    t = np.asarray(tris_mm, dtype=float)
    if t.size == 0:
        return out
    u = (t[:, :, 0] - x0_mm) / px_mm - 0.5
    v = (y0_mm - t[:, :, 1]) / px_mm - 0.5
    z = t[:, :, 2]
    area = (u[:, 1] - u[:, 0]) * (v[:, 2] - v[:, 0]) - (u[:, 2] - u[:, 0]) * (v[:, 1] - v[:, 0])
    keep = area < -1e-9
    u, v, z, area = u[keep], v[keep], z[keep], area[keep]
    if len(u) == 0:
        return out
    cmin = np.clip(np.ceil(u.min(axis=1)), 0, w - 1).astype(np.int64)
    cmax = np.clip(np.floor(u.max(axis=1)), 0, w - 1).astype(np.int64)
    rmin = np.clip(np.ceil(v.min(axis=1)), 0, h - 1).astype(np.int64)
    rmax = np.clip(np.floor(v.max(axis=1)), 0, h - 1).astype(np.int64)
    bw = cmax - cmin + 1
    bh = rmax - rmin + 1
    ok = (bw > 0) & (bh > 0) & ((np.abs(area) >= 0.1 * bw * bh) | (bw * bh <= 4))
    ok &= (bw > 0) & (u.max(axis=1) >= 0) & (u.min(axis=1) <= w - 1) & (v.max(axis=1) >= 0) & (
        v.min(axis=1) <= h - 1)
    u, v, z, area, cmin, rmin, bw, bh = u[ok], v[ok], z[ok], area[ok], cmin[ok], rmin[ok], bw[ok], bh[ok]
    n = bw * bh
    total = int(n.sum())
    if total == 0:
        return out
    tri = np.repeat(np.arange(len(n)), n)
    start = np.repeat(np.cumsum(n) - n, n)
    k = np.arange(total) - start
    cc = cmin[tri] + k % bw[tri]
    rr = rmin[tri] + k // bw[tri]
    pu = cc.astype(float)
    pv = rr.astype(float)
    u0, u1, u2 = u[tri, 0], u[tri, 1], u[tri, 2]
    v0, v1, v2 = v[tri, 0], v[tri, 1], v[tri, 2]
    a = area[tri]
    w0 = ((u1 - pu) * (v2 - pv) - (u2 - pu) * (v1 - pv)) / a
    w1 = ((u2 - pu) * (v0 - pv) - (u0 - pu) * (v2 - pv)) / a
    w2 = 1.0 - w0 - w1
    inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
    zz = w0 * z[tri, 0] + w1 * z[tri, 1] + w2 * z[tri, 2]
    np.maximum.at(out, (rr[inside], cc[inside]), zz[inside])
    return out


def _v2_rasterize_box(tris_mm, shape, x0_mm, y0_mm, px_mm):
    h, w = shape
    t = np.asarray(tris_mm, dtype=float)
    if t.size == 0:
        return None
    u = (t[:, :, 0] - x0_mm) / px_mm - 0.5
    v = (y0_mm - t[:, :, 1]) / px_mm - 0.5
    c0, c1 = max(0, int(np.floor(u.min()))), min(w, int(np.ceil(u.max())) + 1)
    r0, r1 = max(0, int(np.floor(v.min()))), min(h, int(np.ceil(v.max())) + 1)
    if c0 >= c1 or r0 >= r1:
        return None
    layer = np.full((r1 - r0, c1 - c0), -np.inf)
    _v2_rasterize_max(t, (r1 - r0, c1 - c0), x0_mm + c0 * px_mm, y0_mm - r0 * px_mm, px_mm, layer)
    return (r0, r1, c0, c1), layer


# ---------------------------------------------------------------- comparisons
H, W, PX = 60, 80, 1.125
X0, Y0 = -W * PX / 2 + 0.3, H * PX / 2 - 0.2


def _soup(rng: np.random.Generator, n: int, size: float) -> np.ndarray:
    """``(n, 3, 3)`` random triangles (mm) around and beyond the image, both orientations."""
    centre = rng.uniform([-0.6 * W * PX, -0.6 * H * PX, 0.0], [0.6 * W * PX, 0.6 * H * PX, 50.0], size=(n, 1, 3))
    return centre + rng.normal(0.0, size, size=(n, 3, 3))


@pytest.mark.parametrize("size", [0.4, 2.0, 8.0, 25.0])
def test_rasterize_max_is_bit_identical_to_version_2_on_random_triangles(size: float) -> None:
    rng = np.random.default_rng(int(size * 10))
    for _ in range(5):
        tris = _soup(rng, 400, size)
        tris[:7, 1] = tris[:7, 0]  # degenerate triangles
        tris[7:14, :, 0] = tris[7:14, :1, 0] + rng.normal(0, 1e-3, (7, 3))  # vertical slivers
        base = rng.normal(0.0, 5.0, (H, W))
        a = rasterize_max(tris, (H, W), X0, Y0, PX, base.copy())
        b = _v2_rasterize_max(tris, (H, W), X0, Y0, PX, base.copy())
        assert a.tobytes() == b.tobytes()
        assert (a != base).any()  # something was drawn


def test_rasterize_max_into_a_non_contiguous_array_is_identical() -> None:
    rng = np.random.default_rng(5)
    tris = _soup(rng, 300, 6.0)
    big = np.full((H, 2 * W), -np.inf)
    view = big[:, ::2]  # not C-contiguous
    rasterize_max(tris, (H, W), X0, Y0, PX, view)
    ref = _v2_rasterize_max(tris, (H, W), X0, Y0, PX, np.full((H, W), -np.inf))
    assert view.tobytes() == ref.tobytes()
    assert np.isneginf(big[:, 1::2]).all()


def test_rasterize_box_is_bit_identical_to_version_2_on_a_catalogue_mesh(tmp_path) -> None:
    import trimesh

    mesh = trimesh.load(C.write_mesh("hammer_large", tmp_path), force="mesh", process=False)
    tris = np.asarray(mesh.vertices, float)[np.asarray(mesh.faces)] * 1000.0
    tris = split_long_edges(tris, 15.0)
    verts = tris.reshape(-1, 3)
    rng = np.random.default_rng(9)
    shape = (240, 320)
    for _ in range(8):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        pos = np.array([rng.uniform(-150, 150), rng.uniform(-110, 110), rng.uniform(10, 90)])[None]
        rot = quat_to_matrix(q[None])
        t = (np.matmul(verts[None], rot.transpose(0, 2, 1)) + pos[:, None]).reshape(-1, 3, 3)
        a = rasterize_box(t, shape, -180.0, 135.0, 1.125)
        b = _v2_rasterize_box(t, shape, -180.0, 135.0, 1.125)
        assert (a is None) == (b is None)
        if a is not None:
            assert a[0] == b[0]
            assert a[1].tobytes() == b[1].tobytes()
            assert np.isfinite(a[1]).sum() > 100


def test_posed_vertices_are_bit_identical_to_version_2s_transform() -> None:
    from worker.sim.raster import posed_vertices

    rng = np.random.default_rng(3)
    verts = rng.normal(0.0, 60.0, (3000, 3))
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        p = rng.normal(0.0, 0.2, 3)
        pose = (tuple(float(x) for x in p), tuple(float(x) for x in q))  # as PyBullet returns it
        pos = np.array([pose[0]], float) * 1000.0
        rot = quat_to_matrix(np.array([pose[1]], float))
        ref = (np.matmul(verts[None, :, :], rot.transpose(0, 2, 1)) + pos[:, None, :]).reshape(-1, 3)
        assert posed_vertices(verts, pose[0], pose[1]).tobytes() == ref.tobytes()
