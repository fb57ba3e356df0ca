"""MemoryStore against real DuckDB files: round trips, idempotency, transactions."""

from __future__ import annotations

import hashlib
from pathlib import Path

import duckdb
import pytest

from memory import (
    CampaignRecord,
    EvalPhase,
    EvaluationRecord,
    FeatureRecord,
    MemoryStore,
    ObjectRecord,
    ReducedBoundsRecord,
    RunRecord,
    RunResultRecord,
)
from memory.schema import CURRENT_VERSION
from shared.errors import MemoryStoreError, UnknownObjectError
from shared.evaluation import EvalOutcome, EvalStatus, SimSettings
from shared.objects import ObjectSpec
from shared.space import DEFAULT_SPACE
from tests.memory.synthetic import add_object, fill, outcome

P = {f"p{i}": float(i) + 0.5 for i in range(1, 10)}
P["p7"] = 100.0
P["p3"] = 50.0


def _eval(run_id: str = "r1", iteration: int = 0, attempt: int = 0, score: float = 50.0,
          phase: EvalPhase = EvalPhase.INITIAL) -> EvaluationRecord:
    return EvaluationRecord(campaign_id="c1", run_id=run_id, object_name="obj", condition="default",
                            phase=phase, iteration=iteration, attempt_id=attempt, params=P,
                            outcome=outcome(score), seed=11, sim_settings=SimSettings(attempts=4),
                            worker_id="w7")


@pytest.fixture
def store(tmp_path: Path):
    with MemoryStore.open(tmp_path / "m.duckdb") as m:
        m.put_campaign(CampaignRecord(campaign_id="c1", name="camp"))
        m.put_run(RunRecord(run_id="r1", campaign_id="c1", object_name="obj", condition="default", seed=3))
        yield m


def test_new_file_has_current_schema(tmp_path: Path) -> None:
    path = tmp_path / "new.duckdb"
    with MemoryStore.open(path) as m:
        assert m.schema_version == CURRENT_VERSION
    assert path.is_file()
    with MemoryStore.open(path) as m:  # reopening keeps it
        assert m.schema_version == CURRENT_VERSION


def test_evaluation_round_trip_and_idempotency(store: MemoryStore) -> None:
    rec = _eval()
    assert store.record_evaluation(rec, run_state={"n": 1}) is True
    assert store.record_evaluation(rec, run_state={"n": 2}) is False  # same key: nothing stored
    assert store.record_evaluation(_eval(attempt=1), run_state={"n": 3}) is True  # a retry is a new row
    rows = store.evaluations(run_id="r1")
    assert len(rows) == 2
    assert rows[0] == rec
    assert store.get_run("r1").bo_state == {"n": 3}
    cols, data, _ = store.query("SELECT p1, p7, score, attempt_values, attempt_statuses, worker_id "
                                "FROM episodic ORDER BY attempt_id")
    assert cols == ["p1", "p7", "score", "attempt_values", "attempt_statuses", "worker_id"]
    assert data[0][:3] == (1.5, 100.0, 50.0)
    assert data[0][3] == [1.0, 1.0, 0.0, 0.0]
    assert data[0][4] == ["delivered", "delivered", "missed", "missed"]


def test_duplicate_does_not_touch_run_state(store: MemoryStore, caplog: pytest.LogCaptureFixture) -> None:
    store.record_evaluation(_eval(), run_state={"v": "first"})
    store.record_evaluation(_eval(), run_state={"v": "second"})
    assert store.get_run("r1").bo_state == {"v": "first"}
    assert not caplog.records
    assert store.record_evaluation(_eval(score=75.0)) is False  # a conflicting repeat: kept out, logged
    assert store.evaluations("r1")[0].score == 50.0
    assert "new score 75.0 (ok) is ignored" in caplog.text


def test_failed_evaluation_stores_null_score_and_reason(store: MemoryStore) -> None:
    rec = _eval().model_copy(update={"outcome": EvalOutcome(status=EvalStatus.TIMEOUT, failure_reason="ran 121 s")})
    assert store.record_evaluation(rec)
    _, rows, _ = store.query("SELECT score, status, failure_reason FROM episodic")
    assert rows == [(None, "timeout", "ran 121 s")]
    assert store.search_iterations("obj") == []  # failures are not search data


def test_unknown_run_writes_nothing(store: MemoryStore) -> None:
    with pytest.raises(MemoryStoreError, match="unknown run"):
        store.record_evaluation(_eval(run_id="nope"), run_state={"x": 1})
    assert store.query("SELECT count(*) FROM episodic")[1] == [(0,)]


def test_state_not_json_rolls_back_the_row(store: MemoryStore) -> None:
    with pytest.raises(MemoryStoreError, match="JSON"):
        store.record_evaluation(_eval(), run_state={"bad": float("nan")})
    assert store.query("SELECT count(*) FROM episodic")[1] == [(0,)]
    assert store.record_evaluation(_eval(), run_state={"ok": 1})  # and the store still works


