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
