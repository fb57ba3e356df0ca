"""A small real meta-learning campaign through LocalFarm: the coordinator service (Zenoh router,
Dispatcher, DuckDB memory, BORun, PointNet similarity, bounds reducer, bounding box) and two real
`farm worker` processes with the trivial evaluator, read back over the control protocol."""

from __future__ import annotations

import json

from coordinator.demo import LocalFarm
from shared.protocol_control import ControlClient
from tests.farm.localfarm_client import query, run_campaign

CAMPAIGN = """
name: meta farm
known: [elbow_small, ball]
objects: [elbow_large]
known_runs: 2
runs: 1
conditions: [none, bounds+seed, box]
sources_first: true
meta: {k: 2}
budget: {n_init: 6, n_infill: 2, n_final: 1}
attempts: 1
sim: {time_limit_s: 20}
seed: 13
"""


def test_meta_campaign_on_a_local_farm():
    with LocalFarm(workers=2, evaluator="trivial") as farm:
        farm.wait_for_workers(timeout_s=90)
        with ControlClient(farm.endpoint) as c:
            cid, st = run_campaign(c, CAMPAIGN)
            assert st.state == "done" and st.n_done == 7
            rows = query(
                c, f"SELECT run_id, object_name, condition, status, similar_object, similar_distance, bounds, setup, "
                   f"updated_at FROM runs WHERE campaign_id = '{cid}' ORDER BY run_id")
            assert len(rows) == 7 and all(r["status"] == "done" for r in rows)
            runs = {r["condition"] + ":" + r["object_name"]: r for r in rows if r["object_name"] == "elbow_large"}
            elbow_small = sorted(r["run_id"] for r in rows if r["object_name"] == "elbow_small")
            bs, box = runs["bounds+seed:elbow_large"], runs["box:elbow_large"]
            for r in (bs, box):
                setup = json.loads(r["setup"]) if isinstance(r["setup"], str) else r["setup"]
                r["setup"] = setup
                assert setup["candidates"] == ["ball", "elbow_small"] and not setup["pinned"]
                assert r["similar_object"] == setup["source"] == "elbow_small"
                assert abs(r["similar_distance"] - setup["distance"]) < 1e-9
            # bounds+seed: the bounds stored when elbow_small's runs completed, reused
            rb = query(c, "SELECT bounds_id, source_runs FROM reduced_bounds WHERE object_name = 'elbow_small' AND method = 'paper'")
            assert len(rb) == 1 and bs["setup"]["bounds_id"] == rb[0]["bounds_id"] and bs["setup"]["bounds_reused"]
            assert sorted(rb[0]["source_runs"]) == elbow_small
            assert len(bs["setup"]["seed_points"]) + len(bs["setup"]["seed_points_outside"]) == 2
            assert [x["object"] for x in box["setup"]["similar"]] == ["elbow_small", "ball"]
            # the targets' evaluations all came after the known runs were done
            ok = query(c, f"SELECT (SELECT min(created_at) FROM episodic WHERE campaign_id = '{cid}' AND object_name = 'elbow_large')"
                          f" >= (SELECT max(updated_at) FROM runs WHERE campaign_id = '{cid}' AND object_name <> 'elbow_large') AS ok")
            assert ok[0]["ok"] is True
            # run_results: one optimum per run
            n = query(c, f"SELECT count(*) AS n FROM run_results WHERE campaign_id = '{cid}'")[0]["n"]
            assert n == 7
