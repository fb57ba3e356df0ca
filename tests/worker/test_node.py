"""The worker process: refuses malformed jobs itself, enforces the time limit (kills and restarts
the slot process), survives a crashing slot, and shuts down cleanly on SIGTERM (finishing or
handing back its job). Real `farm worker` processes on loopback Zenoh."""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from coordinator.dispatch import DispatchConfig, JobDone, JobFailed, JobSpec, WorkerLost
from shared import keys
from shared.evaluation import EvalRequest, EvalStatus, SimSettings
from shared.protocol import PROTOCOL_VERSION, JobRejected, JobResult, decode
from tests.farm.test_dispatch import Farm, make_job, n_done, of

pytestmark = pytest.mark.timeout(120)
PLUG = "python:tests.worker.test_evaluators:"


@pytest.fixture
def farm(tmp_path: Path) -> Iterator[Farm]:
    f = Farm(tmp_path, DispatchConfig(max_attempts=3, late_reply_grace_s=5.0, handback_backoff_s=0.1))
    try:
        yield f
    finally:
        f.close()


def sleep_job(i: int, sleep_s: float, time_limit_s: float) -> JobSpec:
    req = EvalRequest(object_name="box", params={"p1": sleep_s}, seed=i, settings=SimSettings(time_limit_s=time_limit_s))
    return JobSpec(job_id=f"r/{i}", campaign_id="c", run_id="r", iteration=i, request=req, timeout_s=time_limit_s + 3)


def raw_get(farm: Farm, key: str, payload: bytes) -> list[tuple[bool, bytes]]:
    out = []
    for r in farm.session.get(key, payload=payload, timeout=5):
        out.append((True, r.ok.payload.to_bytes()) if r.ok is not None else (False, r.err.payload.to_bytes()))
    return out


def test_worker_refuses_malformed_jobs_and_keeps_serving(farm: Farm) -> None:
    farm.start_worker("w0", 1)
    farm.wait_joined("w0")
    key = keys.slot_job("w0", 0)
    cases = {
        b"{not json": "not valid JSON",
        json.dumps({"v": PROTOCOL_VERSION + 1, "kind": "job"}).encode(): f"protocol version {PROTOCOL_VERSION + 1}",
        json.dumps({"v": PROTOCOL_VERSION, "kind": "result"}).encode(): "expected a 'job' message",
        json.dumps({"v": PROTOCOL_VERSION, "kind": "job", "job_id": "x"}).encode(): "Field required",
    }
    for payload, marker in cases.items():
        replies = raw_get(farm, key, payload)
        assert len(replies) == 1 and replies[0][0] is False
        msg = decode(replies[0][1])
        assert isinstance(msg, JobRejected) and marker in msg.reason, msg
    # a slot that does not exist
    replies = raw_get(farm, keys.slot_job("w0", 5), b"{}")
    assert replies and replies[0][0] is False and "no slot 5" in decode(replies[0][1]).reason  # type: ignore[attr-defined]
    # a well-formed job still gets a proper result, through the dispatcher too
    farm.dispatcher.submit(make_job(1))
    farm.events_until(n_done(1), timeout=15)
    assert of(farm.seen, JobDone)[0].outcome.status is EvalStatus.OK


def test_time_limit_kills_slot_and_replies_timeout_then_slot_recovers(farm: Farm) -> None:
    farm.start_worker("w0", 1, PLUG + "plugin_sleep")
    farm.wait_joined("w0")
    t0 = time.monotonic()
    farm.dispatcher.submit(sleep_job(0, sleep_s=30.0, time_limit_s=0.5))
    farm.dispatcher.submit(sleep_job(1, sleep_s=0.0, time_limit_s=5.0))
    farm.events_until(n_done(2), timeout=30)
    first, second = of(farm.seen, JobDone)
    assert first.job_id == "r/0" and first.outcome.status is EvalStatus.TIMEOUT and first.outcome.score is None
    assert "time limit" in (first.outcome.failure_reason or "")
    assert 0.5 <= first.outcome.wall_s < 3.0
    assert second.outcome.status is EvalStatus.OK and second.outcome.score == 42.0
    assert time.monotonic() - t0 < 15
    assert not of(farm.seen, JobFailed)  # a timeout is data, not a failed attempt
    # the slot restarted (its watchdog ended the process): the second job was served afterwards


