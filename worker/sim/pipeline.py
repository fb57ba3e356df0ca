"""The grasp-detection pipeline: depth (height) image + 9 parameters -> ranked grasp candidates.

Pure numpy/scipy; no PyBullet. This is the "black box" the farm tunes (our stand-in for the
paper's Kamido). Every length is in millimetres, every image is a top-down **orthographic**
height map: ``height_mm: (H, W)`` float, height above the bin floor, pixel ``(r, c)`` centred
at world ``x = x0 + (c + 0.5) px``, ``y = y0 - (r + 0.5) px`` (see :class:`ImageGeometry`).

The parameters (``docs/simulator.md`` has the full story):

====  =====================================  ======  ===========
name  meaning                                unit    default box
====  =====================================  ======  ===========
p1    yaw offset added to the grasp axis     deg     [-20, 20]
p2    grip force of each finger              N       [5, 15]
p3    finger opening before descent          mm      [16, 100]
p4    approach depth below the peak          mm      [5, 30]
p5    segmentation band below the peak       mm      [5, 30]
p6    grasp-window radius                    mm      [5, 40]
p7    search radius around the bin centre    mm      [30, 300]
p8    finger collision tolerance             mm      [5, 20]
p9    depth smoothing (Gaussian sigma)       mm      [1, 10]
====  =====================================  ======  ===========
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from shared.space import DEFAULT_SPACE, SearchSpace

#: the documented default point: the centre of the default box
DEFAULT_POINT: dict[str, float] = {
    p.name: round((p.lo + p.hi) / 2.0, 6) for p in DEFAULT_SPACE.parameters
}

#: finger geometry shared with the gripper model (mm)
FINGER_THICKNESS_MM = 8.0  # along the closing axis
FINGER_WIDTH_MM = 20.0  # across the closing axis
#: the finger pads are 2 x PAD_HALF_MM tall; p4 places their centre, the tips go lower (mm)
PAD_HALF_MM = 10.0
#: a pixel counts as "object" (not bin floor) when this far above the floor (mm)
MIN_OBJECT_HEIGHT_MM = 4.0
#: at most this many peaks are examined per image
MAX_PEAKS = 12
#: a descent stopped with the finger tips less than this below the object's top cannot grip it:
#: version 3's and 4's controller aborts it, version 4's pipeline does not propose it (mm)
MIN_PAD_OVERLAP_MM = 5.0
#: version 3: the widest the fingers open (mm; the gripper's joint limit, 2 x 52 mm)
MAX_OPENING_MM = 104.0
#: version 3: the fingers open at least this much wider than the object's cross-section at the
#: finger-tip height (mm, both sides together), whatever p3 asks
FIT_MARGIN_MM = 16.0
#: version 3: a surface counts as the object's where it rises this far above the finger tips (mm)
EDGE_TOL_MM = 2.0
#: version 3: rank penalty per mm between the grasp centre and the object's centre estimate
CENTRE_WEIGHT = 0.25
#: version 3: the object's segment (its centre estimate) is sought this far around its peak (mm)
SEGMENT_REACH_MM = 110.0


@dataclass(frozen=True)
class GraspParams:
    """The 9 parameters, validated, in their physical units (see the module table)."""

    yaw_offset_deg: float
    grip_force_n: float
    opening_mm: float
    depth_mm: float
    band_mm: float
    window_mm: float
    search_radius_mm: float
    collision_tol_mm: float
    smoothing_mm: float

    @classmethod
    def from_point(cls, point: Mapping[str, float], space: SearchSpace = DEFAULT_SPACE) -> GraspParams:
        """Validate ``point`` (all of p1..p9, inside the bounds; raises SearchSpaceError)."""
        v = space.validate_point(point)
        return cls(v["p1"], v["p2"], v["p3"], v["p4"], v["p5"], v["p6"], v["p7"], v["p8"], v["p9"])


@dataclass(frozen=True)
class ImageGeometry:
    """Where the orthographic height map lies in the world.

    ``x0_mm``/``y0_mm``: world x of the left image edge and world y of the top edge;
    ``px_mm``: pixel size; ``roi``: (H, W) bool mask of pixels inside the bin's inner walls.
    """

    x0_mm: float
    y0_mm: float
    px_mm: float
    centre_mm: tuple[float, float]
    roi: np.ndarray

    def pixel_to_world(self, r: float, c: float) -> tuple[float, float]:
        return self.x0_mm + (c + 0.5) * self.px_mm, self.y0_mm - (r + 0.5) * self.px_mm

    def world_to_pixel(self, x: float, y: float) -> tuple[float, float]:
        return (self.y0_mm - y) / self.px_mm - 0.5, (x - self.x0_mm) / self.px_mm - 0.5


@dataclass(frozen=True)
class Candidate:
    """One grasp: centre (mm, world), closing-axis yaw (rad), heights (mm above the floor)."""

    x_mm: float
    y_mm: float
    yaw_rad: float
    top_mm: float  # peak height of the segment
    grasp_mm: float  # height of the finger pads' centre (top - depth); tips are PAD_HALF_MM lower
    opening_mm: float
    clearance_mm: float  # how far the finger footprints lie below the collision limit
    flatness_mm: float  # sd of the smoothed height in the grasp window
    rank: float
    peak_rc: tuple[int, int]
    #: version 3: the object's cross-section along the closing axis at the finger-tip height (mm)
    width_mm: float | None = None


@dataclass(frozen=True)
class Detection:
    """What the pipeline saw: the smoothed map and the ranked candidates (best first).

    ``rejected``: (x_mm, y_mm, reason) of peaks that did not make a candidate.
    """

    smoothed_mm: np.ndarray
    candidates: tuple[Candidate, ...]
    rejected: tuple[tuple[float, float, str], ...]

    @property
    def best(self) -> Candidate | None:
        return self.candidates[0] if self.candidates else None


def _finger_footprint_max(
    height: np.ndarray, geo: ImageGeometry, cx: float, cy: float, yaw: float, offset_mm: float
) -> float:
    """Highest surface (mm) under a finger rectangle centred ``offset_mm`` along the closing axis."""
    ux, uy = math.cos(yaw), math.sin(yaw)  # closing axis
    vx, vy = -uy, ux  # across
    fx, fy = cx + ux * offset_mm, cy + uy * offset_mm
    half_t, half_w = FINGER_THICKNESS_MM / 2.0, FINGER_WIDTH_MM / 2.0
    reach = math.hypot(half_t, half_w)
    r0, c0 = geo.world_to_pixel(fx, fy)
    rad = reach / geo.px_mm + 1
    h, w = height.shape
    rlo, rhi = max(0, int(r0 - rad)), min(h, int(r0 + rad) + 2)
    clo, chi = max(0, int(c0 - rad)), min(w, int(c0 + rad) + 2)
    if rlo >= rhi or clo >= chi:  # the finger is outside the image: outside the bin, blocked
        return math.inf
    # pixel-centre coordinates as a row (x) and a column (y); broadcasting gives every pixel of
    # the box the same arithmetic as full (rows, cols) grids would
    wx = geo.x0_mm + (np.arange(clo, chi)[None, :] + 0.5) * geo.px_mm - fx
    wy = geo.y0_mm - (np.arange(rlo, rhi)[:, None] + 0.5) * geo.px_mm - fy
    a = wx * ux + wy * uy
    b = wx * vx + wy * vy
    inside = (np.abs(a) <= half_t) & (np.abs(b) <= half_w)
    if not inside.any():
        return math.inf
    return float(height[rlo:rhi, clo:chi][inside].max())


#: per image grid (x0, y0, px, centre, h, w): pixel-centre world x, y and distance from the
#: centre, ``(H, W)`` each (mm); a handful of entries (one per camera), computed once
_GRIDS: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _grid(geo: ImageGeometry, h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(xw, yw, dist_c)`` of the pixel centres of an ``(h, w)`` image on ``geo``'s grid."""
    key = (geo.x0_mm, geo.y0_mm, geo.px_mm, geo.centre_mm, h, w)
    hit = _GRIDS.get(key)
    if hit is None:
        rr, cc = np.mgrid[0:h, 0:w]
        xw = geo.x0_mm + (cc + 0.5) * geo.px_mm
        yw = geo.y0_mm - (rr + 0.5) * geo.px_mm
        dist_c = np.hypot(xw - geo.centre_mm[0], yw - geo.centre_mm[1])
        for arr in (xw, yw, dist_c):
            arr.flags.writeable = False
        if len(_GRIDS) >= 8:
            _GRIDS.clear()
        hit = _GRIDS[key] = (xw, yw, dist_c)
    return hit


