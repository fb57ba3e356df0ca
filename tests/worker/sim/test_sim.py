"""The PyBullet simulator, really run (DIRECT mode), on small settings to stay fast."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from shared.errors import MeshError, SearchSpaceError, UnknownObjectError
from shared.evaluation import AttemptStatus, EvalRequest, EvalStatus, SimSettings
from shared.objects import ObjectSpec
from worker.sim import DEFAULT_POINT, BinPickingSim, GraspParams, evaluate
from worker.sim.assets import MAX_HULL_VERTICES, merge_pieces, prepare_assets, reduce_hull_vertices

SMALL = SimSettings(attempts=3, n_instances=4)
#: a point that picks the test box well (opening wider than the box, pads mid-height)
GOOD = {**DEFAULT_POINT, "p3": 75.0, "p4": 15.0, "p7": 200.0}


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BOFARM_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture(scope="module")
def box(tmp_path_factory: pytest.TempPathFactory) -> tuple[ObjectSpec, Path]:
    path = tmp_path_factory.mktemp("mesh") / "block.obj"
    trimesh.creation.box([0.07, 0.045, 0.03]).export(path)
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    return ObjectSpec(name="block", mass_kg=0.08, friction=0.6, mesh_sha256=sha), path


def _req(spec: ObjectSpec, params: dict[str, float], seed: int = 3, settings: SimSettings = SMALL) -> EvalRequest:
    return EvalRequest(object_name=spec.name, params=params, seed=seed, settings=settings)


def test_small_evaluation_end_to_end(box: tuple[ObjectSpec, Path]) -> None:
    spec, path = box
    out = evaluate(_req(spec, GOOD), spec, path)
    assert out.status is EvalStatus.OK
    assert len(out.attempts) == SMALL.attempts
    assert [a.index for a in out.attempts] == list(range(SMALL.attempts))
    expected = 100.0 * sum(a.value for a in out.attempts) / SMALL.attempts
    assert out.score == pytest.approx(expected)
    assert out.settings_fingerprint == SMALL.fingerprint()
    assert out.cpu_s > 0 and out.wall_s > 0
    assert all(a.reason for a in out.attempts)
    # the point is a good one for this block: something is picked
    assert any(a.status in (AttemptStatus.DELIVERED, AttemptStatus.DROPPED) for a in out.attempts), out.attempts


def test_same_inputs_give_a_bit_identical_score(box: tuple[ObjectSpec, Path]) -> None:
    spec, path = box
    a = evaluate(_req(spec, GOOD, seed=11), spec, path)
    b = evaluate(_req(spec, GOOD, seed=11), spec, path)
    assert a.score == b.score
    assert [(x.status, x.reason, x.sim_time_s) for x in a.attempts] == [
        (x.status, x.reason, x.sim_time_s) for x in b.attempts
    ]


def test_parameters_change_the_outcome(box: tuple[ObjectSpec, Path]) -> None:
    spec, path = box
    # simulator version 2: a 16 mm opening cannot pass around a 45 mm block, every finger lands
    # on it (version 3 opens wider than the block whatever p3 says: tests/worker/sim/test_pipeline.py)
    narrow = evaluate(_req(spec, {**GOOD, "p3": 16.0}, settings=SimSettings(sim_version=2, attempts=3, n_instances=4)),
                      spec, path)
    assert narrow.score == 0.0
    assert all(a.status in (AttemptStatus.NO_CANDIDATE, AttemptStatus.MISSED) for a in narrow.attempts)


@pytest.mark.parametrize(
    "params, match",
    [
        ({k: v for k, v in DEFAULT_POINT.items() if k != "p3"}, "missing"),
        ({**DEFAULT_POINT, "p3": 150.0}, "outside its bounds"),
        ({**DEFAULT_POINT, "p10": 1.0}, "unknown"),
    ],
)
def test_bad_parameters_fail_before_any_simulation(
    box: tuple[ObjectSpec, Path], params: dict[str, float], match: str, tmp_path: Path
) -> None:
    spec, _ = box
    # the mesh path does not even exist: validation must come first
    with pytest.raises(SearchSpaceError, match=match):
        evaluate(_req(spec, params), spec, tmp_path / "nothing.obj")


def test_request_for_another_object_is_refused(box: tuple[ObjectSpec, Path]) -> None:
    spec, path = box
    req = EvalRequest(object_name="teapot", params=DEFAULT_POINT, seed=0, settings=SMALL)
    with pytest.raises(UnknownObjectError, match="teapot"):
        evaluate(req, spec, path)


def test_bad_meshes_are_refused(box: tuple[ObjectSpec, Path], tmp_path: Path) -> None:
    spec, _ = box
    empty = tmp_path / "empty.obj"
    empty.write_text("")
    with pytest.raises(MeshError, match="empty"):
        evaluate(_req(spec, DEFAULT_POINT), spec, empty)
    garbage = tmp_path / "garbage.obj"
    garbage.write_text("this is not a mesh\n")
    with pytest.raises(MeshError):
        evaluate(_req(spec, DEFAULT_POINT), spec, garbage)
    huge = tmp_path / "huge.obj"
    trimesh.creation.box([70.0, 45.0, 30.0]).export(huge)  # millimetres, not metres
    with pytest.raises(MeshError, match="metres"):
        evaluate(_req(spec, DEFAULT_POINT), spec, huge)
    flat = tmp_path / "flat.obj"
    flat.write_text("v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0.05 0.05 0\nf 1 2 3\nf 2 4 3\n")
    with pytest.raises(MeshError):
        evaluate(_req(spec, DEFAULT_POINT), spec, flat)


@pytest.mark.parametrize(
    ("extents", "match"),
    [
        ((0.12, 0.10, 0.095), "too large for the gripper.*at most 88 mm"),  # no side fits between the fingers
        ((0.30, 0.04, 0.04), "larger than the bin.*at most 250 mm"),
        ((0.012, 0.008, 0.006), "too small for the gripper.*at least 15 mm"),
    ],
)
def test_meshes_the_cell_cannot_handle_are_refused_before_any_simulation(
    box: tuple[ObjectSpec, Path], tmp_path: Path, extents: tuple, match: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    import worker.sim.world as world

    spec, _ = box
    path = tmp_path / "odd.obj"
    trimesh.creation.box(list(extents)).export(path)
    built = []
    monkeypatch.setattr(world.BinWorld, "create", classmethod(lambda *a, **k: built.append(1)))
    with pytest.raises(MeshError, match=match):
        evaluate(_req(spec, DEFAULT_POINT), spec, path)
    assert not built  # refused before any world was built


def test_physics_blow_up_fails_the_attempt_and_the_heap_recovers(box: tuple[ObjectSpec, Path]) -> None:
    spec, path = box
    params = GraspParams.from_point(GOOD)
    with BinPickingSim(spec, path, SMALL, seed=5) as sim:
        w = sim.world
        w.client.resetBasePositionAndOrientation(w.bodies[1], [40.0, 0.0, 0.2], [0, 0, 0, 1])
        rec = sim.attempt(0, params)
        assert rec.outcome.status is AttemptStatus.PHYSICS_ERROR
        assert "escaped" in (rec.outcome.reason or "")
        assert w.in_bin(w.bodies[1])  # dropped back into the bin
        nxt = sim.attempt(1, params)
        assert nxt.outcome.status is not AttemptStatus.PHYSICS_ERROR


def test_nan_pose_is_a_physics_error(box: tuple[ObjectSpec, Path]) -> None:
    spec, path = box
    with BinPickingSim(spec, path, SMALL, seed=5) as sim:
        w = sim.world
        w.client.resetBaseVelocity(w.bodies[0], [math.nan, 0.0, 0.0], [0, 0, 0])
        rec = sim.attempt(0, GraspParams.from_point(GOOD))
        assert rec.outcome.status is AttemptStatus.PHYSICS_ERROR
        assert "non-finite" in (rec.outcome.reason or "")


def test_time_limit_gives_a_timeout_outcome(box: tuple[ObjectSpec, Path]) -> None:
    spec, path = box
    settings = SimSettings(attempts=50, n_instances=4, time_limit_s=0.05)
    out = evaluate(_req(spec, GOOD, settings=settings), spec, path)
    assert out.status is EvalStatus.TIMEOUT
    assert out.score is None
    assert "time limit" in (out.failure_reason or "")
    assert out.wall_s < 30


def test_decomposition_is_cached_by_content(box: tuple[ObjectSpec, Path], tmp_path: Path) -> None:
    _, path = box
    a = prepare_assets(path, 6, root=tmp_path)
    b = prepare_assets(path, 6, root=tmp_path)
    assert a == b and a.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert 1 <= len(a.hull_files) <= 6
    assert a.extents_m == pytest.approx((0.07, 0.045, 0.03), abs=1e-6)


def test_merge_pieces_respects_the_limit() -> None:
    rng = np.random.default_rng(0)
    pieces = [rng.random((10, 3)) * 0.01 + i * 0.02 for i in range(9)]
    merged = merge_pieces(pieces, 4)
    assert len(merged) == 4
    assert sum(len(p) for p in merged) == 90  # every vertex kept in some hull


def test_hull_vertex_reduction_keeps_the_extremes_and_most_volume() -> None:
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(1)
    pts = rng.normal(size=(400, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)  # points on a sphere: all are hull vertices
    red = reduce_hull_vertices(pts, 32)
    assert len(red) == 32 and np.array_equal(red, reduce_hull_vertices(pts, 32))  # deterministic
    assert all(any(np.array_equal(r, p) for p in pts) for r in red)  # a subset: an inner hull
    assert ConvexHull(red).volume > 0.75 * ConvexHull(pts).volume
    few = rng.random((10, 3))
    assert len(reduce_hull_vertices(few, 32)) == len(ConvexHull(few).vertices)  # small hulls untouched


def test_cached_hulls_respect_the_vertex_cap(tmp_path: Path) -> None:
    mesh = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=3, radius=0.03).export(mesh)  # V-HACD gives a 64-vertex hull
    hulls = prepare_assets(mesh, 6).hull_files
    assert len(hulls) >= 1
    for f in hulls:
        assert len(trimesh.load(f, force="mesh").vertices) <= MAX_HULL_VERTICES


def test_carried_load_is_isolated_from_the_frozen_heap_only_while_carried(box: tuple[ObjectSpec, Path]) -> None:
    """During hold and transport the gripper and its load stop colliding with the frozen heap
    (so the heap stays asleep); afterwards every collision pair is back."""
    spec, path = box
    with BinPickingSim(spec, path, SimSettings(attempts=4, n_instances=4), seed=3) as sim:
        w = sim.world
        seen = []
        orig = w.set_isolated

        def spy(on: bool) -> None:
            orig(on)
            seen.append((on, w._isolated))

        w.set_isolated = spy  # type: ignore[method-assign]
        statuses = [sim.attempt(i, GraspParams.from_point(GOOD)).outcome.status for i in range(4)]
        assert any(s in (AttemptStatus.DELIVERED, AttemptStatus.DROPPED) for s in statuses)
        assert (True, True) in seen and seen[-1] == (False, False) and not w._isolated
        # collisions really are back: a heap object dropped onto another one rests on it
        a, b = w.bodies[0], w.bodies[1]
        w.client.resetBasePositionAndOrientation(a, [0, 0, 0.015], [0, 0, 0, 1])
        w.client.resetBasePositionAndOrientation(b, [0, 0, 0.06], [0, 0, 0, 1])
        for o in w.bodies[2:]:
            w.client.resetBasePositionAndOrientation(o, [0.1 * (o % 2) - 0.05, 0.08, 0.015], [0, 0, 0, 1])
        w.client.resetBasePositionAndOrientation(w.gripper, [0, 0, 0.04], [0, 0, 0, 1])  # where it carried
        w.park()
        w.settle(max_time=1.0, wake=True)
        assert w.client.getBasePositionAndOrientation(b)[0][2] > 0.03


def test_catalogue_object_with_a_multi_piece_decomposition(tmp_path: Path) -> None:
    from shared import catalogue

    spec = catalogue.get("pipe_short")
    mesh = catalogue.write_mesh("pipe_short", tmp_path)
    assert len(prepare_assets(mesh, 6).hull_files) > 1  # a hollow pipe is not one convex hull
    params = {**DEFAULT_POINT, "p4": 25.0}
    out = evaluate(_req(spec, params, seed=2, settings=SimSettings(attempts=2, n_instances=3)), spec, mesh)
    assert out.status is EvalStatus.OK and len(out.attempts) == 2


@pytest.mark.slow
def test_full_size_evaluation_on_catalogue_objects(tmp_path: Path) -> None:
    """15 attempts on a heap of 10, as the farm runs it: every status is a real outcome."""
    from shared import catalogue

    for name in ("box_large", "elbow_small"):
        spec = catalogue.get(name)
        mesh = catalogue.write_mesh(name, tmp_path)
        out = evaluate(EvalRequest(object_name=name, params=DEFAULT_POINT, seed=1), spec, mesh)
        assert out.status is EvalStatus.OK and len(out.attempts) == 15
        assert out.score is not None and 0.0 <= out.score <= 100.0


def test_bit_identical_across_processes(box: tuple[ObjectSpec, Path]) -> None:
    """Workers are separate processes: a fresh interpreter (other hash seed) gives the same result."""
    from tests.worker.sim.fresh_process import evaluate_elsewhere

    spec, path = box
    req = _req(spec, GOOD, seed=21)
    there = evaluate_elsewhere(spec, req, path, "12345")
    here = evaluate(req, spec, path)
    assert there[0] == here.score
    assert [tuple(x) for x in there[1]] == [(a.status.value, a.reason, a.sim_time_s) for a in here.attempts]