def test_crashing_slot_fails_the_attempt_and_is_restarted(farm: Farm) -> None:
    """A slot process that dies mid-evaluation cannot reply (it owns the job's query): the get
    ends without a reply -> failed attempt, redone; a job that crashes every time is poisoned
    after max_attempts. The slot is restarted and serves the next job."""
    farm.start_worker("w0", 1, PLUG + "plugin_crash")
    farm.wait_joined("w0")
    farm.dispatcher.submit(sleep_job(0, sleep_s=1.0, time_limit_s=5.0))  # p1 > 0: os._exit(7)
    farm.dispatcher.submit(sleep_job(1, sleep_s=0.0, time_limit_s=5.0))
    farm.events_until(lambda evs: bool(of(evs, JobDone)) and any(isinstance(e, JobFailed) and e.poisoned for e in evs), timeout=60)
    failed = [e for e in of(farm.seen, JobFailed) if e.job_id == "r/0"]
    assert [e.poisoned for e in failed] == [False, False, True]
    assert all("no reply" in e.reason for e in failed)
    done = of(farm.seen, JobDone)
    assert [e.job_id for e in done] == ["r/1"] and done[0].outcome.status is EvalStatus.OK
    log = (farm.tmp / "w0.log").read_text()
    assert "exit code 7" in log  # the parent says why it restarted the slot


def test_sigterm_finishes_the_running_job_and_exits_cleanly(farm: Farm) -> None:
    p = farm.start_worker("w0", 1, PLUG + "plugin_env_sleep", "--drain-s", "10", env={"BOFARM_TEST_SLEEP_S": "1.0"})
    farm.wait_joined("w0")
    farm.dispatcher.submit(make_job(0))
    farm.wait_for(lambda: farm.dispatcher.in_flight() == 1, 10, "job in flight")
    time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    farm.events_until(lambda evs: bool(of(evs, WorkerLost)), timeout=20)
    assert p.wait(timeout=10) == 0
    done = of(farm.seen, JobDone)
    assert len(done) == 1 and done[0].worker_id == "w0" and done[0].outcome.score == 7.0
    assert not of(farm.seen, JobFailed)
    # the job finished before the worker left
    assert farm.seen.index(done[0]) < farm.seen.index(of(farm.seen, WorkerLost)[0])


def test_sigterm_hands_back_a_long_job_which_is_redone_elsewhere(farm: Farm) -> None:
    p = farm.start_worker("w0", 1, PLUG + "plugin_env_sleep", "--drain-s", "0.3", env={"BOFARM_TEST_SLEEP_S": "30"})
    farm.wait_joined("w0")
    farm.dispatcher.submit(make_job(0, time_limit_s=60.0))
    farm.wait_for(lambda: farm.dispatcher.in_flight() == 1, 10, "job in flight")
    farm.start_worker("w1", 1, PLUG + "plugin_env_sleep", env={"BOFARM_TEST_SLEEP_S": "0"})
    farm.wait_joined("w1")
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=15) == 0
    assert time.monotonic() - t0 < 8  # did not wait for the 30 s evaluation
    farm.events_until(n_done(1), timeout=20)
    done = of(farm.seen, JobDone)
    assert done[0].worker_id == "w1" and done[0].attempt_id == 2
    assert not of(farm.seen, JobFailed)  # a hand-back is not a failure
    assert farm.dispatcher.stats().handed_back == 1


def test_reply_is_a_typed_result_with_echo(farm: Farm) -> None:
    """The raw reply of a slot is a JobResult echoing the job (what the dispatcher checks)."""
    farm.start_worker("w0", 1)
    farm.wait_joined("w0")
    spec = make_job(3)
    from shared.protocol import Job

    job = Job(
        campaign_id=spec.campaign_id, run_id=spec.run_id, iteration=spec.iteration, job_id=spec.job_id,
        attempt_id=4, request=spec.request, deadline_s=spec.timeout_s,
    )
    replies = raw_get(farm, keys.slot_job("w0", 0), job.encode())
    assert len(replies) == 1 and replies[0][0]
    res = decode(replies[0][1], JobResult)
    assert isinstance(res, JobResult)
    assert (res.job_id, res.attempt_id, res.worker_id, res.slot, res.params) == ("r/3", 4, "w0", 0, spec.request.params)
    assert res.disposition == "done" and res.outcome is not None and res.outcome.status is EvalStatus.OK


def test_command_evaluator_end_to_end(farm: Farm, tmp_path: Path) -> None:
    """A worker driving an external program (params JSON on stdin, score JSON on stdout)."""
    import sys

    script = tmp_path / "blackbox.py"
    script.write_text(
        "import json, sys\n"
        "job = json.load(sys.stdin)\n"
        "print(json.dumps({'score': round(10 * job['params']['p1'] + job['seed'], 6)}))\n"
    )
    farm.start_worker("w0", 2, f"command:{sys.executable} {script}")
    farm.wait_joined("w0")
    for i in range(4):
        farm.dispatcher.submit(sleep_job(i, sleep_s=0.5 * i, time_limit_s=5.0))
    farm.events_until(n_done(4), timeout=30)
    got = {e.job_id: e.outcome for e in of(farm.seen, JobDone)}
    assert {k: v.score for k, v in got.items()} == {f"r/{i}": 5.0 * i + i for i in range(4)}
    assert all(v.evaluator == "command" and v.status is EvalStatus.OK for v in got.values())