def _peaks(height_mm: np.ndarray, geo: ImageGeometry, params: GraspParams) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Steps 1-2 of both pipeline versions: the map smoothed with sigma ``p9`` and its peaks
    ``(row, col)``, highest first: the maxima of a square window of half-side ``p6`` (outside-ROI
    pixels count, so a peak beside a wall is a peak), inside the bin, within ``p7`` of the
    centre, above ``MIN_OBJECT_HEIGHT_MM``; one per window radius, at most ``MAX_PEAKS``."""
    px = geo.px_mm
    smoothed = ndimage.gaussian_filter(height_mm, sigma=params.smoothing_mm / px, mode="nearest")
    h, w = smoothed.shape
    _, _, dist_c = _grid(geo, h, w)
    search = geo.roi & (dist_c <= params.search_radius_mm) & (smoothed > MIN_OBJECT_HEIGHT_MM)
    win_px = params.window_mm / px
    local_max = ndimage.maximum_filter(smoothed, size=2 * int(round(win_px)) + 1, mode="nearest")
    peaks = np.argwhere(search & (smoothed >= local_max))
    if len(peaks) == 0:
        return smoothed, []
    order = np.lexsort((peaks[:, 1], peaks[:, 0], -smoothed[peaks[:, 0], peaks[:, 1]]))
    peaks = peaks[order]
    # drop plateau duplicates: keep a peak only if no kept peak lies within the window radius
    kept: list[tuple[int, int]] = []
    for r, c in peaks:
        if all((r - kr) ** 2 + (c - kc) ** 2 > win_px * win_px for kr, kc in kept):
            kept.append((int(r), int(c)))
        if len(kept) >= MAX_PEAKS:
            break
    return smoothed, kept


def _pixel_frame(smoothed: np.ndarray, geo: ImageGeometry, params: GraspParams) -> tuple[np.ndarray, np.ndarray, float]:
    """The pixel centres' world x and y ``(H, W)`` (mm) of ``smoothed``'s grid and the grasp
    window's radius in pixels (``p6``)."""
    h, w = smoothed.shape
    xw, yw, _ = _grid(geo, h, w)
    return xw, yw, params.window_mm / geo.px_mm


