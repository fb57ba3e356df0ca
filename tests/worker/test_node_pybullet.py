"""A real PyBullet evaluation through the farm: the worker fetches the catalogue mesh by hash
from the AssetServer and runs worker.sim.evaluate in a slot process. Slow (a real simulation)."""

from __future__ import annotations

from pathlib import Path

import pytest

from coordinator.assets import AssetServer
from coordinator.dispatch import DispatchConfig, JobDone, JobSpec
from shared.evaluation import EvalRequest, EvalStatus, SimSettings
from tests.farm.test_dispatch import Farm, n_done, of

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


def test_pybullet_job_through_a_worker(tmp_path: Path) -> None:
    from shared import catalogue
    from worker import sim
    name = catalogue.names()[0]
    spec = catalogue.get(name)
    farm = Farm(tmp_path, DispatchConfig(max_attempts=1))
    server = AssetServer(farm.session, lambda sha: catalogue.mesh_bytes(name) if sha == spec.mesh_sha256 else None)
    try:
        farm.start_worker("w0", 1, "pybullet")
        farm.wait_joined("w0")
        settings = SimSettings(attempts=1, n_instances=2, time_limit_s=400)
        req = EvalRequest(object_name=name, object_hash=spec.mesh_sha256, params=dict(sim.DEFAULT_POINT), seed=1, settings=settings)
        farm.dispatcher.submit(JobSpec("r/0", "c", "r", 0, req, timeout_s=420, obj=spec))
        farm.events_until(n_done(1), timeout=450)
        out = of(farm.seen, JobDone)[0].outcome
        assert out.status is EvalStatus.OK and out.score is not None and 0 <= out.score <= 100
        assert len(out.attempts) == 1 and out.evaluator.startswith("pybullet/sim-v")
        assert out.settings_fingerprint == settings.fingerprint()
        assert server.served == 1
    finally:
        server.close()
        farm.close()
