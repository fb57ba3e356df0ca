"""Simulator version 5: the servo gripper's close (fast to the seen width, slow the last
millimetres, a force-controlled squeeze of exactly p2) and a bin sized to the part, each against
version 4 on the same PyBullet scene (DIRECT)."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import pytest
import trimesh

from shared.evaluation import SimSettings
from shared.objects import ObjectSpec


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BOFARM_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def _sim(tmp_path: Path, extents: tuple[float, float, float], mass: float, version: int, n: int = 1,
         friction: float = 0.8):
    """A bin of ``n`` boxes of ``extents`` (m) under ``version``'s settings."""
    from worker.sim.evaluate import BinPickingSim

    mesh = tmp_path / f"box{version}-{n}.obj"
    trimesh.creation.box(extents).export(mesh)
    spec = ObjectSpec(name="box", mass_kg=mass, friction=friction,
                      mesh_sha256=hashlib.sha256(mesh.read_bytes()).hexdigest())
    return BinPickingSim(spec, mesh, SimSettings(sim_version=version, n_instances=n, attempts=1), seed=3)


def _place(sim, x: float, y: float, z: float) -> None:
    w = sim.world
    w.client.resetBasePositionAndOrientation(w.bodies[0], [x, y, z], [0, 0, 0, 1])
    w.settle(max_time=1.0, wake=True)


def _descend_and_close(sim, cand, force_n: float, version: int):
    """The grasp's descent and close on ``cand``: the close's result (body + squeeze, or why not)."""
    from worker.sim import grasp

    w = sim.world
    orn = list(w.client.getQuaternionFromEuler([0, 0, cand.yaw_rad]))
    got = grasp._descend(w, cand, orn)
    assert not isinstance(got, str), got
    axis = [math.cos(cand.yaw_rad), math.sin(cand.yaw_rad), 0.0]
    if version >= 5:
        return grasp._close_v5(w, force_n, axis, cand.width_mm)
    return grasp._close(w, force_n, axis)


@pytest.mark.parametrize("force_n", [6.0, 12.0])
def test_v5_squeezes_with_exactly_p2(tmp_path: Path, force_n: float) -> None:
    """A 30 mm box gripped across: version 5's fingers each push with p2 (force control), as
    version 4's force-limited velocity motor does on a part that nothing else touches."""
    from worker.sim.pipeline import Candidate

    pads = {}
    for version in (4, 5):
        with _sim(tmp_path, (0.03, 0.03, 0.03), 0.1, version) as sim:
            _place(sim, 0.0, 0.0, 0.016)
            cand = Candidate(0.0, 0.0, 0.0, 30.0, 18.0, 50.0, 10.0, 0.0, 0.0, (0, 0), 30.0)
            got = _descend_and_close(sim, cand, force_n, version)
            assert not isinstance(got, str), got
            pads[version] = got[1].pad_normal_n
    assert all(p == pytest.approx(force_n, rel=0.02) for p in pads[5] + pads[4]), pads


def test_v5_closes_on_a_light_part_off_the_grasp_centre(tmp_path: Path) -> None:
    """A 10 g, 16 mm cube 7 mm off the grasp's centre (a centre estimate that far out): version
    4's finger meets it at the full closing speed and knocks it out of the grasp; version 5's
    slows 8 mm outside the seen width and grips it."""
    from worker.sim.grasp import execute_grasp
    from worker.sim.pipeline import Candidate

    res = {}
    for version in (4, 5):
        with _sim(tmp_path, (0.016, 0.016, 0.016), 0.01, version, friction=0.6) as sim:
            _place(sim, 0.007, 0.0, 0.0085)
            cand = Candidate(0.0, 0.0, 0.0, 16.0, 9.0, 40.0, 10.0, 0.0, 0.0, (0, 0), 16.0)
            w = sim.world
            res[version] = execute_grasp(w, [cand], 12.0, w.friction_with_fingers(), pivot=True,
                                         force_squeeze=version >= 5)
    assert res[5].status == "delivered", res[5].reason
    assert res[4].status != "delivered", res[4].reason