def _segment(smoothed: np.ndarray, r: int, c: int, reach_px: float, win_px: float, band_mm: float):
    """Step 3 of both pipeline versions around peak ``(r, c)``: ``((r0, r1, c0, c1), sub, seg,
    win)`` — the crop of ``reach_px`` around the peak, the smoothed map there, the peak's segment
    in it (connected pixels within ``band_mm`` below the peak and above the floor threshold) and
    the grasp window (the segment's pixels within ``win_px`` of the peak)."""
    h, w = smoothed.shape
    top = smoothed[r, c]
    r0, r1 = max(0, int(r - reach_px) - 1), min(h, int(r + reach_px) + 2)
    c0, c1 = max(0, int(c - reach_px) - 1), min(w, int(c + reach_px) + 2)
    sub = smoothed[r0:r1, c0:c1]
    labels, _ = ndimage.label((sub >= float(top) - band_mm) & (sub > MIN_OBJECT_HEIGHT_MM))
    seg = labels == labels[r - r0, c - c0]
    d2 = (np.arange(r0, r1)[:, None] - r) ** 2 + (np.arange(c0, c1)[None, :] - c) ** 2
    return (r0, r1, c0, c1), sub, seg, seg & (d2 <= win_px * win_px)


def _peak_window(smoothed: np.ndarray, geo: ImageGeometry, xw: np.ndarray, yw: np.ndarray, r: int, c: int,
                 reach_px: float, win_px: float, params: GraspParams, rejected: list):
    """Steps 3-4 of every pipeline version for peak ``(r, c)``: ``(crop, sub, seg, win, (cx, cy,
    yaw))`` (:func:`_segment`, :func:`_window_axis`), or None with the peak added to
    ``rejected`` when its grasp window is too small."""
    crop, sub, seg, win = _segment(smoothed, r, c, reach_px, win_px, params.band_mm)
    r0, r1, c0, c1 = crop
    axis = _window_axis(xw[r0:r1, c0:c1][win], yw[r0:r1, c0:c1][win], params)
    if axis is None:
        rejected.append((*geo.pixel_to_world(r, c), "window too small"))
        return None
    return crop, sub, seg, win, axis


