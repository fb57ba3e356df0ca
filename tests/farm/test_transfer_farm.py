"""The ``transfer`` condition end to end through LocalFarm (real Zenoh router, Dispatcher, DuckDB
memory, PointNet similarity, two real `farm worker` processes with the trivial evaluator): the
engine is a TransferRun over the 2 nearest known objects' finished runs, what it used is in
``runs.setup`` and its trust record in ``runs.bo_state``."""

from __future__ import annotations

import json

from coordinator.demo import LocalFarm
from shared.protocol_control import ControlClient
from tests.farm.localfarm_client import query, run_campaign

CAMPAIGN = """
name: transfer farm
known: [elbow_small, ball]
objects: [elbow_large]
known_runs: 2
runs: 1
conditions: [none, transfer]
sources_first: true
meta: {k: 2}
budget: {n_init: 6, n_infill: 2, n_final: 1}
attempts: 1
sim: {time_limit_s: 20}
seed: 17
"""


def _json(v):
    return json.loads(v) if isinstance(v, str) else v


def test_transfer_campaign_on_a_local_farm():
    with LocalFarm(workers=2, evaluator="trivial") as farm:
        farm.wait_for_workers(timeout_s=90)
        with ControlClient(farm.endpoint) as c:
            cid, st = run_campaign(c, CAMPAIGN)
            assert st.state == "done" and st.n_done == 6, st
            rows = query(c, f"SELECT run_id, object_name, condition, status, similar_object, setup, bo_state, bounds "
                            f"FROM runs WHERE campaign_id = '{cid}' ORDER BY run_id")
            assert all(r["status"] == "done" for r in rows)
            (tr,) = [r for r in rows if r["condition"] == "transfer"]
            setup, state = _json(tr["setup"]), _json(tr["bo_state"])
            assert tr["bounds"] is None and setup["condition"] == "transfer"
            assert sorted(x["object"] for x in setup["similar"]) == ["ball", "elbow_small"]
            used = {t["name"]: t for t in setup["transfer_sources"]}
            assert set(used) == {"ball", "elbow_small"}
            for t in used.values():  # 2 finished runs each, 6 + 2 search iterations per run
                assert t["n_runs"] == 2 and t["n_points"] == 16
            # the engine's snapshot is a TransferRun's: its sources and one weight record per infill proposal
            assert state["transfer"]["version"] == 1 and len(state["transfer"]["sources"]) == 4
            trust = state["transfer"]["trust"]
            assert [t["phase"] for t in trust] == ["infill", "infill"]
            assert all(abs(sum(t["weights"].values()) - 1.0) < 1e-9 for t in trust)
            n = query(c, f"SELECT count(*) AS n FROM run_results WHERE run_id = '{tr['run_id']}'")[0]["n"]
            assert n == 1
