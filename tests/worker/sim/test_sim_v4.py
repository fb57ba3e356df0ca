"""Simulator version 4: its pipeline on hand-built height maps, its gripper and its rotational
slip in real PyBullet (DIRECT), each against version 3 on the same scene."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from shared.evaluation import SimSettings
from shared.objects import ObjectSpec
from tests.worker.sim.test_pipeline import PX, W, _block, _geo, _params
from worker.sim.pipeline import FIT_MARGIN_MM, MIN_PAD_OVERLAP_MM, detect_v3, detect_v4


def _ring(cx: float, cy: float, outer: float, inner: float, h: float) -> np.ndarray:
    g = _geo()
    rr, cc = np.mgrid[0:_geo().roi.shape[0], 0:W]
    d = np.hypot(g.x0_mm + (cc + 0.5) * PX - cx, g.y0_mm - (rr + 0.5) * PX - cy)
    return np.where((d <= outer / 2) & (d >= inner / 2), h, 0.0)


# ---------------------------------------------------------------- the pipeline
def test_v4_grasps_a_part_where_its_mass_is_not_where_its_outline_centre_is() -> None:
    # a handle (x -60..30, 20 mm tall) and a head (x 30..60, 40 mm tall, as wide as the handle)
    hm = np.maximum(_block(-15.0, 0.0, 90.0, 24.0, 20.0), _block(45.0, 0.0, 30.0, 24.0, 40.0))
    seg = hm > 0
    g = _geo()
    xs = g.x0_mm + (np.nonzero(seg)[1] + 0.5) * PX
    outline_x = xs.mean()  # 0 mm
    mass_x = (xs * hm[seg]).sum() / hm[seg].sum()  # the height-weighted centroid, 9 mm nearer the head
    det = detect_v4(hm, g, _params(p3=40.0, p5=30.0, p6=10.0, p9=1.0, p4=25.0))
    assert det.best is not None
    assert abs(det.best.x_mm - mass_x) < 4.0 < abs(det.best.x_mm - outline_x)
    # version 3 from the same peak moves at most p6 = 10 mm towards the outline's centre
    v3 = detect_v3(hm, g, _params(p3=40.0, p5=30.0, p6=10.0, p9=1.0, p4=25.0)).best
    assert v3 is not None and v3.x_mm > 25.0


def test_v4_closes_a_ring_on_its_outer_faces() -> None:
    hm = _ring(10.0, -20.0, 44.0, 24.0, 12.0)
    params = _params(p3=30.0, p4=8.0, p5=10.0, p6=30.0, p9=1.0)
    det = detect_v4(hm, _geo(), params)
    # every peak's window centroid lies on the rim, so some grasps close across the rim; the one
    # centred on the hole closes on the outer faces: the ring's 44 mm
    outer = [c for c in det.candidates if math.hypot(c.x_mm - 10.0, c.y_mm + 20.0) < 3.0]
    assert outer, [(round(c.x_mm), round(c.y_mm), c.width_mm) for c in det.candidates]
    assert outer[0].width_mm == pytest.approx(44.0, abs=4.0)
    assert outer[0].opening_mm >= outer[0].width_mm + FIT_MARGIN_MM


def test_v4_does_not_propose_a_grasp_whose_fingers_would_land_too_high() -> None:
    # a 20 mm block walled in by 17 mm neighbours on all four sides: the fingers (8 mm thick, next
    # to the block) would stand on them, 3 mm below its top: too high to grip it
    hm = _block(0.0, 0.0, 40.0, 30.0, 20.0)
    for x, y, lx, ly in ((-40.0, 0.0, 24.0, 90.0), (40.0, 0.0, 24.0, 90.0), (0.0, 35.0, 90.0, 24.0),
                         (0.0, -35.0, 90.0, 24.0)):
        hm = np.maximum(hm, _block(x, y, lx, ly, 17.0))
    params = _params(p3=16.0, p4=10.0, p5=5.0, p6=10.0, p8=20.0, p9=1.0, p7=30.0)
    v3 = detect_v3(hm, _geo(), params)
    assert v3.best is not None  # version 3 sends the fingers down onto the neighbours
    v4 = detect_v4(hm, _geo(), params)
    assert v4.best is None
    assert any(f"> {20 - MIN_PAD_OVERLAP_MM:.0f} mm" in why for _, _, why in v4.rejected), v4.rejected


def test_v4_offers_the_grasp_along_the_other_axis_when_the_first_is_blocked() -> None:
    # a 60 x 34 mm block (its highest point in its middle); a tall neighbour where the fingers
    # closing across its long axis go
    hm = np.maximum(_block(0.0, 0.0, 60.0, 34.0, 20.0) + _block(0.0, 0.0, 6.0, 6.0, 1.0),
                    _block(0.0, 42.0, 60.0, 24.0, 40.0))
    params = _params(p1=0.0, p3=16.0, p4=10.0, p5=5.0, p6=30.0, p8=10.0, p9=1.0, p7=30.0)

    def on_block(det):
        return [c for c in det.candidates if abs(c.y_mm) < 5.0 and abs(c.x_mm) < 5.0]

    assert not on_block(detect_v3(hm, _geo(), params))
    got = on_block(detect_v4(hm, _geo(), params))
    assert got, detect_v4(hm, _geo(), params).rejected
    assert abs(math.cos(got[0].yaw_rad)) > 0.99  # closing along x, clear of the neighbour
    assert got[0].width_mm == pytest.approx(60.0, abs=8.0)  # plus the light smoothing's skirt


def test_v4_reads_heights_from_the_lightly_smoothed_map() -> None:
    # a 16 mm dowel: heavy smoothing (p9 = 10 mm) flattens it to half its height in version 3's
    # map; version 4 still finds its top, so p4 places the pads on it
    hm = _block(0.0, 0.0, 100.0, 16.0, 16.0)
    params = _params(p3=40.0, p4=6.0, p5=10.0, p6=20.0, p9=10.0)
    v3, v4 = detect_v3(hm, _geo(), params).best, detect_v4(hm, _geo(), params).best
    assert v4 is not None and v4.top_mm == pytest.approx(16.0, abs=1.0)
    assert v3 is None or v3.top_mm < 12.0


# ---------------------------------------------------------------- the gripper and the hold
@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BOFARM_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def _lone(tmp_path: Path, extents: tuple[float, float, float], mass: float, version: int, attempts: int = 1):
    """A one-object bin of a box of ``extents`` (m) under ``version``'s settings."""
    from worker.sim.evaluate import BinPickingSim

    mesh = tmp_path / f"box{version}.obj"
    trimesh.creation.box(extents).export(mesh)
    spec = ObjectSpec(name="box", mass_kg=mass, friction=0.8, mesh_sha256=hashlib.sha256(mesh.read_bytes()).hexdigest())
    return BinPickingSim(spec, mesh, SimSettings(sim_version=version, n_instances=1, attempts=attempts), seed=3)