def _window_axis(px_x: np.ndarray, px_y: np.ndarray, params: GraspParams) -> tuple[float, float, float] | None:
    """Step 4 of both pipeline versions, from the grasp window's pixel centres (mm, world):
    ``(cx, cy, yaw)`` — its centroid and the closing axis (across its principal axis, turned by
    ``p1``, in [-pi/2, pi/2)); None for fewer than 4 pixels."""
    if len(px_x) < 4:
        return None
    cx, cy = float(px_x.mean()), float(px_y.mean())
    cov = np.cov(np.vstack([px_x - cx, px_y - cy]))
    _, evecs = np.linalg.eigh(cov)
    major = evecs[:, 1]
    yaw = math.atan2(major[1], major[0]) + math.pi / 2.0 + math.radians(params.yaw_offset_deg)
    yaw = (yaw + math.pi / 2.0) % math.pi - math.pi / 2.0  # a parallel jaw is symmetric
    return cx, cy, yaw


def detect(height_mm: np.ndarray, geo: ImageGeometry, params: GraspParams) -> Detection:
    """Find, check and rank grasp candidates in ``height_mm`` ((H, W) mm above the bin floor).

    1. smooth with a Gaussian of sigma ``p9``;
    2. peaks: pixels that are the maximum within a square of half-side ``p6`` (the grasp window),
       inside the bin and within ``p7`` of the bin centre, higher than 4 mm;
    3. segment each peak: the connected region within ``p5`` below the peak;
    4. grasp window = segment pixels within ``p6`` of the peak: its centroid is the grasp
       centre, its principal (major) axis the object axis; fingers close across it, turned by
       ``p1`` degrees;
    5. the finger pads' centre goes ``p4`` below the peak (tips ``PAD_HALF_MM`` lower, at least
       2 mm above the floor); reject the grasp when the raw surface under either finger
       footprint (opening ``p3``) rises above the finger-tip height + ``p8``;
    6. rank by peak height + 0.5 x clearance (capped at 20 mm) - window roughness (sd).
    """
    smoothed, kept = _peaks(height_mm, geo, params)
    if not kept:
        return Detection(smoothed, (), ())
    xw, yw, win_px = _pixel_frame(smoothed, geo, params)

    cands: list[Candidate] = []
    rejected: list[tuple[float, float, str]] = []
    for r, c in kept:
        top = float(smoothed[r, c])
        # the band is only needed around the peak
        found = _peak_window(smoothed, geo, xw, yw, r, c, win_px, win_px, params, rejected)
        if found is None:
            continue
        _, sub, _, win, (cx, cy, yaw) = found
        grasp = top - params.depth_mm
        tip = max(grasp - PAD_HALF_MM, 2.0)
        limit = tip + params.collision_tol_mm
        off = params.opening_mm / 2.0 + FINGER_THICKNESS_MM / 2.0
        f1 = _finger_footprint_max(height_mm, geo, cx, cy, yaw, off)
        f2 = _finger_footprint_max(height_mm, geo, cx, cy, yaw, -off)
        foot = max(f1, f2)
        if foot > limit:
            rejected.append((cx, cy, f"finger collision ({foot:.0f} mm > {limit:.0f} mm)"))
            continue
        clearance = limit - foot
        flat = float(sub[win].std())
        rank = top + 0.5 * min(clearance, 20.0) - flat
        cands.append(Candidate(cx, cy, yaw, top, grasp, params.opening_mm, clearance, flat, rank, (r, c)))
    cands.sort(key=lambda k: (-k.rank, k.peak_rc))
    return Detection(smoothed, tuple(cands), tuple(rejected))


