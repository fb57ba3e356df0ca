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


def posed_vertices(verts_mm: np.ndarray, pos_m, quat) -> np.ndarray:
    """``verts_mm: (V, 3)`` body-frame vertices (mm) at the pose ``(pos_m, quat)`` of
    ``getBasePositionAndOrientation`` (m; x, y, z, w) -> ``(V, 3)`` world-frame vertices (mm).

    The same floats as ``matmul(verts[None], quat_to_matrix([quat]).transpose(0, 2, 1)) +
    [pos] * 1000`` (simulator version 2): the rotation matrix's entries are the same expressions
    on Python floats, the product is the same ``matmul`` call, and the translation is added per
    column (an ``(V, 3) + (3,)`` broadcast runs an inner loop of length 3: several times slower).
    """
    x, y, z, w = (float(c) for c in quat)
    rot = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    out = np.matmul(verts_mm[None, :, :], rot[None].transpose(0, 2, 1))[0]
    for k in range(3):
        out[:, k] += float(pos_m[k]) * 1000.0
    return out


def rasterize_max(
    tris_mm: np.ndarray, shape: tuple[int, int], x0_mm: float, y0_mm: float, px_mm: float,
    out: np.ndarray,
) -> np.ndarray:
    """Draw triangles into ``out`` keeping the highest surface per pixel; returns ``out``.

    ``tris_mm: (T, 3, 3)`` world-frame triangle vertices in mm; only up-facing ones (normal
    z > 0) are drawn (a closed mesh's top surface is made of them). ``out: (H, W)`` is updated
    in place with ``max(out, z)`` at every pixel centre inside a triangle.

    Every pixel's value is computed with exactly the arithmetic of simulator version 2's
    rasteriser (``tests/worker/sim/test_raster.py`` keeps that version as the reference and
    checks bit-identity): the differences ``u_i - pu`` and ``v_i - pv`` are computed once per
    (triangle, column) and (triangle, row) instead of once per pixel, which gives the same floats.
    """
    h, w = shape
    t = np.asarray(tris_mm, dtype=float)
    if t.size == 0:
        return out
    # pixel-space coordinates: column u, row v (v grows downwards, as y decreases); computed
    # on 1-D views (elementwise on a (T, 3) view numpy runs an inner loop of length 3: slow)
    flat_v = t.reshape(-1, 3)
    u = ((flat_v[:, 0] - x0_mm) / px_mm - 0.5).reshape(-1, 3)
    v = ((y0_mm - flat_v[:, 1]) / px_mm - 0.5).reshape(-1, 3)
    # up-facing in world (x, y) <=> clockwise in (u, v) because v is flipped
    area = (u[:, 1] - u[:, 0]) * (v[:, 2] - v[:, 0]) - (u[:, 2] - u[:, 0]) * (v[:, 1] - v[:, 0])
    sel = np.flatnonzero(area < -1e-9)
    if len(sel) == 0:
        return out
    area = area.take(sel)
    u0, u1, u2 = u[:, 0].take(sel), u[:, 1].take(sel), u[:, 2].take(sel)
    v0, v1, v2 = v[:, 0].take(sel), v[:, 1].take(sel), v[:, 2].take(sel)
    umin, umax = np.minimum(np.minimum(u0, u1), u2), np.maximum(np.maximum(u0, u1), u2)
    vmin, vmax = np.minimum(np.minimum(v0, v1), v2), np.maximum(np.maximum(v0, v1), v2)
    # np.clip(x, lo, hi) == minimum(maximum(x, lo), hi), without clip's overhead
    cmin = np.minimum(np.maximum(np.ceil(umin), 0), w - 1).astype(np.int64)
    cmax = np.minimum(np.maximum(np.floor(umax), 0), w - 1).astype(np.int64)
    rmin = np.minimum(np.maximum(np.ceil(vmin), 0), h - 1).astype(np.int64)
    rmax = np.minimum(np.maximum(np.floor(vmax), 0), h - 1).astype(np.int64)
    bw = cmax - cmin + 1
    bh = rmax - rmin + 1
    # near-vertical slivers (projected area tiny next to their bounding box) add nothing the
    # neighbouring faces do not draw, but cost their whole box: skip them
    ok = (bw > 0) & (bh > 0) & ((np.abs(area) >= 0.1 * bw * bh) | (bw * bh <= 4))
    ok &= (umax >= 0) & (umin <= w - 1) & (vmax >= 0) & (vmin <= h - 1)
    s = np.flatnonzero(ok)
    nt = len(s)
    if nt == 0:
        return out
    bw, bh, cmin, rmin, area = bw[s], bh[s], cmin[s], rmin[s], area[s]
    u0, u1, u2, v0, v1, v2 = u0[s], u1[s], u2[s], v0[s], v1[s], v2[s]
    sel = sel[s]
    z0, z1, z2 = t[:, 0, 2].take(sel), t[:, 1, 2].take(sel), t[:, 2, 2].take(sel)
    # the rows of every triangle's box ("row pairs") and its columns ("column pairs")
    bh_start = bh.cumsum() - bh
    nr = int(bh_start[-1] + bh[-1])
    row_tri = np.arange(nt).repeat(bh)
    row_r = np.arange(nr) + (rmin - bh_start).repeat(bh)
    bw_start = bw.cumsum() - bw
    nc = int(bw_start[-1] + bw[-1])
    col_tri = np.arange(nt).repeat(bw)
    col_c = np.arange(nc) + (cmin - bw_start).repeat(bw)
    pv = row_r.astype(float)
    pu = col_c.astype(float)
    dv0, dv1, dv2 = v0.take(row_tri) - pv, v1.take(row_tri) - pv, v2.take(row_tri) - pv
    du0, du1, du2 = u0.take(col_tri) - pu, u1.take(col_tri) - pu, u2.take(col_tri) - pu
    # the pixels: every row pair times its triangle's columns (pixel p of row pair j is column
    # pair bw_start[tri] + (p - pstart[j]))
    row_bw = bw.take(row_tri)
    pstart = row_bw.cumsum() - row_bw
    npx = int(pstart[-1] + row_bw[-1])
    pix_row = np.arange(nr).repeat(row_bw)
    pix_col = np.arange(npx) + (bw_start.take(row_tri) - pstart).repeat(row_bw)
    p_du0, p_du1, p_du2 = du0.take(pix_col), du1.take(pix_col), du2.take(pix_col)
    p_dv0, p_dv1, p_dv2 = dv0.take(pix_row), dv1.take(pix_row), dv2.take(pix_row)
    a = area.take(row_tri).take(pix_row)
    # barycentric weights from edge functions (normalised by the signed area):
    # w0 = ((u1 - pu) * (v2 - pv) - (u2 - pu) * (v1 - pv)) / a, in place (same operations)
    w0 = p_du1 * p_dv2
    w0 -= np.multiply(p_du2, p_dv1, out=p_dv1)
    w0 /= a
    # w1 = ((u2 - pu) * (v0 - pv) - (u0 - pu) * (v2 - pv)) / a
    w1 = np.multiply(p_du2, p_dv0, out=p_du2)
    w1 -= np.multiply(p_du0, p_dv2, out=p_dv2)
    w1 /= a
    w2 = np.subtract(1.0, w0, out=a)  # 1 - w0 - w1
    w2 -= w1
    inside = w0 >= -1e-9
    inside &= w1 >= -1e-9
    inside &= w2 >= -1e-9
    k = np.flatnonzero(inside)
    # heights only where inside: w0 * z0 + w1 * z1 + w2 * z2
    pr = pix_row.take(k)
    zt = row_tri.take(pr)
    zz = w0.take(k) * z0.take(zt)
    zz += w1.take(k) * z1.take(zt)
    zz += w2.take(k) * z2.take(zt)
    # flat index into out: row * stride + cmin + (p - pstart[row pair]) (max is order-free)
    ow = out.shape[1]
    flat = (row_r * ow + cmin.take(row_tri) - pstart).take(pr)
    flat += k
    if out.flags.c_contiguous:
        np.maximum.at(out.reshape(-1), flat, zz)  # 1-D ufunc.at: numpy's fast path
    else:
        np.maximum.at(out, np.unravel_index(flat, out.shape), zz)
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
    # the footprint in pixel space, from the extreme coordinates: x -> (x - x0) / px - 0.5 and
    # y -> (y0 - y) / px - 0.5 are monotonic in floating point too, so these are exactly the
    # min / max of the per-vertex (u, v) (the extreme y gives the opposite extreme of v)
    xs, ys = t.reshape(-1, 3)[:, 0], t.reshape(-1, 3)[:, 1]
    umin, umax = (xs.min() - x0_mm) / px_mm - 0.5, (xs.max() - x0_mm) / px_mm - 0.5
    vmin, vmax = (y0_mm - ys.max()) / px_mm - 0.5, (y0_mm - ys.min()) / px_mm - 0.5
    c0, c1 = max(0, int(np.floor(umin))), min(w, int(np.ceil(umax)) + 1)
    r0, r1 = max(0, int(np.floor(vmin))), min(h, int(np.ceil(vmax)) + 1)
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
