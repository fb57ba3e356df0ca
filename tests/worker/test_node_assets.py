"""Content-addressed assets: the coordinator's AssetServer, the worker's hash-verified cache,
and a worker fetching a mesh it lacks for a job (real Zenoh on loopback)."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from pathlib import Path

import pytest

from coordinator.assets import AssetServer, dict_resolver, dir_resolver
from coordinator.dispatch import DispatchConfig, JobDone, JobFailed, JobSpec
from shared.errors import TransportError
from shared.evaluation import EvalRequest, EvalStatus, SimSettings
from shared.objects import ObjectSpec
from shared.transport import TransportConfig, open_session
from tests.farm.test_dispatch import Farm, of
from worker.assets import AssetCache, AssetError, sha256_bytes, zenoh_fetcher

pytestmark = pytest.mark.timeout(120)

MESH = b"o box\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n" * 7
MESH_SHA = hashlib.sha256(MESH).hexdigest()


def test_cache_fetches_once_verifies_and_repairs(tmp_path: Path) -> None:
    calls: list[str] = []

    def fetch(sha: str) -> bytes:
        calls.append(sha)
        return MESH

    cache = AssetCache(tmp_path / "c", fetch)
    p = cache.get(MESH_SHA, ".obj")
    assert p.read_bytes() == MESH and p.name == MESH_SHA + ".obj" and calls == [MESH_SHA]
    assert cache.get(MESH_SHA, ".obj") == p and calls == [MESH_SHA]  # cached
    # a fresh process finds the file, re-hashes it, and repairs a corrupt one
    p.write_bytes(b"corrupted")
    cache2 = AssetCache(tmp_path / "c", fetch)
    assert cache2.get(MESH_SHA, ".obj").read_bytes() == MESH and len(calls) == 2
    assert not list((tmp_path / "c").rglob(".part-*"))  # no partial files left


def test_cache_refuses_bytes_with_the_wrong_hash(tmp_path: Path) -> None:
    cache = AssetCache(tmp_path, lambda sha: b"something else")
    with pytest.raises(AssetError, match="arrived with hash"):
        cache.get(MESH_SHA)
    assert not cache.path_for(MESH_SHA).exists()
    with pytest.raises(AssetError, match="sha256"):
        cache.get("not-a-hash")


@pytest.fixture
def router(tmp_path: Path) -> Iterator[tuple[str, object]]:
    from shared.transport import free_tcp_endpoint

    ep = free_tcp_endpoint()
    s = open_session(TransportConfig.router(ep))
    yield ep, s
    s.close()


def test_asset_server_serves_verified_bytes_over_zenoh(router: tuple[str, object], tmp_path: Path) -> None:
    ep, rs = router
    bad_sha = "ab" * 32
    store = {MESH_SHA: MESH, bad_sha: b"bytes that do not hash to bad_sha"}
    server = AssetServer(rs, dict_resolver(store))  # type: ignore[arg-type]
    client = open_session(TransportConfig.client(ep))
    try:
        cache = AssetCache(tmp_path, zenoh_fetcher(client, timeout_s=5))
        assert cache.get(MESH_SHA).read_bytes() == MESH
        assert server.served == 1
        with pytest.raises(AssetError, match="unknown asset"):
            cache.get("cd" * 32)
        with pytest.raises(AssetError, match="store corrupt"):
            cache.get(bad_sha)
        assert server.missing == 2
    finally:
        server.close()
        # with the server gone there is no reply at all: a TransportError that says what to check
        try:
            with pytest.raises(TransportError, match="AssetServer"):
                AssetCache(tmp_path / "x", zenoh_fetcher(client, timeout_s=0.5)).get("ef" * 32)
        finally:
            client.close()


def test_dir_resolver(tmp_path: Path) -> None:
    (tmp_path / (MESH_SHA + ".obj")).write_bytes(MESH)
    r = dir_resolver(tmp_path)
    assert r(MESH_SHA) == MESH and r("00" * 32) is None


def test_worker_fetches_missing_mesh_by_hash_for_a_job(tmp_path: Path) -> None:
    farm = Farm(tmp_path, DispatchConfig(max_attempts=2))
    server = AssetServer(farm.session, dict_resolver({MESH_SHA: MESH}))
    try:
        farm.start_worker("w0", 1, "python:tests.worker.test_evaluators:plugin_mesh_size")
        farm.wait_joined("w0")
        obj = ObjectSpec(name="box", mass_kg=0.1, friction=0.5, mesh_sha256=MESH_SHA, mesh_format="obj")
        for i in range(2):
            req = EvalRequest(object_name="box", object_hash=MESH_SHA, params={"p1": 0.1}, seed=i, settings=SimSettings(time_limit_s=5))
            farm.dispatcher.submit(JobSpec(f"r/{i}", "c", "r", i, req, timeout_s=8, obj=obj))
        missing = EvalRequest(object_name="ghost", object_hash="ee" * 32, params={"p1": 0.1}, seed=9, settings=SimSettings(time_limit_s=5))
        farm.dispatcher.submit(JobSpec("r/9", "c", "r", 9, missing, timeout_s=8))
        farm.events_until(
            lambda evs: len(of(evs, JobDone)) == 2 and any(isinstance(e, JobFailed) and e.poisoned for e in evs),
            timeout=30,
        )
        done = of(farm.seen, JobDone)
        assert all(e.outcome.status is EvalStatus.OK and e.outcome.score == float(len(MESH) % 100) for e in done)
        assert server.served == 1  # the second job used the cache
        cached = tmp_path / "cache-w0" / MESH_SHA[:2] / (MESH_SHA + ".obj")
        assert cached.read_bytes() == MESH and sha256_bytes(cached.read_bytes()) == MESH_SHA
        failed = [e for e in of(farm.seen, JobFailed) if e.job_id == "r/9"]
        assert failed and all("unknown asset" in e.reason for e in failed)
    finally:
        server.close()
        farm.close()