def test_large_ints_in_state_survive(store: MemoryStore) -> None:
    state = {"rng": {"state": 2**127 + 12345, "inc": 2**100}, "xs": [0.1, 1e-300]}
    store.record_evaluation(_eval(), run_state=state)
    assert store.get_run("r1").bo_state == state


def test_campaigns_and_runs(store: MemoryStore) -> None:
    store.put_campaign(CampaignRecord(campaign_id="c2", name="urgent", priority=5, config={"a": [1, 2]}))
    assert [c.campaign_id for c in store.list_campaigns()] == ["c2", "c1"]
    store.set_campaign_status("c2", "running")
    assert store.get_campaign("c2").status == "running"
    assert store.get_campaign("c2").config == {"a": [1, 2]}
    assert store.get_campaign("zzz") is None
    with pytest.raises(MemoryStoreError, match="unknown campaign"):
        store.set_campaign_status("zzz", "done")
    b = DEFAULT_SPACE.with_bounds({"p1": (0.0, 10.0)}).bounds()
    store.put_run(RunRecord(run_id="r2", campaign_id="c2", object_name="obj2", condition="reduced", seed=4,
                            bounds=b, similar_object="obj", similar_distance=0.25))
    r2 = store.get_run("r2")
    assert r2.bounds == b and r2.similar_object == "obj" and r2.similar_distance == 0.25
    store.set_run_status("r2", "done", run_state={"final": True})
    assert store.get_run("r2").status == "done" and store.get_run("r2").bo_state == {"final": True}
    assert [r.run_id for r in store.list_runs(campaign_id="c2")] == ["r2"]
    assert [r.run_id for r in store.list_runs(status="pending")] == ["r1"]
    with pytest.raises(MemoryStoreError, match="unknown run"):
        store.set_run_status("zzz", "done")


def test_objects_assets_features(store: MemoryStore) -> None:
    mesh = b"v 0 0 0\n"
    sha = hashlib.sha256(mesh).hexdigest()
    spec = ObjectSpec(name="mug", mass_kg=0.3, friction=0.5, mesh_sha256=sha, family="mug")
    rec = ObjectRecord(spec=spec, extents=(0.1, 0.1, 0.12), point_cloud=[(0.0, 0.5, 1.0)] * 3)
    store.put_object(rec, mesh_bytes=mesh)
    got = store.get_object("mug")
    assert got.spec == spec and got.extents == (0.1, 0.1, 0.12)
    assert got.point_cloud == [(0.0, 0.5, 1.0)] * 3
    assert store.get_asset(sha) == mesh and store.has_asset(sha)
    with pytest.raises(MemoryStoreError, match="no asset"):
        store.get_asset("0" * 64)
    with pytest.raises(MemoryStoreError, match="do not hash"):
        store.put_object(rec, mesh_bytes=b"other bytes")
    with pytest.raises(UnknownObjectError, match="'cup'.*known: \\['mug'\\]"):
        store.get_object("cup")
    f = FeatureRecord(object_name="mug", descriptor="pointnet", model_version="ckpt-1", feature=[0.5] * 1024)
    store.put_feature(f)
    store.put_feature(f.model_copy(update={"model_version": "ckpt-2"}))  # replaces
    feats = store.get_features("pointnet")
    assert len(feats) == 1 and feats[0].model_version == "ckpt-2" and len(feats[0].feature) == 1024
    assert store.get_features("pointnet", model_version="ckpt-1") == []
    with pytest.raises(UnknownObjectError):
        store.put_feature(f.model_copy(update={"object_name": "cup"}))
    assert store.put_asset(b"abc", "bin") == hashlib.sha256(b"abc").hexdigest()
    assert store.put_asset(b"abc", "bin") == hashlib.sha256(b"abc").hexdigest()  # idempotent
    heavier = ObjectRecord(spec=spec.model_copy(update={"mass_kg": 0.9}), mesh_path="/meshes/mug.obj")
    store.put_object(heavier)  # replaces the object; the asset and the features stay
    assert store.get_object("mug").spec.mass_kg == 0.9 and store.get_object("mug").extents is None
    assert store.get_asset(sha) == mesh and len(store.get_features("pointnet")) == 1
    assert [o.name for o in store.list_objects()] == ["mug"]