def _cross_section(smoothed: np.ndarray, geo: ImageGeometry, cx: float, cy: float, yaw: float,
                   level_mm: float) -> tuple[float, float] | None:
    """How far the surface stays above ``level_mm`` from ``(cx, cy)`` along the closing axis
    (``yaw``), on each side: ``(minus_mm, plus_mm)``; None when the surface at the centre is
    not above it. A side that never drops below the level within the gripper's reach (or
    leaves the image) reads ``inf``."""
    ux, uy = math.cos(yaw), math.sin(yaw)
    step = 0.5 * geo.px_mm
    s = np.arange(0.0, MAX_OPENING_MM / 2.0 + FINGER_THICKNESS_MM, step)
    h, w = smoothed.shape
    out = []
    for sign in (-1.0, 1.0):
        r, c = geo.world_to_pixel(cx + sign * ux * s, cy + sign * uy * s)
        ri, ci = np.rint(r).astype(np.int64), np.rint(c).astype(np.int64)
        inside = (ri >= 0) & (ri < h) & (ci >= 0) & (ci < w)
        z = np.full(len(s), math.inf)
        z[inside] = smoothed[ri[inside], ci[inside]]
        above = z > level_mm
        if not above[0]:
            return None
        below = np.flatnonzero(~above)
        out.append(float(s[below[0]]) if len(below) else math.inf)
    return out[0], out[1]


def _fit(height_mm: np.ndarray, geo: ImageGeometry, cx: float, cy: float, yaw: float,
         section: tuple[float, float], least_opening: float, limit: float) -> tuple[float, float, float, float, float] | str:
    """Steps 5-6 of versions 3 and 4 for a grasp at ``(cx, cy)`` closing along ``yaw`` on a
    cross-section ``(minus, plus)``: centre the fingers on it, open them to
    ``max(least_opening, width + FIT_MARGIN_MM)`` and check the raw surface under both finger
    footprints against ``limit`` (mm). ``(cx, cy, width, opening, clearance)`` or why not."""
    minus, plus = section
    width = minus + plus
    if not math.isfinite(width) or width + FIT_MARGIN_MM > MAX_OPENING_MM:
        return (f"too wide for the gripper at the grasp height ({width:.0f} mm + "
                f"{FIT_MARGIN_MM:.0f} mm margin > {MAX_OPENING_MM:.0f} mm)")
    shift = (plus - minus) / 2.0  # centre the fingers on the cross-section
    cx, cy = cx + shift * math.cos(yaw), cy + shift * math.sin(yaw)
    opening = max(least_opening, width + FIT_MARGIN_MM)
    off = opening / 2.0 + FINGER_THICKNESS_MM / 2.0
    foot = max(_finger_footprint_max(height_mm, geo, cx, cy, yaw, off),
               _finger_footprint_max(height_mm, geo, cx, cy, yaw, -off))
    if foot > limit:
        return f"finger collision ({foot:.0f} mm > {limit:.0f} mm)"
    return cx, cy, width, opening, limit - foot


