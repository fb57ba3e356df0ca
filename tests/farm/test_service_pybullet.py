"""A tiny campaign on the real simulator: coordinator + one `farm worker` running PyBullet
(fetching the catalogue mesh over Zenoh by hash), real BO engine and memory. ~10 s: default
selection."""

from __future__ import annotations

import time

from coordinator.demo import LocalFarm
from shared.protocol_control import ControlClient, StatusRequest, SubmitRequest

CAMPAIGN = """
name: tiny pybullet
objects: [box_small]
runs: 1
budget: {n_init: 3, n_infill: 0, n_final: 1}
attempts: 2
sim: {n_instances: 3, time_limit_s: 120}
seed: 2
"""


def test_tiny_pybullet_campaign():
    with LocalFarm(workers=1, evaluator="pybullet") as farm:
        farm.wait_for_workers(timeout_s=120)
        with ControlClient(farm.endpoint, timeout_s=20) as c:
            cid = c.request(SubmitRequest(text=CAMPAIGN)).campaign_id
            t0 = time.monotonic()
            while (st := c.request(StatusRequest(campaign_id=cid))).campaigns[0].state != "done":
                assert time.monotonic() - t0 < 300, farm.worker_logs()
                time.sleep(0.5)
        print(f"tiny pybullet campaign: {time.monotonic() - t0:.0f} s", st.campaigns[0].runs[0])
        store = farm.service.store
        ev = store.evaluations()
        print([(e.iteration, e.score, e.outcome.wall_s, e.outcome.evaluator, len(e.outcome.attempts), e.outcome.settings_fingerprint) for e in ev])
        assert store.get_run(f"{cid}/r000").status == "done", st.campaigns[0].runs[0].message
        assert len(ev) == 4
        assert all(e.outcome.evaluator.startswith("pybullet/sim-v") and e.outcome.status.value == "ok" for e in ev), [e.outcome for e in ev]
        assert all(len(e.outcome.attempts) == 2 and e.outcome.settings_fingerprint for e in ev)
        (res,) = store.run_results()
        assert 0.0 <= res.final_mean <= 100.0 and len(res.final_scores) == 1
