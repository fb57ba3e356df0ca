"""Issue 17, findings 5 and 6: campaign files that validate but wedge the farm, and campaigns
too large to submit or cancel. One validator (``coordinator.campaign.parse_campaign``) decides
for `farm submit --check`, the coordinator and (for the simulator settings) the worker."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from coordinator.campaign import MAX_CAMPAIGN_BYTES, MAX_RUNS, parse_campaign
from coordinator.demo import subprocess_env
from shared.errors import ConfigError, ProtocolError
from shared.protocol import Job, decode
from shared.protocol_control import ControlClient, ListRequest, StatusRequest, SubmitRequest, CancelRequest
from shared.transport import TransportConfig, open_session
from tests.security.attack import control_get, coordinator_process, farm_cmd, job_json

pytestmark = pytest.mark.timeout(300)

BASE = "name: t\nobjects: [elbow_large]\nbudget: {n_init: 2, n_infill: 0, n_final: 1}\n"
#: (campaign text, a string the refusal must contain: the offending field)
BAD = [
    (BASE + "sim: {time_limit_s: 700000}\n", "sim.time_limit_s"),
    (BASE + "sim: {time_limit_s: 1e300}\n", "sim.time_limit_s"),
    (BASE + "sim: {time_limit_s: .inf}\n", "sim.time_limit_s"),
    (BASE + "sim: {time_limit_s: .nan}\n", "sim.time_limit_s"),
    (BASE + "bo: {beta: 1e300}\n", "bo.beta"),
    (BASE + "priority: -.inf\n", "priority"),
    ("name: t\nobjects: [elbow_large, elbow_small, pipe_long, pipe_short]\nconditions: [none, seed, bounds]\nruns: 1000\n", "runs"),
    ("name: t\nobjects: [elbow_large]\nruns: 1000\nbudget: {n_init: 1000, n_infill: 10000, n_final: 1000}\n", "evaluations"),
    ("name: t\nobjects: [duck]\n", "duck"),
    ("name: t\nobjects: ['..']\n", "not an object name"),
    ('a: &a ["x","x","x","x","x","x","x","x","x","x"]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a,*a]\n'
     'c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b,*b]\nd: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c,*c]\n'
     'e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d,*d]\nf: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e,*e]\nname: t\nobjects: [elbow_large]\n',
     "more than"),
]


def test_check_and_coordinator_refuse_the_same_campaigns_naming_the_field(tmp_path: Path) -> None:
    with coordinator_process(tmp_path) as (ep, p, _log):
        s = open_session(TransportConfig.client(ep))
        try:
            for i, (text, field) in enumerate(BAD):
                f = tmp_path / f"bad{i}.yaml"
                f.write_text(text)
                chk = subprocess.run(farm_cmd("submit", str(f), "--check"), capture_output=True, text=True,
                                     timeout=60, env=subprocess_env())
                out = chk.stdout + chk.stderr
                assert chk.returncode != 0, f"--check accepted {text!r}: {out}"
                assert field in out and "Traceback" not in out, (text, out)
                t0 = time.monotonic()
                rep, _ = control_get(s, "submit", SubmitRequest(text=text).encode(), timeout=20)
                assert rep is not None, text
                assert rep["ok"] is False and field in rep["error"], (text, rep)
                assert time.monotonic() - t0 < 5
            # nothing was queued, the coordinator is fine
            lst, _ = control_get(s, "list", ListRequest().encode())
            assert lst is not None and lst["campaigns"] == []
            assert p.poll() is None
        finally:
            s.close()


def test_worker_refuses_a_job_with_an_unbounded_time_limit() -> None:
    body = job_json("ab" * 32)
    body["request"]["settings"]["time_limit_s"] = 700000.0
    with pytest.raises(ProtocolError, match="time_limit_s"):
        decode(json.dumps(body).encode(), Job)


def test_check_reads_no_huge_file(tmp_path: Path) -> None:
    big = tmp_path / "big.yaml"
    with big.open("wb") as f:
        f.write(b"name: t\nobjects: [elbow_large]\n# " + b"x" * (50 << 20) + b"\n")
    t0 = time.monotonic()
    chk = subprocess.run(farm_cmd("submit", str(big), "--check"), capture_output=True, text=True, timeout=60,
                         env=subprocess_env())
    assert chk.returncode != 0 and "larger than a campaign file may be" in chk.stderr + chk.stdout
    assert time.monotonic() - t0 < 20
    # a 1.1 MB value is not echoed back
    one = tmp_path / "one.yaml"
    one.write_text("name: " + "y" * (MAX_CAMPAIGN_BYTES - 100) + "\nobjects: [elbow_large]\n")
    chk = subprocess.run(farm_cmd("submit", str(one), "--check"), capture_output=True, text=True, timeout=60,
                         env=subprocess_env())
    assert chk.returncode != 0 and len(chk.stdout + chk.stderr) < 5000, len(chk.stdout + chk.stderr)


def test_largest_campaign_submits_and_cancels_quickly_and_durably(tmp_path: Path) -> None:
    """A 10,000-run campaign (the limit) is queued and cancelled in seconds, and after a SIGKILL
    right after the cancel reply, the restarted coordinator holds it cancelled, nothing running
    (on main: cancelling took ~100 s for 3,000 runs, with a write per run)."""
    from shared import catalogue

    objs = catalogue.names()[:10]
    text = (f"name: huge\nobjects: [{', '.join(objs)}]\nruns: {MAX_RUNS // 10}\n"
            "budget: {n_init: 2, n_infill: 0, n_final: 1}\n")
    assert parse_campaign(text).n_runs == MAX_RUNS
    db = tmp_path / "farm.duckdb"
    with coordinator_process(tmp_path, db=db) as (ep, p, _log):
        with ControlClient(ep, timeout_s=120) as c:
            t0 = time.monotonic()
            rep = c.request(SubmitRequest(text=text))
            t_submit = time.monotonic() - t0
            assert rep.ok, rep.error
            cid = rep.campaign_id
            time.sleep(2.0)  # let the runs start (their rows are written in a few transactions)
            t0 = time.monotonic()
            can = c.request(CancelRequest(campaign_id=cid))
            t_cancel = time.monotonic() - t0
            assert can.ok, can.error
            assert can.cancelled_runs == MAX_RUNS
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    print(f"submit of {MAX_RUNS} runs: {t_submit:.2f} s; cancel: {t_cancel:.2f} s (incl. the round trip)")
    assert t_cancel < 10, t_cancel  # generous for a loaded CI machine; benchmarks/ has the figure
    with coordinator_process(tmp_path, db=db) as (ep, p, _log):
        with ControlClient(ep, timeout_s=60) as c:
            st = c.request(StatusRequest(campaign_id=cid))
            assert st.ok, st.error
            info = st.campaigns[0]
            assert info.state == "cancelled" and info.n_runs == MAX_RUNS and info.n_done == MAX_RUNS, info


def test_put_runs_in_one_statement_equals_put_run(tmp_path: Path) -> None:
    """The batched run rows (a campaign's runs started in one loop step) read back exactly as
    rows written one by one, and an existing run keeps its created_at."""
    from memory import MemoryStore
    from memory.records import CampaignRecord, RunRecord

    with MemoryStore.open(tmp_path / "m.duckdb") as store:
        store.put_campaign(CampaignRecord(campaign_id="c", name="c", status="queued", config={}))
        recs = [RunRecord(run_id=f"c/r{i}", campaign_id="c", object_name="elbow_large", condition="bounds",
                          seed=i, status="running", bounds={"p1": (0.1, 0.2)} if i % 2 else None,
                          similar_object="elbow_small" if i % 2 else None, similar_distance=0.5 if i % 2 else None,
                          setup={"k": [1, 2]} if i else None, bo_state={"s": i}) for i in range(4)]
        store.put_run(recs[0])
        first = store.get_run("c/r0")
        store.put_runs(recs)
        for r in recs:
            got = store.get_run(r.run_id)
            assert got is not None
            assert got.model_dump(exclude={"created_at", "updated_at"}) == r.model_dump(exclude={"created_at", "updated_at"})
        assert store.get_run("c/r0").created_at == first.created_at  # type: ignore[union-attr]
        assert store.end_campaign("c", "cancelled", "cancelled", "cancelled",
                                  [RunRecord(run_id="c/r9", campaign_id="c", object_name="x", condition="none", seed=9,
                                             status="cancelled", status_reason="cancelled")]) == 5
        assert {r.status for r in store.list_runs(campaign_id="c")} == {"cancelled"}
        assert store.get_campaign("c").status == "cancelled"  # type: ignore[union-attr]
