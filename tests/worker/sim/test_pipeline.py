"""The grasp-detection pipeline on hand-built height maps (no physics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.errors import SearchSpaceError
from worker.sim.pipeline import DEFAULT_POINT, GraspParams, ImageGeometry, detect
from worker.sim.raster import box_triangles, rasterize_box, rasterize_max, split_long_edges

H, W, PX = 120, 160, 2.0  # a 320 x 240 mm view at 2 mm per pixel, centred on the origin


def _geo() -> ImageGeometry:
    return ImageGeometry(-W * PX / 2, H * PX / 2, PX, (0.0, 0.0), np.ones((H, W), bool))


def _block(cx: float, cy: float, lx: float, ly: float, h: float, yaw: float = 0.0) -> np.ndarray:
    """Height map (mm) of one rectangular block lying on the floor."""
    g = _geo()
    rr, cc = np.mgrid[0:H, 0:W]
    x = g.x0_mm + (cc + 0.5) * PX - cx
    y = g.y0_mm - (rr + 0.5) * PX - cy
    a = x * math.cos(yaw) + y * math.sin(yaw)
    b = -x * math.sin(yaw) + y * math.cos(yaw)
    return np.where((np.abs(a) <= lx / 2) & (np.abs(b) <= ly / 2), h, 0.0)


def _params(**kw: float) -> GraspParams:
    return GraspParams.from_point({**DEFAULT_POINT, **kw})


def test_default_point_is_the_box_centre() -> None:
    assert DEFAULT_POINT["p3"] == pytest.approx(58.0) and DEFAULT_POINT["p7"] == pytest.approx(165.0)


def test_block_gives_a_centred_grasp_across_its_short_side() -> None:
    hm = _block(20.0, -10.0, 100.0, 30.0, 25.0, yaw=0.3)
    det = detect(hm, _geo(), _params(p3=50.0, p6=30.0, p1=0.0))
    best = det.best
    assert best is not None
    assert best.top_mm == pytest.approx(25.0, abs=1.0)
    assert math.hypot(best.x_mm - 20.0, best.y_mm + 10.0) < 25.0
    # closing axis is perpendicular to the long axis (yaw 0.3 rad): 0.3 + pi/2 modulo pi
    diff = (best.yaw_rad - (0.3 + math.pi / 2) + math.pi / 2) % math.pi - math.pi / 2
    assert abs(diff) < math.radians(10)


def test_yaw_offset_turns_the_grasp() -> None:
    hm = _block(0.0, 0.0, 100.0, 30.0, 25.0)
    a = detect(hm, _geo(), _params(p3=60.0, p1=0.0)).best
    b = detect(hm, _geo(), _params(p3=60.0, p1=15.0)).best
    assert a is not None and b is not None
    d = (b.yaw_rad - a.yaw_rad + math.pi / 2) % math.pi - math.pi / 2
    assert d == pytest.approx(math.radians(15), abs=1e-6)


def test_opening_narrower_than_the_object_is_rejected() -> None:
    hm = _block(0.0, 0.0, 100.0, 40.0, 30.0)
    det = detect(hm, _geo(), _params(p3=20.0))
    assert det.best is None
    assert det.rejected and "finger collision" in det.rejected[0][2]


def test_search_radius_limits_where_peaks_are_looked_for() -> None:
    hm = _block(120.0, 60.0, 40.0, 20.0, 20.0)  # 134 mm from the centre
    assert detect(hm, _geo(), _params(p7=100.0, p3=40.0)).best is None
    assert detect(hm, _geo(), _params(p7=200.0, p3=40.0)).best is not None


def test_depth_sets_the_pad_height() -> None:
    hm = _block(0.0, 0.0, 60.0, 30.0, 40.0)
    best = detect(hm, _geo(), _params(p3=60.0, p4=12.0)).best
    assert best is not None and best.grasp_mm == pytest.approx(best.top_mm - 12.0)


def test_from_point_validates() -> None:
    with pytest.raises(SearchSpaceError):
        GraspParams.from_point({**DEFAULT_POINT, "p2": 100.0})


def test_rasteriser_draws_top_faces_only_and_keeps_the_highest() -> None:
    out = np.zeros((H, W))
    low = box_triangles(np.array([0.05, 0.05, 0.01]), np.array([0.0, 0.0, 0.01]))  # top at 20 mm
    high = box_triangles(np.array([0.01, 0.01, 0.02]), np.array([0.0, 0.0, 0.02]))  # top at 40 mm
    rasterize_max(np.concatenate([low, high]), (H, W), -W * PX / 2, H * PX / 2, PX, out)
    assert out[H // 2, W // 2] == pytest.approx(40.0)
    assert out[H // 2, W // 2 + 15] == pytest.approx(20.0)  # 30 mm off centre: only the low box
    assert out[0, 0] == 0.0
    # a downward-facing copy draws nothing
    flipped = np.concatenate([low, high])[:, ::-1, :]
    empty = rasterize_max(flipped, (H, W), -W * PX / 2, H * PX / 2, PX, np.zeros((H, W)))
    assert empty.max() == 0.0


def test_split_long_edges_keeps_the_surface() -> None:
    tri = np.array([[[0, 0, 0], [100, 0, 0], [0, 3, 0]]], float)
    parts = split_long_edges(tri, 10.0)
    edges = np.linalg.norm(parts - np.roll(parts, 1, axis=1), axis=2)
    assert edges.max() <= 10.0 + 1e-9
    area = 0.5 * np.abs(np.cross(parts[:, 1] - parts[:, 0], parts[:, 2] - parts[:, 0])[:, 2]).sum()
    assert area == pytest.approx(150.0)


def test_rasterize_box_equals_drawing_into_the_full_map() -> None:
    rng = np.random.default_rng(4)
    tris = np.concatenate([box_triangles(np.array([0.02, 0.015, 0.01]), np.array([0.03, -0.02, 0.01])),
                           box_triangles(np.array([0.005, 0.03, 0.02]), np.array([0.035, -0.01, 0.02]))])
    tris = tris + rng.normal(0.0, 0.3, size=tris.shape)  # tilted, off-grid triangles
    full = rasterize_max(tris, (H, W), -W * PX / 2, H * PX / 2, PX, np.full((H, W), -np.inf))
    (r0, r1, c0, c1), layer = rasterize_box(tris, (H, W), -W * PX / 2, H * PX / 2, PX)
    crop = np.full((H, W), -np.inf)
    crop[r0:r1, c0:c1] = layer
    assert np.array_equal(np.isfinite(full), np.isfinite(crop))
    assert np.allclose(full[np.isfinite(full)], crop[np.isfinite(crop)], atol=1e-9)
    assert (r1 - r0) * (c1 - c0) < H * W / 4  # the layer is cropped to the footprint
    far = box_triangles(np.array([0.01, 0.01, 0.01]), np.array([5.0, 0.0, 0.01]))  # outside the view
    assert rasterize_box(far, (H, W), -W * PX / 2, H * PX / 2, PX) is None


# ---------------------------------------------------------------- version 3 (detect_v3)
def test_v3_centres_the_grasp_on_the_block_and_opens_wider_than_it() -> None:
    from worker.sim.pipeline import FIT_MARGIN_MM, detect_v3

    hm = _block(20.0, -10.0, 100.0, 30.0, 25.0, yaw=0.3)
    for p3 in (16.0, 50.0, 90.0):
        best = detect_v3(hm, _geo(), _params(p3=p3, p6=30.0, p1=0.0, p9=1.0)).best
        assert best is not None
        # the cross-section at the tips is the block's 30 mm width (plus the smoothing's skirt)
        assert best.width_mm == pytest.approx(30.0, abs=6.0)
        # p3 is the least opening: a narrow one is widened to fit, a wide one kept
        assert best.opening_mm == pytest.approx(max(p3, best.width_mm + FIT_MARGIN_MM))
        # centred across the block (the fingers straddle it) and moved towards its middle
        ux, uy = math.cos(best.yaw_rad), math.sin(best.yaw_rad)
        across = (best.x_mm - 20.0) * ux + (best.y_mm + 10.0) * uy
        assert abs(across) < 2.0
        assert math.hypot(best.x_mm - 20.0, best.y_mm + 10.0) < 25.0


def test_v3_moves_at_most_the_window_radius_towards_the_centre() -> None:
    from worker.sim.pipeline import detect_v3

    # a long bar whose highest point is near one end: a raised 10 mm step at x = -45
    hm = _block(0.0, 0.0, 120.0, 30.0, 25.0) + _block(-50.0, 0.0, 20.0, 30.0, 3.0)
    small = detect_v3(hm, _geo(), _params(p3=50.0, p6=8.0, p5=30.0, p9=1.0))
    # the candidate of the step's own peak (x = -50 mm: column 54-55) stays near it: its window
    # centroid lies within p6 = 8 mm of the peak, and it moves at most 8 mm from there
    near = [c for c in small.candidates if c.peak_rc[1] < 60]
    far = detect_v3(hm, _geo(), _params(p3=50.0, p6=40.0, p5=30.0, p9=1.0)).best
    assert near and far is not None
    peak_x = -160.0 + (near[0].peak_rc[1] + 0.5) * PX
    assert abs(near[0].x_mm - peak_x) <= 2 * 8.0 + 2 * PX
    # the bar's centroid is at x ~ -4: a large window gets there from the same peak
    assert far.peak_rc[1] < 60 and abs(far.x_mm) < 15.0


def test_v3_rejects_an_object_wider_than_the_gripper() -> None:
    from worker.sim.pipeline import MAX_OPENING_MM, detect_v3

    hm = _block(0.0, 0.0, 130.0, 120.0, 25.0)  # wider than 104 mm in both directions
    det = detect_v3(hm, _geo(), _params(p3=60.0, p6=30.0, p9=1.0))
    assert det.best is None
    assert det.rejected and all("too wide" in why for _, _, why in det.rejected)
    ok = detect_v3(_block(0.0, 0.0, 130.0, MAX_OPENING_MM - 40.0, 25.0), _geo(), _params(p3=60.0, p6=30.0, p9=1.0))
    assert ok.best is not None


def test_v3_prefers_the_grasp_nearer_the_object_centre() -> None:
    from worker.sim.pipeline import CENTRE_WEIGHT, detect_v3

    hm = _block(-60.0, 0.0, 40.0, 30.0, 25.0) + _block(50.0, 0.0, 40.0, 30.0, 25.0)
    det = detect_v3(hm, _geo(), _params(p3=50.0, p6=20.0, p9=1.0))
    assert len(det.candidates) >= 2
    assert CENTRE_WEIGHT > 0
    ranks = [c.rank for c in det.candidates]
    assert ranks == sorted(ranks, reverse=True)
