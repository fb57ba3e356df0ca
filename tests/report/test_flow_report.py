"""The tiny real flow, then the report: a coordinator and a worker process (trivial evaluator:
instant scores, everything else real: Zenoh on loopback, BO engine, bounds reducer, DuckDB)
optimise a known object, then its sibling without and with meta-learning; ``farm report`` on the
file the coordinator wrote must produce every figure and table, with the numbers SQL gives."""

from __future__ import annotations

import csv
import time
from pathlib import Path

import duckdb
import pytest
from typer.testing import CliRunner

from bofarm.cli import app

CAMPAIGN = """
name: flow
known: [elbow_small]
objects: [elbow_large]
source: {elbow_large: elbow_small}
known_runs: 2
runs: 2
conditions: [none, bounds]
sources_first: true
budget: {n_init: 6, n_infill: 4, n_final: 2}
attempts: 2
sim: {n_instances: 3, time_limit_s: 120}
seed: 3
"""


def _run_campaign(db: Path, timeout_s: float = 240.0) -> str:
    from coordinator.demo import LocalFarm
    from shared.protocol_control import ControlClient, StatusRequest, SubmitRequest

    with LocalFarm(db=db, workers=1, evaluator="trivial") as farm:
        farm.wait_for_workers(timeout_s=120)
        with ControlClient(farm.endpoint, timeout_s=30) as client:
            sub = client.request(SubmitRequest(text=CAMPAIGN, format="yaml", filename="flow.yaml"))
            assert sub.ok, sub.error
            req = StatusRequest(campaign_id=sub.campaign_id)
            t0 = time.monotonic()
            reply = client.request(req)
            while not reply.campaigns or reply.campaigns[0].state not in ("done", "cancelled"):
                if time.monotonic() - t0 > timeout_s:
                    pytest.fail(f"the flow campaign did not finish in {timeout_s} s:\n{farm.worker_logs()}")
                time.sleep(0.3)
                reply = client.request(req)
            assert reply.campaigns[0].state == "done"
            return sub.campaign_id


def test_tiny_flow_then_report(tmp_path: Path) -> None:
    db = tmp_path / "farm.duckdb"
    cid = _run_campaign(db)
    out = tmp_path / "report"
    res = CliRunner().invoke(app, ["report", "flow", "--out", str(out), "--db", str(db)])
    assert res.exit_code == 0, res.output
    assert "incomplete" not in res.output
    for name in ("fig5_iterations.png", "fig6_final_boxplot.png", "fig7_paired_means.png", "results.csv",
                 "results.md", "bounds.csv", "bounds.md", "tests.csv", "tests.md", "index.html"):
        assert (out / name).is_file(), name
    with (out / "results.csv").open() as f:
        rows = {(r["object_name"], r["condition"]): r for r in csv.DictReader(f)}
    con = duckdb.connect(str(db), read_only=True)
    try:
        want = con.execute(f"""
            WITH f AS (SELECT run_id, object_name, condition, avg(score) AS m FROM episodic
                       WHERE campaign_id = '{cid}' AND phase = 'final' AND status = 'ok' GROUP BY ALL)
            SELECT object_name, condition, count(*), avg(m), min(m), max(m) FROM f GROUP BY ALL""").fetchall()
        src = con.execute(f"SELECT DISTINCT similar_object FROM runs WHERE campaign_id = '{cid}' "
                          "AND condition = 'bounds'").fetchall()
    finally:
        con.close()
    assert {(o, c) for o, c, *_ in want} == {("elbow_small", "none"), ("elbow_large", "none"), ("elbow_large", "bounds")}
    for obj, cond, n, mean, lo, hi in want:
        r = rows[obj, cond]
        assert r["role"] == ("known" if obj == "elbow_small" else "target")
        assert int(r["n_runs"]) == n == 2
        assert (float(r["mean"]), float(r["worst"]), float(r["best"])) == pytest.approx((mean, lo, hi), rel=1e-12)
    assert src == [("elbow_small",)]
    with (out / "bounds.csv").open() as f:
        assert [r["object"] for r in csv.DictReader(f)] == ["default", "elbow_small"]