def detect_v3(height_mm: np.ndarray, geo: ImageGeometry, params: GraspParams) -> Detection:
    """Simulator version 3's pipeline: steps 1-4 as :func:`detect` (smooth with ``p9``; peaks in
    windows of ``p6`` within ``p7``; segment within ``p5`` below the peak; the grasp window's
    centroid and principal axis, the closing axis turned by ``p1``), then a grasp that fits:

    5. the finger pads' centre goes ``p4`` below the peak, the tips ``PAD_HALF_MM`` lower (at
       least 2 mm above the floor); the object's **cross-section** along the closing axis at
       the tip height (where the smoothed surface stays above the tips) gives its width there
       and the grasp is **centred** on it, after moving towards the centroid of the peak's
       segment (within ``p5`` below the peak, up to ``SEGMENT_REACH_MM`` away) by at most ``p6``
       where there is a surface to grasp there; the fingers open to ``max(p3, width + FIT_MARGIN_MM)``
       and a grasp that needs more than the gripper's ``MAX_OPENING_MM`` is rejected ("too wide");
    6. reject it when the raw surface under either finger footprint rises above the tip height +
       ``p8`` (a neighbour in the way);
    7. rank by peak height + 0.5 x clearance (capped at 20 mm) - window roughness (sd) -
       ``CENTRE_WEIGHT`` x the distance from the grasp centre to that centroid: grasps near the
       object's centre of mass hold better.
    """
    smoothed, kept = _peaks(height_mm, geo, params)
    if not kept:
        return Detection(smoothed, (), ())
    xw, yw, win_px = _pixel_frame(smoothed, geo, params)
    reach_px = max(win_px, SEGMENT_REACH_MM / geo.px_mm)

    cands: list[Candidate] = []
    rejected: list[tuple[float, float, str]] = []
    for r, c in kept:
        top = float(smoothed[r, c])
        found = _peak_window(smoothed, geo, xw, yw, r, c, reach_px, win_px, params, rejected)
        if found is None:
            continue
        (r0, r1, c0, c1), sub, seg, win, (cx, cy, yaw) = found
        grasp = top - params.depth_mm
        tip = max(grasp - PAD_HALF_MM, 2.0)
        # move towards the segment's centroid (the object's centre of mass, as seen from above,
        # for an object of one density), by at most the window radius p6, unless no surface
        # is there to grasp (a bent or hollow object)
        seg_x, seg_y = xw[r0:r1, c0:c1][seg], yw[r0:r1, c0:c1][seg]
        gx, gy = float(seg_x.mean()), float(seg_y.mean())
        dx, dy = gx - cx, gy - cy
        dist = math.hypot(dx, dy)
        if dist > params.window_mm:
            dx, dy = dx * params.window_mm / dist, dy * params.window_mm / dist
        section = _cross_section(smoothed, geo, cx + dx, cy + dy, yaw, tip + EDGE_TOL_MM)
        if section is not None:
            cx, cy = cx + dx, cy + dy
        else:
            section = _cross_section(smoothed, geo, cx, cy, yaw, tip + EDGE_TOL_MM)
        if section is None:
            rejected.append((cx, cy, f"no surface above the finger tips ({tip:.0f} mm) at the grasp centre"))
            continue
        fit = _fit(height_mm, geo, cx, cy, yaw, section, params.opening_mm, tip + params.collision_tol_mm)
        if isinstance(fit, str):
            rejected.append((cx, cy, fit))
            continue
        cx, cy, width, opening, clearance = fit
        flat = float(sub[win].std())
        off_centre = math.hypot(cx - gx, cy - gy)
        rank = top + 0.5 * min(clearance, 20.0) - flat - CENTRE_WEIGHT * off_centre
        cands.append(Candidate(cx, cy, yaw, top, grasp, opening, clearance, flat, rank, (r, c), width))
    cands.sort(key=lambda k: (-k.rank, k.peak_rc))
    return Detection(smoothed, tuple(cands), tuple(rejected))


