"""Proposal processes (coordinator.service.proposals): real child processes compute BO asks from
the run's snapshot; the answer equals the in-process ask bit for bit, and a child that dies
(SIGKILL), hangs (SIGSTOP) or answers garbage is replaced and the ask recomputed, same answer."""

from __future__ import annotations

import os
import queue
import signal
import time
from pathlib import Path

import pytest

from coordinator.bo import BOConfig, BORun
from coordinator.service.proposals import PoolResult, ProposalPool, restore_ref
from coordinator.service.setup import default_bo_restore
from shared.errors import ConfigError
from shared.space import DEFAULT_SPACE
from tests.farm.fakes import trivial_score

CFG = BOConfig(n_init=6, n_infill=4, n_final=2)


def infill_run(seed: int = 3) -> BORun:
    """A real BORun past its initial design (the next ask fits a GP and runs CMA-ES)."""
    run = BORun(DEFAULT_SPACE, CFG, seed=seed)
    for p in run.ask(CFG.n_init):
        run.tell(p.iteration, trivial_score(p.params, seed))
    assert run.phase.value == "infill"
    return run


def reference(state: dict, n: int) -> tuple[list, dict]:
    """What the ask gives in this process (the proposal thread's path)."""
    bo = BORun.from_state(state)
    props = bo.ask(n)
    return props, bo.to_state()


def wait_result(q: queue.Queue, timeout_s: float = 120.0) -> PoolResult:
    return q.get(timeout=timeout_s)


def poll(cond, timeout_s: float, what: str) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def make_pool(restore: str, procs: int = 1, **kw) -> tuple[ProposalPool, queue.Queue]:
    q: queue.Queue = queue.Queue()
    return ProposalPool(procs, q.put, restore=restore, **kw), q


def pending_of(run: BORun) -> list[int]:
    return [p.iteration for p in run.pending]


def test_asks_in_processes_equal_the_in_process_asks():
    runs = [infill_run(seed) for seed in (1, 2, 3)]
    states = [r.to_state() for r in runs]
    pool, q = make_pool("coordinator.service.setup:default_bo_restore", procs=2)
    try:
        for i, st in enumerate(states):
            pool.submit(f"run{i}", 2, st, [])
        got = {r.key: r for r in (wait_result(q) for _ in states)}
        assert len(pool.pids()) == 2  # two children answered the three asks
    finally:
        pool.close()
    assert pool.pids() == []
    for i, st in enumerate(states):
        props, after = reference(st, 2)
        res = got[f"run{i}"]
        assert res.error is None
        assert res.proposals == props  # same iterations, phases, params (floats bit for bit)
        assert res.engine.to_state() == after  # RNG, GP warm start, pending: the same run
        assert res.cpu_s is not None and res.cpu_s > 0
    assert pool.stats.asks == 3 and pool.stats.failures == 0


def test_an_ask_that_raises_is_an_answer_not_a_fault():
    run = BORun(DEFAULT_SPACE, CFG, seed=0)
    for p in run.ask(CFG.n_init):
        run.tell_failure(p.iteration, "broken") if p.iteration == 0 else run.tell(p.iteration, 50.0)
    state = run.to_state()
    state["phase"] = "done"  # asking a finished run raises RunFinishedError in the child
    pool, q = make_pool("coordinator.service.setup:default_bo_restore")
    try:
        pool.submit("r", 1, state, pending_of(run))
        res = wait_result(q)
    finally:
        pool.close()
    assert res.error is not None and "RunFinishedError" in res.error
    assert pool.stats.failures == 0


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP])
def test_a_killed_or_stopped_process_is_replaced_and_the_ask_recomputed(tmp_path, monkeypatch, sig):
    monkeypatch.setenv("BOFARM_TEST_FAULT_DIR", str(tmp_path))
    run = infill_run()
    state = run.to_state()
    pool, q = make_pool("tests.farm.proposal_faults:restore_block_once", timeout_s=3.0)
    try:
        pool.submit("r", 1, state, [])
        marker = Path(tmp_path) / "fault.marker"
        poll(lambda: marker.exists() and marker.read_text(), 60, "the first proposal process to start the ask")
        victim = int(marker.read_text())
        os.kill(victim, sig)
        res = wait_result(q)
        assert victim not in pool.pids()
    finally:
        pool.close()
    props, after = reference(state, 1)
    assert res.error is None and res.proposals == props and res.engine.to_state() == after
    assert pool.stats.failures == 1 and pool.stats.started == 2 and pool.stats.asks == 1
    assert ("died" if sig == signal.SIGKILL else "no answer within") in pool.stats.reasons[0]


@pytest.mark.parametrize("fault", ["restore_die_once", "restore_garbage_once"])
def test_a_crashing_or_lying_process_is_replaced(tmp_path, monkeypatch, fault):
    monkeypatch.setenv("BOFARM_TEST_FAULT_DIR", str(tmp_path))
    run = infill_run()
    state = run.to_state()
    pool, q = make_pool(f"tests.farm.proposal_faults:{fault}")
    try:
        pool.submit("r", 1, state, [])
        res = wait_result(q)
    finally:
        pool.close()
    props, after = reference(state, 1)
    assert res.error is None and res.proposals == props and res.engine.to_state() == after
    assert pool.stats.failures == 1
    assert ("died" if fault == "restore_die_once" else "pending iterations") in pool.stats.reasons[0]


def test_an_ask_that_kills_every_process_fails_after_max_failures():
    pool, q = make_pool("tests.farm.proposal_faults:restore_always_die", max_failures=2)
    try:
        pool.submit("r", 1, infill_run().to_state(), [])
        res = wait_result(q)
    finally:
        pool.close()
    assert res.proposals is None and "failed in 2 proposal processes" in res.error
    assert pool.stats.failures == 2


def test_restore_functions_must_be_importable_by_name():
    assert restore_ref(default_bo_restore) == "coordinator.service.setup:default_bo_restore"
    with pytest.raises(ConfigError, match="proposal_procs = 0"):
        restore_ref(lambda st: st)


class _JunkPool(ProposalPool):
    """A pool whose children say they are ready, then answer every request with a non-JSON line."""

    def _command(self) -> list[str]:
        import sys

        script = ("import sys\nprint('{\"v\": 1, \"ready\": true}', flush=True)\n"
                  "for line in sys.stdin:\n    print('<html>not json</html>', flush=True)\n")
        return [sys.executable, "-c", script]


def test_a_process_that_answers_junk_lines_is_replaced_each_time_then_the_ask_fails():
    q: queue.Queue = queue.Queue()
    pool = _JunkPool(1, q.put, restore="coordinator.service.setup:default_bo_restore", max_failures=2)
    try:
        pool.submit("r", 1, infill_run().to_state(), [])
        res = wait_result(q)
    finally:
        pool.close()
    assert res.proposals is None and "not JSON" in res.error
    assert pool.stats.started == 2 and pool.stats.failures == 2
