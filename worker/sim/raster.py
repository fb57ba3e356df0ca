"""A top-down orthographic depth rasteriser in numpy: the height map the grasp pipeline reads.

Why not TinyRenderer for depth: it shades every pixel of every triangle's screen bounding box
(back faces and long slivers included, ~70 ns per pixel test), which cost 20-80 ms per
320x240 frame for the catalogue heaps. Here only up-facing triangles are drawn, only their
depth is computed, and the static scene (bin walls) is drawn once; a heap frame takes a few
ms. TinyRenderer is still used for the RGB picture of ``farm sim show``.

Conventions: the grid of :class:`~worker.sim.pipeline.ImageGeometry`, pixel ``(r, c)`` centred
at world ``x = x0 + (c + 0.5) px``, ``y = y0 - (r + 0.5) px`` (mm); heights in mm; a pixel no
triangle covers keeps the background value.
"""

from __future__ import annotations

import numpy as np


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """``q: (n, 4)`` quaternions (x, y, z, w) -> ``(n, 3, 3)`` rotation matrices."""
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def rasterize_max(
    tris_mm: np.ndarray, shape: tuple[int, int], x0_mm: float, y0_mm: float, px_mm: float,
    out: np.ndarray,
) -> np.ndarray:
    """Draw triangles into ``out`` keeping the highest surface per pixel; returns ``out``.

    ``tris_mm: (T, 3, 3)`` world-frame triangle vertices in mm; only up-facing ones (normal
    z > 0) are drawn (a closed mesh's top surface is made of them). ``out: (H, W)`` is updated
    in place with ``max(out, z)`` at every pixel centre inside a triangle.
    """
    h, w = shape
    t = np.asarray(tris_mm, dtype=float)
    if t.size == 0:
        return out
    # pixel-space coordinates: column u, row v (v grows downwards, as y decreases)
    u = (t[:, :, 0] - x0_mm) / px_mm - 0.5
    v = (y0_mm - t[:, :, 1]) / px_mm - 0.5
    z = t[:, :, 2]
    # up-facing in world (x, y) <=> clockwise in (u, v) because v is flipped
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
    # near-vertical slivers (projected area tiny next to their bounding box) add nothing the
    # neighbouring faces do not draw, but cost their whole box: skip them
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
    # barycentric weights from edge functions (normalised by the signed area)
    a = area[tri]
    w0 = ((u1 - pu) * (v2 - pv) - (u2 - pu) * (v1 - pv)) / a
    w1 = ((u2 - pu) * (v0 - pv) - (u0 - pu) * (v2 - pv)) / a
    w2 = 1.0 - w0 - w1
    inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
    zz = w0 * z[tri, 0] + w1 * z[tri, 1] + w2 * z[tri, 2]
    np.maximum.at(out, (rr[inside], cc[inside]), zz[inside])
    return out


def rasterize_box(
    tris_mm: np.ndarray, shape: tuple[int, int], x0_mm: float, y0_mm: float, px_mm: float,
) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
    """Draw one object's triangles into a layer cropped to their pixel footprint.

    Returns ``((r0, r1, c0, c1), layer)`` with ``layer: (r1 - r0, c1 - c0)`` (``-inf`` where
    nothing is drawn), so that ``max(full[r0:r1, c0:c1], layer)`` equals drawing ``tris_mm``
    with :func:`rasterize_max` into the full ``shape`` (to ~1e-13 mm: the sub-grid's origin is
    shifted); ``None`` when the footprint lies outside the image.
    """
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
    # the sub-grid of pixels (r0.., c0..) is the full grid shifted by (c0, r0) pixels
    layer = np.full((r1 - r0, c1 - c0), -np.inf)
    rasterize_max(t, (r1 - r0, c1 - c0), x0_mm + c0 * px_mm, y0_mm - r0 * px_mm, px_mm, layer)
    return (r0, r1, c0, c1), layer


def box_triangles(half: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """The two top triangles ``(2, 3, 3)`` of an axis-aligned box (m in, mm out)."""
    hx, hy, hz = (np.asarray(half, float) * 1000.0)
    x, y, z = np.asarray(pos, float) * 1000.0
    top = z + hz
    a, b, c, d = [x - hx, y - hy, top], [x + hx, y - hy, top], [x + hx, y + hy, top], [x - hx, y + hy, top]
    return np.array([[a, b, c], [a, c, d]], dtype=float)


def split_long_edges(tris: np.ndarray, max_len: float, max_rounds: int = 12) -> np.ndarray:
    """Bisect every triangle's longest edge until all edges are at most ``max_len``.

    ``tris: (T, 3, 3)`` -> ``(T', 3, 3)``, the same surface. Rasterising costs a triangle's
    bounding box, which for a long diagonal sliver (a hammer handle's side) is far larger than
    its area; longest-edge bisection turns slivers into small, fat triangles.
    """
    t = np.asarray(tris, dtype=float)
    for _ in range(max_rounds):
        e = np.stack([np.linalg.norm(t[:, 1] - t[:, 0], axis=1), np.linalg.norm(t[:, 2] - t[:, 1], axis=1),
                      np.linalg.norm(t[:, 0] - t[:, 2], axis=1)], axis=1)
        longest = e.argmax(axis=1)
        big = e.max(axis=1) > max_len
        if not big.any():
            break
        keep, split = t[~big], t[big]
        k = longest[big]
        # rotate each triangle so that its longest edge is (v0, v1)
        idx = (np.arange(3)[None, :] + k[:, None]) % 3
        r = np.take_along_axis(split, idx[:, :, None], axis=1)
        m = 0.5 * (r[:, 0] + r[:, 1])
        a = np.stack([r[:, 0], m, r[:, 2]], axis=1)
        b = np.stack([m, r[:, 1], r[:, 2]], axis=1)
        t = np.concatenate([keep, a, b])
    return t