#: version 4: the Gaussian (pixels) of the map the grasp's heights and cross-sections are read
#: from: enough to quiet the depth noise, too little to round off a small part
LIGHT_SIGMA_PX = 1.0
#: version 4: rank penalty of a grasp along the window's principal axis (the second choice)
ALT_AXIS_PENALTY = 1.0
#: version 4: rank penalty per mm of the cross-section the fingers close on: the narrower of two
#: grasps is the likelier to hold one object (not two touching ones) and to stay antipodal
WIDTH_WEIGHT = 0.1


def _outer_section(light: np.ndarray, geo: ImageGeometry, cx: float, cy: float, yaw: float, level_mm: float,
                   seg: np.ndarray, origin: tuple[int, int]) -> tuple[float, float] | None:
    """The object's outer extent along the closing axis through ``(cx, cy)`` when there is no
    surface at the centre itself (a ring, a nut, a bent part): from the outermost points of the
    line that lie in the peak's segment ``seg`` (a crop of the image at ``origin``), outwards
    while the surface stays above ``level_mm``; ``(minus_mm, plus_mm)`` from the centre, or None
    when the line meets the segment on one side only."""
    ux, uy = math.cos(yaw), math.sin(yaw)
    step = 0.5 * geo.px_mm
    s = np.arange(-(MAX_OPENING_MM / 2.0 + FINGER_THICKNESS_MM), MAX_OPENING_MM / 2.0 + FINGER_THICKNESS_MM, step)
    r, c = geo.world_to_pixel(cx + ux * s, cy + uy * s)
    ri, ci = np.rint(r).astype(np.int64), np.rint(c).astype(np.int64)
    h, w = light.shape
    inside = (ri >= 0) & (ri < h) & (ci >= 0) & (ci < w)
    z = np.full(len(s), math.inf)
    z[inside] = light[ri[inside], ci[inside]]
    sr, sc = ri - origin[0], ci - origin[1]
    in_crop = inside & (sr >= 0) & (sr < seg.shape[0]) & (sc >= 0) & (sc < seg.shape[1])
    on_seg = np.zeros(len(s), bool)
    on_seg[in_crop] = seg[sr[in_crop], sc[in_crop]]
    hits = np.flatnonzero(on_seg & (z > level_mm))
    if len(hits) == 0 or s[hits[0]] >= 0 or s[hits[-1]] <= 0:
        return None
    lo, hi = hits[0], hits[-1]
    while lo > 0 and z[lo - 1] > level_mm:
        lo -= 1
    while hi < len(s) - 1 and z[hi + 1] > level_mm:
        hi += 1
    if lo == 0 or hi == len(s) - 1:
        return math.inf, math.inf
    return float(-s[lo]), float(s[hi])


