"""Issue 17, findings 8 and 10: ``farm status`` shows only what is in the memory file.

- "61/60 evaluations": a failed evaluation that the engine re-proposes is a second evaluation of
  the same iteration; status counts iterations recorded against the budget, so it never passes it.
- While the file cannot be written, iterations told but not stored are not counted, and a run or
  campaign whose final status is not stored is ``storing``, not ``done``; once writing works
  again everything lands and it is ``done``.

The service loop with the fake dispatcher and the real BO engine over a real DuckDB file
(the full-disk end-to-end test with real processes is test_issue17_disk.py)."""

from __future__ import annotations

import duckdb
import pytest

from coordinator.service import Coordinator, ObjectResolver, default_bo_factory, default_bo_restore
from memory import MemoryStore
from shared.protocol_control import ListRequest, StatusRequest
from tests.farm.fakes import FakeDispatcher, JobSpec
from tests.farm.test_service_fast import OBJECTS, FakeMeta, run_until_idle

CAMPAIGN = "name: re\nobjects: [obj_a]\nbudget: {n_init: 3, n_infill: 2, n_final: 2}\nbatch_size: 2\nseed: 3\n"
TOTAL = 3 + 2 + 2


def make(tmp_path, db: str = "m.duckdb") -> tuple[Coordinator, FakeDispatcher]:
    store = MemoryStore.open(tmp_path / db)
    disp = FakeDispatcher(slots=2)
    c = Coordinator(store, disp, resolver=ObjectResolver(store, use_catalogue=False, extra=OBJECTS), meta=FakeMeta(),
                    bo_factory=default_bo_factory, bo_restore=default_bo_restore, job_spec=JobSpec)
    return c, disp


def test_a_reproposed_iteration_counts_once_against_the_budget(tmp_path) -> None:
    c, disp = make(tmp_path)
    cid, _ = c.submit(CAMPAIGN)
    disp.bad_outcome.add(f"{cid}/r000/1")  # iteration 1 fails: re-proposed as r000/1.1
    run_until_idle(c, disp, limit_s=60)
    assert len(c.store.evaluations()) == TOTAL + 1  # the failed evaluation is data: kept
    live = c.answer(StatusRequest(campaign_id=cid)).campaigns[0]
    assert (live.state, live.evaluations, live.planned_evaluations) == ("done", TOTAL, TOTAL), live
    assert [(r.iteration, r.total) for r in live.runs] == [(TOTAL, TOTAL)]
    listed = [x for x in c.answer(ListRequest()).campaigns if x.campaign_id == cid][0]
    assert listed.evaluations == TOTAL
    c.close()
    c.store.close()
    # the same count for a campaign read back from the file (finished before this process)
    c2, _ = make(tmp_path)
    assert c2.resume() == 0
    old = c2.answer(StatusRequest(campaign_id=cid)).campaigns[0]
    assert (old.state, old.evaluations, old.planned_evaluations) == ("done", TOTAL, TOTAL), old
    assert [r.iteration for r in old.runs] == [TOTAL]
    c2.close()


def test_a_reproposed_iteration_counts_once_after_a_resume(tmp_path) -> None:
    """Stopped after the failed evaluation and its re-proposal, resumed from the file: the
    restored run counts iterations from its rows (not rows)."""
    c, disp = make(tmp_path)
    cid, _ = c.submit(CAMPAIGN)
    disp.bad_outcome.add(f"{cid}/r000/1")
    run_until_idle(c, disp, limit_s=60, stop_after=5)  # 3 initial + the failed one's re-proposal, ...
    stored = {(e.iteration, e.attempt_id) for e in c.store.evaluations()}
    assert (1, 0) in stored and (1, 1) in stored, stored
    c.close()
    c.store.close()
    c2, d2 = make(tmp_path)
    assert c2.resume() == 1
    st = c2.answer(StatusRequest(campaign_id=cid)).campaigns[0]
    assert st.evaluations == len({it for it, _ in stored}) == len(stored) - 1, (st, stored)
    run_until_idle(c2, d2, limit_s=60)
    st = c2.answer(StatusRequest(campaign_id=cid)).campaigns[0]
    assert (st.state, st.evaluations, st.planned_evaluations) == ("done", TOTAL, TOTAL), st
    c2.close()


def test_status_shows_nothing_that_is_not_in_the_file(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    c, disp = make(tmp_path)
    cid, _ = c.submit(CAMPAIGN)
    store = c.store
    # only the evaluations' transaction fails (it is the biggest: on a nearly full disk the small
    # ones — a run's result, a status — still landed, so the file showed a result ahead of its rows)
    real = {n: getattr(store, n) for n in ("record_evaluations", "record_evaluation")}

    def full(*a, **k):  # what DuckDB raises on a full disk
        raise duckdb.IOException('IO Error: Could not write file "m.duckdb": No space left on device')

    m = c.machines[f"{cid}/r000"]
    for _ in range(500):
        c.step(0.01)
        if m.phase == "final" and m.pending and store.record_evaluations != full:
            # the disk fills while the last evaluations run: their results arrive, nothing lands
            for n in real:
                monkeypatch.setattr(store, n, full)
        disp.work()
        c.drain_dispatcher()
        if m.state.is_finished():
            break
    c.step(0.01)
    assert m.state.value == "done" and m.iterations == TOTAL and store.record_evaluations == full
    in_file = len({(e.run_id, e.iteration) for e in store.evaluations()})
    assert in_file == TOTAL - 2  # the two final evaluations are told, not stored
    st = c.answer(StatusRequest(campaign_id=cid))
    info = st.campaigns[0]
    assert st.memory_error and "No space left" in st.memory_error and "none is lost" in st.memory_error
    assert info.evaluations == in_file, (info, in_file)  # only what the file holds
    assert info.state == "storing" and info.n_done == 0 and info.runs[0].state == "storing", info
    assert info.runs[0].iteration == in_file
    assert not c.is_idle()  # the demo and tests do not take it as finished
    # the file never shows the run ahead of its rows: its result and status wait behind them
    assert store.run_results() == [] and store.get_run(f"{cid}/r000").status == "running"  # type: ignore[union-attr]
    assert store.get_campaign(cid).status == "running"  # type: ignore[union-attr]
    # space comes back: the queued writes land by themselves, in order, and it is done
    for n, f in real.items():
        monkeypatch.setattr(store, n, f)
    c.recorder.flush(force=True)
    st = c.answer(StatusRequest(campaign_id=cid))
    info = st.campaigns[0]
    assert st.memory_error is None
    assert (info.state, info.n_done, info.evaluations, info.runs[0].state) == ("done", 1, TOTAL, "done"), info
    assert len(store.run_results()) == 1 and store.get_campaign(cid).status == "done"  # type: ignore[union-attr]
    assert c.is_idle()
    c.close()
