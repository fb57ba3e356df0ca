"""`farm objects similar` end to end (real checkpoint, real catalogue meshes, 1 sampling)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bofarm.cli import app
from coordinator.meta import similarity
from shared.errors import UnknownObjectError


def test_similar_finds_the_sibling_json() -> None:
    res = CliRunner().invoke(app, ["objects", "similar", "hammer_large", "-k", "2", "--samplings", "1", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["descriptor"] == "pointnet+scale" and doc["fallback"] is False
    assert [r["name"] for r in doc["nearest"]][0] == "hammer_small" and doc["nearest"][0]["sibling"] is True
    assert len(doc["nearest"]) == 2 and doc["nearest"][0]["distance"] <= doc["nearest"][1]["distance"]


def test_similar_table_labels_the_fallback(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv(similarity.CHECKPOINT_ENV, raising=False)
    monkeypatch.setattr(similarity, "default_checkpoint_path", lambda: tmp_path / "absent.t7")
    res = CliRunner().invoke(app, ["objects", "similar", "ring_large", "--samplings", "1"])
    assert res.exit_code == 0, res.output
    assert "geometric-fallback+scale" in res.output and "no PointNet checkpoint" in res.output
    assert "ring_small (sibling)" in res.output


def test_similar_unknown_object() -> None:
    res = CliRunner().invoke(app, ["objects", "similar", "nope"])
    assert isinstance(res.exception, UnknownObjectError)


def test_add_sync_and_similar_against_a_real_memory(tmp_path: Path) -> None:
    """`farm objects add` validates and stores object + mesh + feature in DuckDB; `similar --db`
    reads the stored features back."""
    import trimesh

    from coordinator.meta.similarity import SimilarityModel, memory_features
    from memory import MemoryStore

    db = tmp_path / "farm.duckdb"
    mesh_mm = tmp_path / "capsule.stl"
    trimesh.creation.capsule(height=60.0, radius=14.0).export(mesh_mm)
    runner = CliRunner()
    opts = ["--db", str(db), "--samplings", "1"]

    bad = runner.invoke(app, ["objects", "add", "capsule", str(mesh_mm), *opts])  # millimetres read as metres
    assert bad.exit_code != 0 and "scale=0.001" in str(bad.exception)
    assert not db.exists()  # refused before the memory was even opened

    crate = tmp_path / "crate.stl"
    trimesh.creation.box([0.12, 0.10, 0.095]).export(crate)  # no side fits between the fingers
    wide = runner.invoke(app, ["objects", "add", "crate", str(crate), *opts])
    assert wide.exit_code != 0 and "too large for the gripper" in str(wide.exception)
    assert not db.exists()

    res = runner.invoke(app, ["objects", "add", "capsule", str(mesh_mm), "--scale", "0.001", *opts])
    assert res.exit_code == 0, res.output
    assert "added capsule: 28×28×88 mm" in res.output
    again = runner.invoke(app, ["objects", "add", "capsule", str(mesh_mm), "--scale", "0.001", *opts])
    assert again.exit_code != 0 and "--replace" in str(again.exception)
    builtin = runner.invoke(app, ["objects", "add", "ring_large", str(mesh_mm), "--scale", "0.001", *opts])
    assert builtin.exit_code != 0 and "built-in" in str(builtin.exception)

    res = runner.invoke(app, ["objects", "sync", *opts])
    assert res.exit_code == 0, res.output
    model = SimilarityModel(n_samplings=1)
    with MemoryStore.open(db, read_only=True) as mem:
        rec = mem.get_object("capsule")
        assert rec.spec.role.value == "user" and len(rec.point_cloud or []) == 1024
        assert rec.extents is not None and max(rec.extents) == pytest.approx(0.088, abs=1e-4)
        feats = memory_features(mem, model)
        assert len(feats) == 19 and feats["capsule"].shape == (model.dim,)
        assert mem.get_features(model.descriptor)[0].model_version == model.model_version

    res = runner.invoke(app, ["objects", "similar", "elbow_large", "--json", "-k", "1", *opts])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["among"] == "memory" and doc["computed_now"] == []
    assert doc["nearest"][0]["name"] == "elbow_small"
    res = runner.invoke(app, ["objects", "similar", "capsule", "--json", *opts])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["nearest"][0]["name"].startswith("pipe_")
