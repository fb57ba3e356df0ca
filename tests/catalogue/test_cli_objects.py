"""`farm objects list | show` over the real catalogue."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from bofarm.cli import app
from shared import catalogue as cat
from shared.errors import UnknownObjectError


def test_objects_list_table() -> None:
    res = CliRunner().invoke(app, ["objects", "list"])
    assert res.exit_code == 0, res.output
    for name in ("elbow_large", "elbow_small", "ring_small", "ball"):
        assert name in res.output
    assert "86×86×32" in res.output  # elbow_large extents in mm


def test_objects_list_json_role_filter() -> None:
    res = CliRunner().invoke(app, ["objects", "list", "--role", "target", "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.output)
    assert {r["name"] for r in rows} == {t for t, _ in cat.pairs()}
    assert all(r["role"] == "target" for r in rows)


def test_objects_show_json() -> None:
    res = CliRunner().invoke(app, ["objects", "show", "hammer_small", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["sibling"] == "hammer_large" and doc["mesh_sha256"] == cat.get("hammer_small").mesh_sha256
    assert doc["extents_mm"] == [184.0, 84.0, 24.0] and doc["watertight"] is True


def test_objects_show_unknown() -> None:
    res = CliRunner().invoke(app, ["objects", "show", "nope"])
    assert res.exit_code != 0
    assert isinstance(res.exception, UnknownObjectError)