def test_farm_worker_cli_errors_are_one_line_and_exit_2() -> None:
    import subprocess
    import sys

    from shared.transport import free_tcp_endpoint

    root = Path(__file__).resolve().parents[2]
    bad = subprocess.run(
        [sys.executable, "-m", "bofarm", "worker", "--connect", "tcp/127.0.0.1:1", "--evaluator", "ray"],
        cwd=root, capture_output=True, text=True, timeout=60,
    )
    assert bad.returncode == 2 and "unknown evaluator 'ray'" in bad.stderr
    down = subprocess.run(
        [sys.executable, "-m", "bofarm", "worker", "--connect", free_tcp_endpoint(), "--evaluator", "trivial",
         "--connect-timeout-s", "0.5"],
        cwd=root, capture_output=True, text=True, timeout=60,
    )
    assert down.returncode == 2 and "coordinator is running" in down.stderr.replace("\n", " ")


def _slot_pids(worker_pid: int) -> list[int]:
    """The slot processes of a worker (its spawn children; not multiprocessing's resource tracker)."""
    out: list[int] = []
    for t in os.listdir(f"/proc/{worker_pid}/task"):
        for x in open(f"/proc/{worker_pid}/task/{t}/children").read().split():
            if b"spawn_main" in open(f"/proc/{x}/cmdline", "rb").read():
                out.append(int(x))
    return out


def test_killed_idle_slot_is_restarted_and_its_job_handed_back_meanwhile(farm: Farm) -> None:
    """Each slot process answers its own jobs; while one is down (killed here) the parent's
    fallback queryable hands its jobs back (no failed attempt) and the slot comes back."""
    mark = farm.tmp / "slow-start"
    p = farm.start_worker("w0", 1, "python:tests.worker.slow_start_plugin:score",
                          env={"BOFARM_TEST_SLOW_START_FILE": str(mark)})
    farm.wait_joined("w0")
    farm.dispatcher.submit(make_job(0))
    farm.events_until(n_done(1), timeout=15)
    (slot_pid,) = _slot_pids(p.pid)
    mark.touch()  # the restarted slot takes >= 2 s to be ready: the window stays open
    os.kill(slot_pid, signal.SIGKILL)
    time.sleep(0.3)  # the router has seen the slot's session close
    farm.dispatcher.submit(make_job(1))
    farm.events_until(n_done(2), timeout=30)
    assert not of(farm.seen, JobFailed)
    assert farm.dispatcher.stats().handed_back >= 1
    assert of(farm.seen, JobDone)[1].worker_id == "w0"
    assert _slot_pids(p.pid) != [slot_pid]
    farm.wait_for(lambda: "exit code -9" in (farm.tmp / "w0.log").read_text(), 5, "the parent logging the exit code")


def test_parent_kills_a_slot_whose_watchdog_cannot_run_and_answers_timeout(farm: Farm) -> None:
    """An evaluator holding the GIL (one long C call) starves the slot's watchdog: the parent
    kills the slot BACKSTOP_S past the time limit and, asked on the fate key once the get ended
    without a reply, answers the job TIMEOUT — one TIMEOUT result, no failed attempt, nothing
    redone (issue 17, finding 10: it was 3 attempts of limit + 2 s, then "job poisoned: no reply").
    The slot is restarted and serves the next job."""
    p = farm.start_worker("w0", 1, PLUG + "plugin_gil_hog", "--drain-s", "0.5")
    farm.wait_joined("w0")
    t0 = time.monotonic()
    farm.dispatcher.submit(sleep_job(0, sleep_s=0.0, time_limit_s=0.3))
    (done,) = farm.events_until(n_done(1), timeout=20)[-1:]
    took = time.monotonic() - t0
    assert not of(farm.seen, JobFailed), of(farm.seen, JobFailed)
    assert isinstance(done, JobDone) and done.job_id == "r/0" and done.attempt_id == 1 and done.worker_id == "w0"
    assert done.outcome.status is EvalStatus.TIMEOUT and done.outcome.score is None
    reason = done.outcome.failure_reason or ""
    assert "0.3 s time limit" in reason and "killed the slot process" in reason, reason
    assert 0.3 <= (done.outcome.wall_s or 0) < 3
    assert 0.3 + 0.5 <= took < 6, took  # the limit + BACKSTOP_S (+ supervision, the fate round trip)
    assert farm.dispatcher.stats().failed_attempts == 0 and farm.dispatcher.stats().dispatched == 1
    farm.wait_for(lambda: "past its job's time limit (its watchdog could not run): killing it"
                  in (farm.tmp / "w0.log").read_text(), 5, "the parent's log line")
    assert p.poll() is None  # the worker itself carries on

