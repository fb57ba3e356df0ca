"""`farm sim eval` and `farm sim show`, through Typer's CliRunner (real simulation, small)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bofarm.cli import app


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BOFARM_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def test_eval_json_prints_a_valid_outcome() -> None:
    res = CliRunner().invoke(
        app, ["sim", "eval", "ball", "--param", "p3=80", "-p", "p4=20", "--seed", "1", "--attempts", "2",
              "--instances", "3", "--json"],
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout[res.stdout.index("{"):])
    assert doc["status"] == "ok" and len(doc["attempts"]) == 2
    assert 0.0 <= doc["score"] <= 100.0


def test_eval_table_output() -> None:
    res = CliRunner().invoke(app, ["sim", "eval", "box_small", "--attempts", "1", "--instances", "2"])
    assert res.exit_code == 0, res.output
    assert "score" in res.output and "p3=58" in res.output


def test_unknown_object_and_bad_param_are_errors() -> None:
    from shared.errors import SearchSpaceError, UnknownObjectError

    res = CliRunner().invoke(app, ["sim", "eval", "teapot"])
    assert isinstance(res.exception, UnknownObjectError) and "ball" in str(res.exception)
    res = CliRunner().invoke(app, ["sim", "eval", "ball", "--param", "p3=500"])
    assert isinstance(res.exception, SearchSpaceError) and "p3" in str(res.exception)
    res = CliRunner().invoke(app, ["sim", "eval", "ball", "--param", "p3"])
    assert isinstance(res.exception, SearchSpaceError)


def test_show_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "scene.png"
    res = CliRunner().invoke(app, ["sim", "show", "box_small", "--instances", "4", "--param", "p3=80",
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "candidates" in res.output