def _place(sim, x: float, y: float, z: float, yaw: float = 0.0) -> None:
    w = sim.world
    w.client.resetBasePositionAndOrientation(w.bodies[0], [x, y, z], w.client.getQuaternionFromEuler([0, 0, yaw]))
    w.settle(max_time=1.0, wake=True)


@pytest.mark.parametrize("version", [3, 4])
def test_v4_fingers_reach_a_part_beside_a_wall(tmp_path: Path, version: int) -> None:
    from worker.sim.grasp import execute_grasp
    from worker.sim.pipeline import Candidate
    from worker.sim.world import BIN_HALF_X

    with _lone(tmp_path, (0.03, 0.03, 0.02), 0.05, version) as sim:
        x = BIN_HALF_X - 0.04  # 40 mm from the wall: the 140 mm palm overhangs it by 30 mm
        _place(sim, x, 0.0, 0.012)
        cand = Candidate(x * 1000, 0.0, 0.0, 20.0, 12.0, 50.0, 10.0, 0.0, 0.0, (0, 0), 30.0)
        res = execute_grasp(sim.world, [cand], 10.0, sim.world.friction_with_fingers(), pivot=version >= 4)
    if version == 3:  # the palm lands on the wall's top before the fingers reach the part
        assert res.status == "missed" and "landed on something" in res.reason
    else:
        assert res.status == "delivered", res.reason


@pytest.mark.parametrize("version", [3, 4])
def test_v4_a_torsion_overload_turns_the_part_in_the_fingers(tmp_path: Path, version: int) -> None:
    """A 200 mm bar gripped 70 mm from its middle: friction carries its weight (2 mu F = 16 N
    against 3.7 N) but not the torque (0.25 kg x 12.3 m/s^2 x 0.07 m = 0.22 N m against
    mu N x 8 mm = 0.13 N m). Version 3 drops it; version 4 lets it swing in the fingers, under
    the friction torque, until it hangs, and delivers it."""
    from worker.sim.grasp import execute_grasp
    from worker.sim.pipeline import Candidate

    with _lone(tmp_path, (0.2, 0.024, 0.024), 0.25, version) as sim:
        _place(sim, 0.0, 0.0, 0.013)
        cand = Candidate(70.0, 0.0, math.pi / 2, 24.0, 12.0, 50.0, 10.0, 0.0, 0.0, (0, 0), 24.0)
        w = sim.world
        res = execute_grasp(w, [cand], 10.0, w.friction_with_fingers(), pivot=version >= 4)
        _, q = w.client.getBasePositionAndOrientation(w.bodies[0])
        tilt = math.degrees(math.acos(min(1.0, abs(np.asarray(w.client.getMatrixFromQuaternion(q))[6]))))
    if version == 3:
        assert res.status in ("missed", "dropped") and "slipped" in res.reason
    else:
        assert res.status == "delivered", res.reason
        # the bar's long axis (body x) turned from horizontal towards hanging (90 degrees)
        assert tilt < 45.0, tilt  # angle between the bar's axis and the vertical