def test_v5_gives_a_long_part_a_bin_it_fits_in(tmp_path: Path) -> None:
    from worker.sim.world import BIN_HALF_X, BIN_HALF_Y, BIN_PART_REF_M, DEPOSIT_HALF, Cell

    assert Cell.for_part((0.218, 0.1, 0.028), 5).scale == pytest.approx(0.218 / BIN_PART_REF_M)
    assert Cell.for_part((0.218, 0.1, 0.028), 4).scale == 1.0  # earlier versions: the standard cell
    assert Cell.for_part((0.08, 0.05, 0.03), 5).scale == 1.0  # parts up to 120 mm: the standard bin
    with _sim(tmp_path, (0.2, 0.03, 0.02), 0.1, 5, n=6) as sim:
        w = sim.world
        scale = 0.2 / BIN_PART_REF_M
        assert w.cell.bin_half_x == pytest.approx(BIN_HALF_X * scale)
        # the walls stand where the cell says; the camera sees the whole bin; the deposit box
        # lies outside the camera's view
        xs = sorted(w.client.getBasePositionAndOrientation(b)[0][0] for b in w.bin_parts[1:3])
        assert xs[1] == pytest.approx(BIN_HALF_X * scale + 0.015)
        g = w.geometry
        assert g.roi.sum() * g.px_mm ** 2 == pytest.approx(4e6 * BIN_HALF_X * BIN_HALF_Y * scale ** 2, rel=0.05)
        assert w.cell.deposit_x - DEPOSIT_HALF > w.cell.view_half_x
        assert all(w.in_bin(b) for b in w.bodies)
        hm = w.render_height_mm()
        assert hm.shape == (g.roi.shape[0], g.roi.shape[1]) and hm[g.roi].max() > 15.0
    with _sim(tmp_path, (0.2, 0.03, 0.02), 0.1, 4, n=1) as sim:
        assert sim.world.cell.bin_half_x == BIN_HALF_X


@pytest.mark.parametrize(("version", "name"), [(4, "ring_small"), (5, "hammer_small")])
def test_evaluations_are_deterministic_and_say_their_version(tmp_path: Path, version: int, name: str) -> None:
    from shared.catalogue import get, write_mesh
    from shared.evaluation import EvalRequest
    from worker.sim import evaluate
    from worker.sim.pipeline import DEFAULT_POINT

    mesh = write_mesh(name, tmp_path)
    req = EvalRequest(object_name=name, params=DEFAULT_POINT, seed=11,
                      settings=SimSettings(sim_version=version, attempts=3, n_instances=4))
    a, b = evaluate(req, get(name), mesh), evaluate(req, get(name), mesh)
    assert a.evaluator == f"pybullet/sim-v{version}"
    assert [(x.status, x.reason) for x in a.attempts] == [(x.status, x.reason) for x in b.attempts]
    assert a.score == b.score


def test_v5_does_not_repeat_a_grasp_that_just_failed(tmp_path: Path) -> None:
    """A lone 3 kg cube the 5 N squeeze cannot lift: version 4 tries the same grasp at every
    attempt; version 5 remembers where it failed, finds nothing else to try, shakes the bin and
    only then tries there again."""
    from worker.sim.pipeline import DEFAULT_POINT, GraspParams

    params = GraspParams.from_point({**DEFAULT_POINT, "p2": 5.0, "p7": 300.0})  # search the whole bin
    got = {}
    for version in (4, 5):
        with _sim(tmp_path, (0.03, 0.03, 0.03), 3.0, version) as sim:
            _place(sim, 0.0, 0.0, 0.016)
            got[version] = [sim.attempt(i, params).outcome for i in range(4)]
    assert [a.status.value for a in got[4]] == ["missed"] * 4, [a.reason for a in got[4]]
    assert all("slipped" in a.reason for a in got[4])
    v5 = [(a.status.value, a.reason) for a in got[5]]
    assert v5[0][0] == "missed" and "slipped" in v5[0][1], v5
    assert v5[1][0] == "no_candidate" and "where a grasp just failed" in v5[1][1], v5
    assert v5[2][0] == "missed", v5  # after the shake, the memory is empty again
