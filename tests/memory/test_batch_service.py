"""The service loop writes the results of one step in one `record_evaluations` transaction, never
leaves a result unwritten after a step, and survives a failing write (fake dispatcher and BO
engine over a real DuckDB file; the real end-to-end path is tests/farm/test_service.py and
test_resume.py)."""

from __future__ import annotations

import time

from tests.farm.test_service_fast import CAMPAIGN, make_coord
from tests.farm.fakes import FakeDispatcher


def _run(c, disp, limit_s: float = 30.0) -> None:
    t0 = time.time()
    while not c.is_idle():
        c.step(0.01)
        assert c.recorder.pending == 0  # every result told in a step is written by its end
        disp.work()
        c.drain_dispatcher()
        assert time.time() - t0 < limit_s, "campaign did not finish"


def test_results_of_one_step_are_written_in_one_transaction(tmp_path):
    c, disp, _ = make_coord(tmp_path, disp=FakeDispatcher(slots=8))
    batches: list[int] = []
    real = c.store.record_evaluations

    def spy(items):
        batches.append(len(items))
        return real(items)

    c.store.record_evaluations = spy  # type: ignore[method-assign]
    try:
        c.submit(CAMPAIGN)
        _run(c, disp)
        rows = c.store.query("SELECT count(*), count(DISTINCT (run_id, iteration, attempt_id)) FROM episodic", 1)[1][0]
        n_runs = len(c.machines)
        assert rows[0] == rows[1] == n_runs * 7  # every evaluation once: 3 + 2 + 2 per run
        assert sum(batches) == rows[0]
        assert max(batches) > 1  # several results shared a transaction
        for m in c.machines.values():  # each run's snapshot is the one after its last tell
            assert c.store.get_run(m.run_id).bo_state == m.bo.to_state()
    finally:
        c.close()
        c.store.close()


def test_a_failing_batch_is_retried_one_by_one_and_the_loop_carries_on(tmp_path):
    c, disp, _ = make_coord(tmp_path, disp=FakeDispatcher(slots=8))
    real = c.store.record_evaluations
    failed = []

    def flaky(items):
        if len(items) > 1 and not failed:
            failed.append(len(items))
            raise RuntimeError("disk full (simulated)")
        return real(items)

    c.store.record_evaluations = flaky  # type: ignore[method-assign]
    try:
        c.submit(CAMPAIGN)
        _run(c, disp)
        assert failed  # the batch failed once...
        n = c.store.query("SELECT count(*) FROM episodic", 1)[1][0][0]
        assert n == len(c.machines) * 7  # ...and its results were written one by one
    finally:
        c.close()
        c.store.close()
