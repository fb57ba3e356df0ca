"""Issue 17, finding 1 (and the name-pattern minor finding): a job whose ``obj.mesh_format``
climbs out of the worker's asset cache must not write anything outside it.

A real worker process joins a real router; the attacker is a plain zenoh client without
credentials that serves the "mesh" bytes on the asset key and sends the hand-made job."""

from __future__ import annotations

import hashlib
import json
import subprocess
import time
from pathlib import Path

import pytest

from shared import keys
from shared.errors import ProtocolError
from shared.objects import ObjectSpec
from shared.protocol import Job, decode
from tests.security.attack import get_all, job_json, worker_under_attack
from worker.assets import AssetCache

pytestmark = pytest.mark.timeout(120)

PAYLOAD = b"import os  # would run in every new interpreter as a .pth file\n"
SHA = hashlib.sha256(PAYLOAD).hexdigest()


def test_mesh_format_traversal_writes_nothing_outside_the_cache(tmp_path: Path) -> None:
    with worker_under_attack(tmp_path) as (farm, attacker):
        served: list[str] = []

        def serve(q: object) -> None:
            served.append(str(q.key_expr))  # type: ignore[attr-defined]
            q.reply(q.key_expr, PAYLOAD)  # type: ignore[attr-defined]

        qbl = attacker.declare_queryable(keys.asset(SHA), serve)
        time.sleep(0.5)  # let the queryable reach the router
        target = tmp_path / "outside" / "evil.pth"
        # root/ab/<sha>.obj/../../../outside/evil.pth == tmp/outside/evil.pth
        fmt = "obj/../../../outside/evil.pth"
        body = job_json(SHA, obj={"mesh_format": fmt})
        replies = get_all(attacker, keys.slot_job("w0", 0), json.dumps(body).encode())
        qbl.undeclare()
        assert not target.exists(), f"the worker wrote {target} outside its cache"
        assert not (tmp_path / "outside").exists()
        assert replies, "the worker gave no reply"
        ok, raw = replies[0]
        assert not ok, f"the worker ran the job: {raw[:300]!r}"
        assert b"mesh_format" in raw, raw[:300]
        assert served == []  # refused before fetching anything
        assert farm.procs["w0"].poll() is None  # and the worker is still up


@pytest.mark.parametrize("fmt", ["obj/../../x", "../obj", "obj\x00", "OBJ", "exe", "", "obj.pth"])
def test_mesh_format_is_an_allow_list(fmt: str) -> None:
    body = job_json("ab" * 32, obj={"mesh_format": fmt})
    with pytest.raises(ProtocolError, match="mesh_format"):
        decode(json.dumps(body).encode(), Job)


def test_asset_cache_paths_stay_under_the_root(tmp_path: Path) -> None:
    cache = AssetCache(tmp_path / "c", lambda sha: b"")
    assert cache.path_for("ab" * 32, ".stl").parent == (tmp_path / "c" / "ab").resolve()
    for bad in ("/../../x", ".obj/../../x", ".pth", "obj"):
        with pytest.raises(ProtocolError):
            cache.path_for("ab" * 32, bad)


@pytest.mark.parametrize("name", ["..", ".", ".hidden", "-rf", "a/b", "a" * 65, ""])
def test_object_names_cannot_be_path_components(name: str) -> None:
    with pytest.raises(ValueError):
        ObjectSpec(name=name, mass_kg=0.1, friction=0.5, mesh_sha256="ab" * 32)


def test_farm_objects_add_refuses_dotdot_with_a_clear_message(tmp_path: Path) -> None:
    """`farm objects add` of a mesh named '..': one line saying what a name may be, no pydantic dump."""
    from shared.meshes import to_obj_bytes
    import numpy as np

    v = np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.05]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    mesh = tmp_path / "m.obj"
    mesh.write_bytes(to_obj_bytes(v, f))
    out = subprocess.run(
        [str(Path(".venv/bin/farm").resolve()), "objects", "add", "..", str(mesh),
         "--db", str(tmp_path / "farm.duckdb")],
        capture_output=True, text=True, timeout=60,
    )
    text = out.stdout + out.stderr
    assert out.returncode != 0, text
    assert "errors.pydantic.dev" not in text and "Traceback" not in text, text
    assert "letters" in text, text
