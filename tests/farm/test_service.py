"""End to end: the real coordinator service (Zenoh router, Dispatcher, DuckDB memory, BORun,
bounds reducer) with real `farm worker` processes running the trivial evaluator, driven through
the control protocol and the CLI (typer's CliRunner)."""

from __future__ import annotations

import json
import logging
import time

import pytest
from typer.testing import CliRunner

from bofarm.cli import app
from coordinator.demo import LocalFarm
from shared.errors import TransportError
from shared.protocol_control import ControlClient, StatusRequest

CAMPAIGN = """
name: e2e
known: [elbow_small]
objects: [elbow_large]
known_runs: 2
runs: 1
conditions: [none, bounds]
source: {elbow_large: elbow_small}
sources_first: true
budget: {n_init: 6, n_infill: 2, n_final: 2}
attempts: 2
sim: {time_limit_s: 20}
seed: 4
"""

runner = CliRunner()


def cli(*args):
    """Invoke the CLI; restore the root logger afterwards (the CLI points it at CliRunner's
    stream, which is closed once the command returns)."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        return runner.invoke(app, [str(a) for a in args])
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)


def wait_done(endpoint, cid, timeout_s=150.0):
    t0 = time.monotonic()
    with ControlClient(endpoint) as c:
        while time.monotonic() - t0 < timeout_s:
            st = c.request(StatusRequest(campaign_id=cid))
            if st.campaigns[0].state in ("done", "cancelled"):
                return st
            time.sleep(0.3)
    raise AssertionError(f"campaign {cid} not done after {timeout_s} s: {st}")


@pytest.fixture(scope="module")
def farm():
    with LocalFarm(workers=2, evaluator="trivial") as f:
        f.wait_for_workers(timeout_s=90)
        yield f


def test_multi_worker_campaign_via_cli(farm, tmp_path):
    path = tmp_path / "e2e.yaml"
    path.write_text(CAMPAIGN)
    res = cli("submit", path, "--connect", farm.endpoint)
    assert res.exit_code == 0, res.output
    cid = res.output.strip()
    # bad input while it runs: an unknown object (only the coordinator knows), a malformed file,
    # raw malformed control messages
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nobjects: [elbow_large, no_such_thing]\n")
    res = cli("submit", bad, "--connect", farm.endpoint)
    assert res.exit_code == 1 and "objects[1]: unknown object 'no_such_thing'" in res.output
    bad.write_text("name: bad\nobjects: [elbow_large]\nbudget: {n_init: -3}\n")
    res = cli("submit", bad, "--connect", farm.endpoint)
    assert res.exception is not None and "budget.n_init" in str(res.exception)
    from shared import keys

    with ControlClient(farm.endpoint) as c:
        for payload in (b"\xff\xfe", b'{"v": 1, "kind": "submit", "text": 3}', b"[]" * 10):
            (rep,) = list(c._session.get(keys.control("submit"), payload=payload, timeout=5))
            msg = json.loads(rep.ok.payload.to_bytes())
            assert msg["kind"] == "error_reply" and msg["ok"] is False

    st = wait_done(farm.endpoint, cid)
    camp = st.campaigns[0]
    assert camp.state == "done" and camp.n_done == 4 and camp.evaluations == 40
    store = farm.service.store
    evals = store.evaluations()
    mine = [e for e in evals if e.campaign_id == cid]
    assert len(mine) == 40 and len({(e.run_id, e.iteration, e.attempt_id) for e in mine}) == 40
    assert all(e.outcome.evaluator.startswith("trivial") and e.worker_id in ("local-w0", "local-w1") for e in mine)
    assert {e.worker_id for e in mine} == {"local-w0", "local-w1"}  # both workers took jobs
    runs = {r.run_id.rsplit("/", 1)[1]: r for r in store.list_runs(campaign_id=cid)}
    assert runs["r003"].condition == "bounds" and runs["r003"].similar_object == "elbow_small"
    assert runs["r003"].bounds is not None and runs["r002"].bounds is None
    assert store.latest_reduced_bounds("elbow_small") is not None
    assert len([r for r in store.run_results() if r.campaign_id == cid]) == 4

    # status / list / query through the CLI
    res = cli("status", cid, "--connect", farm.endpoint, "--json")
    assert res.exit_code == 0 and json.loads(res.output)["campaigns"][0]["n_done"] == 4
    res = cli("status", "--connect", farm.endpoint)
    assert res.exit_code == 0 and "local-w0" in res.output and cid in res.output
    res = cli("list", "--connect", farm.endpoint, "--json")
    assert cid in [c["campaign_id"] for c in json.loads(res.output)["campaigns"]]
    res = cli("query", "SELECT condition, count(*) AS n FROM episodic GROUP BY 1 ORDER BY 1", "--connect", farm.endpoint, "--format", "csv")
    assert res.exit_code == 0 and res.output.splitlines()[0] == "condition,n"
    res = cli("query", "DELETE FROM episodic", "--connect", farm.endpoint)
    assert res.exception is not None and "read-only" in str(res.exception)
    res = cli("query", "SELECT * FROM episodic", "--connect", farm.endpoint, "--format", "json", "--limit", "3")
    assert res.exit_code == 0 and len(json.loads(res.output.splitlines()[0])) == 3
    res = cli("cancel", cid, "--connect", farm.endpoint)
    assert res.exit_code == 1 and "already done" in res.output


def test_cancel_a_running_campaign(farm, tmp_path):
    path = tmp_path / "long.yaml"
    path.write_text("name: long\nobjects: [pipe_long]\nruns: 3\nbudget: {n_init: 10, n_infill: 20, n_final: 5}\nsim: {time_limit_s: 20}\n")
    res = cli("submit", path, "--connect", farm.endpoint, "--json")
    cid = json.loads(res.output)["campaign_id"]
    res = cli("cancel", cid, "--connect", farm.endpoint)
    assert res.exit_code == 0 and "3 run(s) stopped" in res.output
    st = wait_done(farm.endpoint, cid, 10)
    assert st.campaigns[0].state == "cancelled"
    assert all(r.state == "cancelled" for r in st.campaigns[0].runs)


def test_no_coordinator_is_said_clearly(tmp_path):
    from shared.transport import free_tcp_endpoint

    ep = free_tcp_endpoint()
    res = cli("status", "--connect", ep)
    assert isinstance(res.exception, TransportError)
    assert f"no coordinator answered on {ep}: is it running" in str(res.exception)
    assert "access denied" in str(res.exception)


def test_query_reads_the_file_when_no_coordinator_runs(tmp_path):
    from memory import MemoryStore
    from shared.transport import free_tcp_endpoint

    db = tmp_path / "m.duckdb"
    MemoryStore.open(db).close()
    ep = free_tcp_endpoint()
    res = cli("query", "SELECT 1 AS one, 'x' AS s", "--db", db, "--connect", ep, "--format", "json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == [{"one": 1, "s": "x"}]
    res = cli("query", "SELECT * FROM range(10)", "--db", db, "--connect", ep, "--format", "csv", "--limit", "3")
    assert res.stdout.splitlines() == ["range", "0", "1", "2"] and "limited to 3 rows" in res.output
    res = cli("query", "DROP TABLE episodic", "--db", db, "--connect", ep)
    assert "only read-only SELECT" in str(res.exception)
    res = cli("query", "SELECT 1; SELECT 2", "--db", db, "--connect", ep)
    assert "exactly one statement" in str(res.exception)
    res = cli("query", "SELECT 1", "--db", tmp_path / "none.duckdb", "--connect", ep)
    assert "no memory file" in str(res.exception)


@pytest.mark.parametrize("command", ["coordinator", "submit", "status", "cancel", "list", "query", "demo", "info"])
def test_help_everywhere(command):
    res = cli(command, "--help")
    assert res.exit_code == 0 and "Usage" in res.output


def test_status_watch_ends_with_the_campaign(farm, tmp_path):
    path = tmp_path / "w.yaml"
    path.write_text("name: watch\nobjects: [ball]\nbudget: {n_init: 3, n_infill: 0, n_final: 1}\nsim: {time_limit_s: 20}\n")
    cid = cli("submit", path, "--connect", farm.endpoint).output.strip()
    res = cli("status", cid, "--watch", "--interval", "0.3", "--connect", farm.endpoint)
    assert res.exit_code == 0 and "done" in res.output and "ball" in res.output


def test_coordinator_behind_an_external_router():
    """`farm coordinator --connect`: the coordinator is a client of a separate router; workers
    and the CLI reach it through that router."""
    with LocalFarm(workers=1, evaluator="trivial", external_router=True) as f:
        assert f.service.transport.mode.value == "client"
        f.wait_for_workers(timeout_s=90)
        with ControlClient(f.endpoint) as c:
            from shared.protocol_control import SubmitRequest

            cid = c.request(SubmitRequest(text="name: ext\nobjects: [cone]\nbudget: {n_init: 3, n_infill: 1, n_final: 1}\nsim: {time_limit_s: 20}\n")).campaign_id
        st = wait_done(f.endpoint, cid, 90)
        assert st.campaigns[0].evaluations == 5 and st.campaigns[0].n_done == 1


def test_sigkill_a_worker_mid_campaign_job_redone_elsewhere():
    """A worker process killed mid-evaluation: its job is re-dispatched to the other worker and
    the campaign ends with exactly the planned evaluations, each recorded once."""
    import signal as sig

    with LocalFarm(workers=2, evaluator="trivial:0.4") as f:
        f.wait_for_workers(timeout_s=90)
        with ControlClient(f.endpoint) as c:
            from shared.protocol_control import SubmitRequest

            cid = c.request(SubmitRequest(text="name: kill\nobjects: [wedge]\nruns: 2\nbudget: {n_init: 4, n_infill: 2, n_final: 2}\nsim: {time_limit_s: 20}\n")).campaign_id
            t0 = time.monotonic()
            while not any(w.busy for w in c.request(StatusRequest()).workers if w.worker_id == "local-w0"):
                assert time.monotonic() - t0 < 60
                time.sleep(0.05)
        f.procs[0].send_signal(sig.SIGKILL)
        st = wait_done(f.endpoint, cid, 120)
        assert st.campaigns[0].evaluations == 16 and st.campaigns[0].n_done == 2
        mine = [e for e in f.service.store.evaluations() if e.campaign_id == cid]
        assert len(mine) == 16 and len({(e.run_id, e.iteration) for e in mine}) == 16
        assert f.service.dispatcher.stats().failed_attempts >= 1  # the killed worker's job
        assert all(r.status == "done" for r in f.service.store.list_runs(campaign_id=cid))
