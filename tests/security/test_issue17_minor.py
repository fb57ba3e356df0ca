"""Issue 17, minor findings: oversized requests to a worker, failure reasons without a length
cap, an STL of random bytes, meshes without a size limit."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import pytest

from coordinator.demo import subprocess_env
from shared import keys
from shared.errors import MeshError, ProtocolError
from shared.evaluation import MAX_REASON_CHARS
from shared.protocol import JobRejected, JobResult, decode
from tests.security.attack import farm_cmd, get_all, job_json, worker_under_attack

pytestmark = pytest.mark.timeout(180)


def test_oversized_jobs_are_refused_and_the_worker_carries_on(tmp_path: Path) -> None:
    with worker_under_attack(tmp_path) as (farm, attacker):
        body = job_json("ab" * 32, worker_time_limit_s=5)
        body["request"]["object_hash"] = None
        body["obj"] = None
        base = json.dumps(body).encode()[:-1]
        # 20 MiB: on this Zenoh the get ends without reply (the payload is not delivered to the
        # worker); the worker must not notice
        t0 = time.monotonic()
        replies = get_all(attacker, keys.slot_job("w0", 0), base + b', "pad": "' + b"x" * (20 << 20) + b'"}', timeout=10)
        assert all(not ok for ok, _ in replies) and time.monotonic() - t0 < 15
        time.sleep(1.0)
        assert [w.worker_id for w in farm.dispatcher.workers()] == ["w0"]
        # the worker and its connection are still there: a normal job is answered
        replies = get_all(attacker, keys.slot_job("w0", 0), json.dumps(body).encode(), timeout=30)
        assert replies and replies[0][0], replies[:1]
        res = decode(replies[0][1], JobResult)
        assert res.outcome is not None and res.outcome.score is not None
        assert farm.procs["w0"].poll() is None


def test_oversized_messages_are_refused_before_parsing() -> None:
    from shared.protocol import Job

    base = json.dumps(job_json("ab" * 32)).encode()[:-1]
    for cls in (Job, JobResult, JobRejected):
        payload = base + b', "pad": "' + b"x" * (2 << 20) + b'"}'
        t0 = time.perf_counter()
        with pytest.raises(ProtocolError, match="larger than the 1048576 bytes"):
            decode(payload, cls)
        assert time.perf_counter() - t0 < 0.05  # not parsed


def test_failure_reasons_are_capped() -> None:
    body = {"v": 1, "kind": "result", "campaign_id": "c", "run_id": "c/r0", "iteration": 0, "job_id": "j",
            "attempt_id": 1, "worker_id": "w", "slot": 0, "params": {"p1": 0.1},
            "outcome": {"status": "failed", "failure_reason": "e" * 500_000}}
    res = decode(json.dumps(body).encode(), JobResult)
    assert res.outcome is not None and len(res.outcome.failure_reason or "") < MAX_REASON_CHARS + 100
    rej = decode(JobRejected(worker_id="w", reason="r" * 100_000).encode(), JobRejected)
    assert len(rej.reason) < MAX_REASON_CHARS + 100 and "cut" in rej.reason


def _objects_add(tmp_path: Path, name: str, mesh: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(farm_cmd("objects", "add", name, str(mesh), "--db", str(tmp_path / "m.duckdb")),
                          capture_output=True, text=True, timeout=120, env=subprocess_env())


def test_random_bytes_stl_gets_a_clear_error(tmp_path: Path) -> None:
    import numpy as np

    f = tmp_path / "noise.stl"
    f.write_bytes(np.random.default_rng(0).bytes(5000))
    out = _objects_add(tmp_path, "noise", f)
    text = out.stdout + out.stderr
    assert out.returncode != 0
    assert "ModuleNotFoundError" not in text and "charset" not in text and "Traceback" not in text, text
    assert "neither binary STL" in text, text


def test_meshes_have_a_size_limit(tmp_path: Path) -> None:
    import trimesh

    from shared.meshes import MAX_FACES, load_user_mesh

    m = trimesh.creation.icosphere(subdivisions=7, radius=0.05)  # 327,680 faces
    assert len(m.faces) > MAX_FACES
    f = tmp_path / "dense.stl"
    m.export(f)
    t0 = time.monotonic()
    with pytest.raises(MeshError, match="faces, more than"):
        load_user_mesh(f)
    assert time.monotonic() - t0 < 30
    huge = tmp_path / "huge.obj"
    with huge.open("wb") as h:
        h.truncate(65 << 20)
    with pytest.raises(MeshError, match="more than a mesh may be"):
        load_user_mesh(huge)