def test_an_object_and_its_features_are_stored_together_or_not_at_all(store: MemoryStore,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    mesh = b"v 0 0 1\n"
    spec = ObjectSpec(name="jug", mass_kg=0.2, friction=0.6, mesh_sha256=hashlib.sha256(mesh).hexdigest())
    feat = FeatureRecord(object_name="jug", descriptor="pointnet", model_version="ckpt-1", feature=[0.25] * 8)
    with pytest.raises(MemoryStoreError, match=r"features of other objects \['cup'\]"):
        store.put_object(ObjectRecord(spec=spec), mesh_bytes=mesh, features=[feat.model_copy(update={"object_name": "cup"})])

    def fail(rec: FeatureRecord) -> None:  # the database fails after the object row is written
        raise duckdb.IOException("disk full")

    with monkeypatch.context() as m:
        m.setattr(store, "_insert_feature", fail)
        with pytest.raises(MemoryStoreError, match="storing object 'jug'"):
            store.put_object(ObjectRecord(spec=spec), mesh_bytes=mesh, features=[feat])
    assert store.list_objects() == [] and not store.has_asset(spec.mesh_sha256)  # nothing half-stored
    store.put_object(ObjectRecord(spec=spec), mesh_bytes=mesh, features=[feat])
    assert store.get_object("jug").spec == spec and store.get_features("pointnet") == [feat]


def test_procedural(store: MemoryStore) -> None:
    rr = RunResultRecord(run_id="r1", campaign_id="c1", object_name="obj", condition="default",
                         best_params=P, final_scores=[60, 70, 80, 70, 70], final_mean=70.0, n_search=30)
    store.put_run_result(rr)
    store.put_run_result(rr)  # replace, not duplicate
    assert store.run_results("obj") == [rr]
    assert store.get_run_result("r1") == rr
    b = DEFAULT_SPACE.bounds()
    rb = ReducedBoundsRecord(object_name="obj", bounds=b, source_bounds=b, source_runs=["r1"], n_total=30,
                             n_best=10, provenance={"params": [{"name": "p1", "p_dvdm": 0.01}]},
                             code_version="x")
    i1 = store.put_reduced_bounds(rb)
    i2 = store.put_reduced_bounds(rb.model_copy(update={"n_total": 31}))
    assert i2 > i1
    latest = store.latest_reduced_bounds("obj")
    assert latest.bounds_id == i2 and latest.n_total == 31 and latest.provenance == rb.provenance
    assert store.latest_reduced_bounds("obj", method="bbox") is None
    assert store.query("SELECT count(*) FROM latest_bounds")[1] == [(1,)]


def test_search_iterations_for_the_reducer(tmp_path: Path) -> None:
    with MemoryStore.open(tmp_path / "m.duckdb") as m:
        ids = fill(m, n_runs=2, conditions=("default",), fail_every=7)
        its = m.search_iterations("src")
        # 2 runs x 30 search iterations, 4 failures per run, finals excluded
        assert len(its) == 2 * (30 - 4)
        assert {it.phase for it in its} == {EvalPhase.INITIAL, EvalPhase.INFILL}
        assert {it.run_id for it in its} == set(ids["default"])
        assert its[0].bounds == DEFAULT_SPACE.bounds()
        assert len(m.search_iterations("src", runs=ids["default"][:1])) == 26
        add_object(m, "src")
        assert m.list_objects()[0].name == "src"


def test_read_only_store_refuses_writes(tmp_path: Path) -> None:
    path = tmp_path / "m.duckdb"
    with MemoryStore.open(path) as m:
        m.put_run(RunRecord(run_id="r1", object_name="obj", condition="d", seed=0))
    with MemoryStore.open(path, read_only=True) as ro:
        assert ro.get_run("r1") is not None
        with pytest.raises(MemoryStoreError, match="read-only"):
            ro.record_evaluation(_eval())


def test_closed_store(tmp_path: Path) -> None:
    m = MemoryStore.open(tmp_path / "m.duckdb")
    m.close()
    m.close()
    with pytest.raises(MemoryStoreError, match="closed"):
        m.get_run("x")


def test_writer_lock_across_processes_is_a_clear_error(tmp_path: Path) -> None:
    import subprocess
    import sys

    path = tmp_path / "m.duckdb"
    MemoryStore.open(path).close()
    code = ("import sys, duckdb, time; c = duckdb.connect(sys.argv[1]); print('ready', flush=True); "
            "time.sleep(30)")
    child = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        with pytest.raises(MemoryStoreError, match="another process"):
            MemoryStore.open(path, read_only=True)
    finally:
        child.kill()
        child.wait()
    with MemoryStore.open(path, read_only=True) as ro:  # free again
        assert ro.schema_version == CURRENT_VERSION
    assert duckdb  # imported for the child's sake


def test_threads_share_one_store(store: MemoryStore) -> None:
    import threading

    errors: list[BaseException] = []

    def writer(k: int) -> None:
        try:
            for i in range(15):
                store.record_evaluation(_eval(iteration=i, attempt=k), run_state={"k": k, "i": i})
                store.query("SELECT count(*) FROM episodic")
        except BaseException as e:  # noqa: BLE001 - collected and re-raised below
            errors.append(e)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert store.query("SELECT count(*), count(DISTINCT (iteration, attempt_id)) FROM episodic")[1] == [(60, 60)]
