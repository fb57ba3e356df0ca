"""Issue 8's multi-host test, campaign level, with real separate network stacks.

Three hosts in namespaces the test creates (tests/netns/netlab.py, 10.213.0.x only inside them):

- ``coord`` runs the real ``farm coordinator --db FILE --listen tls/10.213.0.1:7447 --security``
  (mutual TLS + access control, a real DuckDB file); the operator ``alice`` runs ``farm submit``
  and ``farm status`` over mutual TLS from the same host;
- ``w1`` and ``w2`` run the real ``farm worker --connect tls/... --security ... --lease-s 3`` with
  a ``command:`` evaluator that takes 1.5 s (tests/netns/slow_eval.py), one slot each.

While w1 is evaluating, its link is cut silently (``ip link set ... down`` on the switch side):
the coordinator loses w1 after its lease and re-dispatches the job (to w2, or to w1 once it
rejoins if w2 is still busy); the link is restored
and w1 rejoins and serves again; the campaign completes, and after the coordinator has stopped
the DuckDB file holds exactly runs x budget evaluations, one per (run, iteration), all OK.
Finally the coordinator is restarted on the same file and both workers rejoin it by themselves.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import sys
import time
from pathlib import Path

import pytest
import yaml

from shared.security import create_certificates
from tests.netns.netlab import NetLab, Proc

ROOT = Path(__file__).resolve().parents[2]
LEASE_S = float(os.environ.get("BOFARM_NETNS_LEASE_S", "3"))  # the workers' --lease-s
EVAL_S = 1.5
RUNS, N_INIT, N_INFILL, N_FINAL = 2, 3, 1, 1
EXPECTED = RUNS * (N_INIT + N_INFILL + N_FINAL)


def _write(path: Path, doc: dict) -> Path:
    path.write_text(yaml.safe_dump(doc))
    return path


def _tls(pki: Path, me: str) -> dict:
    return {"root_ca": str(pki / "ca.pem"), "cert": str(pki / f"{me}.pem"), "key": str(pki / f"{me}.key"), "mtls": True}


def _farm(*args: str) -> list[str]:
    return [sys.executable, "-m", "bofarm", *args]


def _log_lines(p: Proc) -> list[dict]:
    out = []
    for line in list(p.stderr):
        try:
            d = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(d, dict) and "msg" in d:
            out.append(d)
    return out


def _wait_log(p: Proc, pattern: str, timeout: float, after: int = 0) -> tuple[int, dict] | None:
    """The first JSON log line of ``p`` (index >= ``after``) whose msg matches ``pattern``."""
    end = time.monotonic() + timeout
    rx = re.compile(pattern)
    while time.monotonic() < end:
        for i, d in enumerate(_log_lines(p)):
            if i >= after and rx.search(d["msg"]):
                return i, d
        if p.popen.poll() is not None:
            return None
        time.sleep(0.05)
    return None


def _starts(log: Path) -> list[tuple[str, int, float]]:
    if not log.exists():
        return []
    rows = []
    for line in log.read_text().splitlines():
        _, job, attempt, t = line.split()
        rows.append((job, int(attempt), float(t)))
    return rows


@pytest.mark.timeout(120)
def test_campaign_over_tls_survives_a_cut_worker_host(netlab: NetLab, tmp_path: Path) -> None:
    pki = tmp_path / "pki"
    coord, h1, h2 = netlab.add_host("coord"), netlab.add_host("w1"), netlab.add_host("w2")
    create_certificates(pki, coordinator_hosts=[coord.addr], workers=["w1", "w2"], operators=["alice"])
    ep = f"tls/{coord.addr}:7447"
    coord_sec = _write(tmp_path / "coordinator.yaml", {"security": {
        "tls": _tls(pki, "coordinator"), "access_control": {"workers": ["w1", "w2"], "operators": ["alice"]}}})
    alice_sec = _write(tmp_path / "alice.yaml", {"security": {"tls": _tls(pki, "operator.alice")}})
    db = tmp_path / "farm.duckdb"
    env = dict(os.environ, PYTHONPATH=str(ROOT), RUST_LOG="off")

    c = netlab.spawn(coord, _farm("--log-json", "-v", "coordinator", "--db", str(db), "--listen", ep,
                                  "--security", str(coord_sec)), name="coordinator", env=env, cwd=ROOT)
    workers: dict[str, Proc] = {}
    marks = {w: tmp_path / f"{w}.starts" for w in ("w1", "w2")}
    for host in (h1, h2):
        w = host.name
        sec = _write(tmp_path / f"worker-{w}.yaml", {"security": {"tls": _tls(pki, f"worker.{w}")}})
        evaluator = "command:" + shlex.join([sys.executable, str(ROOT / "tests/netns/slow_eval.py"), str(marks[w]), str(EVAL_S)])
        workers[w] = netlab.spawn(host, _farm("--log-json", "-v", "worker", "--connect", ep, "--worker-id", w,
                                              "--security", str(sec), "--lease-s", str(LEASE_S), "--evaluator", evaluator,
                                              "--cache-dir", str(tmp_path / f"cache-{w}"), "--connect-timeout-s", "60"),
                                  name=w, env=env, cwd=ROOT)
    diag = lambda: "\n".join(p.diagnostics() for p in (c, *workers.values()))  # noqa: E731
    for w in ("w1", "w2"):
        assert _wait_log(c, rf"worker {w} joined", 60), diag()
    for p in workers.values():  # the version hello passed access control (else a warning)
        assert _wait_log(p, r"ready: 1 slots", 10), p.diagnostics()
        assert not [d for d in _log_lines(p) if "version hello" in d["msg"]], p.diagnostics()

    camp = _write(tmp_path / "camp.yaml", {
        "name": "netns", "objects": ["box_small"], "runs": RUNS, "conditions": ["none"], "attempts": 2, "seed": 5,
        "budget": {"n_init": N_INIT, "n_infill": N_INFILL, "n_final": N_FINAL},
        "bo": {"failure_policy": "impute_worst"},
    })
    res = netlab.run(coord, _farm("submit", str(camp), "--connect", ep, "--security", str(alice_sec)), timeout=60, env=env, cwd=ROOT)
    assert res.returncode == 0, res.stderr + diag()
    cid = res.stdout.strip().splitlines()[-1]

    # cut w1's link while it is evaluating
    end = time.monotonic() + 30
    while not _starts(marks["w1"]) and time.monotonic() < end:
        time.sleep(0.05)
    assert _starts(marks["w1"]), "w1 never started an evaluation\n" + diag()
    n_before = len(_log_lines(c))
    time.sleep(0.3)
    t_cut = time.monotonic()
    netlab.cut(h1)
    cut_job = _starts(marks["w1"])[-1][0]
    lost = _wait_log(c, r"worker w1 lost", LEASE_S + 10, after=n_before)
    assert lost, "the coordinator never noticed the silent worker host\n" + diag()
    detect_s = time.monotonic() - t_cut  # an upper bound (polling), fine for the lease check
    redo = _wait_log(c, rf"job {re.escape(cut_job)} attempt \d+ on w1 failed .*re-dispatching", 5, after=n_before)
    assert redo, f"{cut_job} was not re-dispatched\n" + diag()
    time.sleep(0.5)
    t_up = time.monotonic()
    netlab.restore(h1)
    assert _wait_log(c, r"worker w1 joined", 30, after=lost[0]), "w1 did not rejoin\n" + diag()
    rejoin_s = time.monotonic() - t_up

    # the campaign completes
    state, end = None, time.monotonic() + 90
    while time.monotonic() < end:
        st = netlab.run(coord, _farm("status", cid, "--json", "--connect", ep, "--security", str(alice_sec)), timeout=30, env=env, cwd=ROOT)
        if st.returncode == 0:
            info = json.loads(st.stdout)["campaigns"][0]
            state = info["state"]
            if state in ("done", "failed", "cancelled"):
                break
        time.sleep(0.5)
    assert state == "done", f"campaign ended as {state}\n" + diag()
    assert info["evaluations"] == info["planned_evaluations"] == EXPECTED, info

    c.stop(timeout=20)
    assert c.popen.returncode == 0, diag()

    import duckdb

    con = duckdb.connect(str(db), read_only=True)
    try:
        n, distinct, ok = con.execute(
            "SELECT count(*), count(DISTINCT (run_id, iteration)), count(*) FILTER (WHERE status = 'ok') "
            "FROM episodic WHERE campaign_id = ?", [cid]).fetchone()
        by_worker = dict(con.execute(
            "SELECT worker_id, count(*) FROM episodic WHERE campaign_id = ? GROUP BY ALL", [cid]).fetchall())
        n_runs = con.execute("SELECT count(*) FROM runs WHERE campaign_id = ?", [cid]).fetchone()[0]
        cut_run, cut_iteration = cut_job.rsplit("/", 1)
        cut_stored = con.execute(
            "SELECT attempt_id, worker_id FROM episodic WHERE run_id = ? AND iteration = ?",
            [cut_run, int(cut_iteration.split(".", 1)[0])]).fetchall()
    finally:
        con.close()
    # restart the coordinator on the same file: both workers (which kept retrying) rejoin
    c2 = netlab.spawn(coord, _farm("--log-json", "-v", "coordinator", "--db", str(db), "--listen", ep,
                                   "--security", str(coord_sec)), name="coordinator-2", env=env, cwd=ROOT)
    t_serving = None
    end = time.monotonic() + 60
    while t_serving is None and time.monotonic() < end and c2.popen.poll() is None:
        if any("coordinator on" in line for line in list(c2.stderr)):
            t_serving = time.monotonic()
        time.sleep(0.02)
    assert t_serving is not None, c2.diagnostics()
    for w in ("w1", "w2"):
        assert _wait_log(c2, rf"worker {w} joined", 10), c2.diagnostics()
    restart_rejoin_s = time.monotonic() - t_serving  # <= 0 when they rejoined during its start-up
    c2.stop(timeout=20)
    assert c2.popen.returncode == 0, c2.diagnostics()
    for p in workers.values():
        p.stop(timeout=20)
        assert p.popen.returncode == 0, p.diagnostics()

    s1, s2 = _starts(marks["w1"]), _starts(marks["w2"])
    print(f"\n[netns campaign] lease {LEASE_S:g} s: silent w1 lost after <= {detect_s:.2f} s, rejoined "
          f"<= {rejoin_s:.2f} s after its link came back; {n} evaluations in the memory by {by_worker}; "
          f"starts w1 {len(s1)}, w2 {len(s2)}; after a coordinator restart both workers rejoined "
          f"{restart_rejoin_s:+.2f} s after it announced it was serving")
    assert (n, distinct, ok, n_runs) == (EXPECTED, EXPECTED, EXPECTED, RUNS), (n, distinct, ok, n_runs)
    # the job cut on w1 was started again (a later attempt: on w2, or on w1 once it rejoined if w2
    # was busy) and that later attempt is the stored one: one row (a re-dispatch is not a new
    # evaluation of the iteration, so its record attempt id stays 0), by the worker that ran it
    redone = [(s[1], w) for w, log in (("w1", s1), ("w2", s2)) for s in log if s[0] == cut_job and s[1] >= 2]
    assert redone, (cut_job, s1, s2)
    assert cut_stored == [(0, max(redone)[1])], (cut_job, cut_stored, s1, s2)
    # after rejoining, w1 served again (unless the campaign had no job left for it)
    assert [s for s in s1 if s[2] > t_up] or len(s1) + len(s2) - 1 == EXPECTED, (s1, s2)
    assert detect_s <= LEASE_S + 1.5
    assert restart_rejoin_s <= 1.5