def detect_v4(height_mm: np.ndarray, geo: ImageGeometry, params: GraspParams) -> Detection:
    """Simulator version 4's pipeline: steps 1-4 as :func:`detect` (smooth with ``p9``; peaks in
    windows of ``p6`` within ``p7``; segment within ``p5`` below the peak; the grasp window's
    centroid and principal axis, the closing axis turned by ``p1``), then for each peak up to two
    grasps that fit, one closing across the window's principal axis and one along it:

    5. heights come from the map lightly smoothed (``LIGHT_SIGMA_PX``), so that ``p9`` shapes
       what is found but not how high the object is: the top is the window's highest point, the
       finger pads' centre goes ``p4`` below it, the tips ``PAD_HALF_MM`` lower (at least 2 mm
       above the floor);
    6. the grasp is centred on the object's **centre of mass as seen from above**: the
       height-weighted centroid of the peak's segment (a solid object lying on the heap weighs
       where it is thick: a hammer's head, not its handle), where the surface there rises above
       the tips; else on the window's centroid; else (a ring's or a nut's hole) across the
       segment's outer faces (:func:`_outer_section`); the fingers are centred on the
       cross-section at the tips' height and open to ``max(p3, width + FIT_MARGIN_MM)``; more
       than ``MAX_OPENING_MM`` is "too wide";
    7. rejected when the raw surface under either finger footprint rises above the tips + ``p8``,
       or above the object's top - ``MIN_PAD_OVERLAP_MM``: there the descent would stop too high
       to grip (the controller aborts such a descent);
    8. rank as version 3 (peak height + 0.5 x clearance capped at 20 mm - window roughness -
       ``CENTRE_WEIGHT`` x the distance to the centre estimate) - ``WIDTH_WEIGHT`` x the width
       the fingers close on - ``ALT_AXIS_PENALTY`` for the grasp along the principal axis.
    """
    smoothed, kept = _peaks(height_mm, geo, params)
    if not kept:
        return Detection(smoothed, (), ())
    xw, yw, win_px = _pixel_frame(smoothed, geo, params)
    reach_px = max(win_px, SEGMENT_REACH_MM / geo.px_mm)
    light = ndimage.gaussian_filter(height_mm, sigma=LIGHT_SIGMA_PX, mode="nearest")
    cands: list[Candidate] = []
    rejected: list[tuple[float, float, str]] = []
    for r, c in kept:
        found = _peak_window(smoothed, geo, xw, yw, r, c, reach_px, win_px, params, rejected)
        if found is None:
            continue
        (r0, r1, c0, c1), sub, seg, win, (wx, wy, yaw0) = found
        lsub = light[r0:r1, c0:c1]
        top = float(lsub[win].max())
        grasp = top - params.depth_mm
        tip = max(grasp - PAD_HALF_MM, 2.0)
        wts = np.maximum(lsub[seg], 0.0)
        gx = float((xw[r0:r1, c0:c1][seg] * wts).sum() / wts.sum())
        gy = float((yw[r0:r1, c0:c1][seg] * wts).sum() / wts.sum())
        for k, yaw in enumerate((yaw0, (yaw0 + math.pi) % math.pi - math.pi / 2.0)):
            cx, cy = gx, gy
            section = _cross_section(light, geo, cx, cy, yaw, tip + EDGE_TOL_MM)
            if section is None:
                cx, cy = wx, wy
                section = _cross_section(light, geo, cx, cy, yaw, tip + EDGE_TOL_MM)
            if section is None:  # a hole or a bend at the centre: close on the outer faces
                section = _outer_section(light, geo, gx, gy, yaw, tip + EDGE_TOL_MM, seg, (r0, c0))
                cx, cy = gx, gy
            if section is None:
                rejected.append((cx, cy, f"no surface above the finger tips ({tip:.0f} mm) at the grasp centre"))
                continue
            fit = _fit(height_mm, geo, cx, cy, yaw, section, params.opening_mm,
                       min(tip + params.collision_tol_mm, top - MIN_PAD_OVERLAP_MM))
            if isinstance(fit, str):
                rejected.append((cx, cy, fit))
                continue
            cx, cy, width, opening, clearance = fit
            flat = float(sub[win].std())
            off_centre = math.hypot(cx - gx, cy - gy)
            rank = (top + 0.5 * min(clearance, 20.0) - flat - CENTRE_WEIGHT * off_centre - WIDTH_WEIGHT * width
                    - k * ALT_AXIS_PENALTY)
            cands.append(Candidate(cx, cy, yaw, top, grasp, opening, clearance, flat, rank, (r, c), width))
    cands.sort(key=lambda k: (-k.rank, k.peak_rc))
    return Detection(smoothed, tuple(cands), tuple(rejected))
