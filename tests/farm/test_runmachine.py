"""RunMachine: feed events, check commands (no network, no clock)."""

from __future__ import annotations

import pytest

from coordinator.campaign import expand_runs, parse_campaign
from coordinator.runmachine import (
    Ask,
    AskFailed,
    AskPermit,
    Cancel,
    CancelJobs,
    Finished,
    JobPoisoned,
    Proposed,
    Record,
    ResultArrived,
    Resumed,
    RunMachine,
    RunState,
    Setup,
    SetupDone,
    SetupFailed,
    SourcesDone,
    Start,
    Started,
    SubmitJob,
)
from shared.errors import InvalidTransitionError
from shared.evaluation import EvalOutcome, EvalStatus
from tests.farm.fakes import FakeBO

CAMPAIGN = "name: t\nknown: [a]\nobjects: [b]\nsources_first: true\nbudget: {n_init: 3, n_infill: 2, n_final: 2}\nbatch_size: 1\n"


def specs():
    return expand_runs(parse_campaign(CAMPAIGN), "c1")


def ok(score):
    return EvalOutcome(status=EvalStatus.OK, score=score, evaluator="test")


def drive_to_ready(m, bo):
    assert m.handle(Start()) == [Setup(m.run_id, m.spec)]
    cmds = m.handle(SetupDone(bo, source=None))
    assert [type(c) for c in cmds] == [Started]
    assert m.state is RunState.READY and m.wants_ask


def ask(m):
    (cmd,) = m.handle(AskPermit())
    assert isinstance(cmd, Ask)
    return cmd, m.handle(Proposed(cmd.bo.ask(cmd.n)))


def test_full_run_ask_sizes_and_records():
    m = RunMachine(specs()[0], object_hash="h" * 64)
    bo = FakeBO(3, 2, 2)
    drive_to_ready(m, bo)
    sizes = []
    records = []
    while m.state is not RunState.DONE:
        cmd, jobs = ask(m)
        sizes.append(cmd.n)
        assert all(isinstance(j, SubmitJob) for j in jobs) and m.state is RunState.RUNNING
        for j in reversed(jobs):  # out of order on purpose
            assert j.request.seed == m.spec.eval_seed(j.iteration)
            assert j.job_id == f"{m.run_id}/{j.iteration}"
            assert j.request.object_hash == "h" * 64
            out = m.handle(ResultArrived(j.iteration, 1, "w1", ok(10.0 * j.iteration)))
            assert isinstance(out[0], Record) and out[0].state["scores"][str(j.iteration)] == 10.0 * j.iteration
            records.append(out[0])
    assert sizes == [3, 1, 1, 2]  # whole initial design, q infill points, whole final phase
    assert out[-1] == Finished(m.run_id, RunState.DONE, result=bo.result)
    assert m.told == 7 and m.best == 40.0  # final repeats don't count as search iterations
    assert sorted(r.iteration for r in records) == list(range(7))


def test_waits_for_sources_then_sets_up():
    m = RunMachine(specs()[1])
    assert m.handle(Start(sources_done=False)) == []
    assert m.state is RunState.WAITING
    assert m.handle(SourcesDone()) == [Setup(m.run_id, m.spec)]
    assert m.state is RunState.PREPARING


def test_invalid_transitions_raise_and_keep_state():
    m = RunMachine(specs()[0])
    with pytest.raises(InvalidTransitionError, match="AskPermit is not valid in state new"):
        m.handle(AskPermit())
    assert m.state is RunState.NEW
    drive_to_ready(m, FakeBO(3, 2, 2))
    cmd, jobs = ask(m)
    with pytest.raises(InvalidTransitionError, match="not pending"):
        m.handle(ResultArrived(99, 1, "w", ok(1.0)))
    m.handle(ResultArrived(jobs[0].iteration, 1, "w", ok(1.0)))
    with pytest.raises(InvalidTransitionError, match="not pending"):
        m.handle(ResultArrived(jobs[0].iteration, 2, "w", ok(1.0)))  # a duplicate


def test_failures_are_told_and_recorded():
    m = RunMachine(specs()[0])
    bo = FakeBO(3, 2, 2)
    drive_to_ready(m, bo)
    _, jobs = ask(m)
    out = m.handle(ResultArrived(0, 1, "w", EvalOutcome(status=EvalStatus.TIMEOUT, failure_reason="slow")))
    assert isinstance(out[0], Record) and out[0].outcome.status is EvalStatus.TIMEOUT
    out = m.handle(JobPoisoned(1, 3, "w2", "worker lost 3 times"))
    assert out[0].outcome.status is EvalStatus.FAILED and "poisoned" in out[0].outcome.failure_reason
    assert bo.scores[0] is None and bo.scores[1] is None and m.best is None


def test_cancel_cancels_pending_jobs_and_ignores_late_answers():
    m = RunMachine(specs()[0])
    drive_to_ready(m, FakeBO(3, 2, 2))
    _, jobs = ask(m)
    cmds = m.handle(Cancel())
    assert cmds == [CancelJobs([j.job_id for j in jobs]), Finished(m.run_id, RunState.CANCELLED, reason="cancelled")]
    assert m.handle(Cancel()) == []
    m2 = RunMachine(specs()[0])
    drive_to_ready(m2, FakeBO(3, 2, 2))
    (a,) = m2.handle(AskPermit())
    m2.handle(Cancel())
    assert m2.handle(Proposed(a.bo.ask(a.n))) == []


def test_setup_and_ask_failures_abort():
    m = RunMachine(specs()[1])
    m.handle(Start())
    assert m.handle(SetupFailed("no similar object")) == [Finished(m.run_id, RunState.ABORTED, reason="no similar object")]
    m = RunMachine(specs()[0])
    drive_to_ready(m, FakeBO(3, 2, 2))
    m.handle(AskPermit())
    (f,) = m.handle(AskFailed("GP fit failed"))
    assert f.state is RunState.ABORTED and "GP fit failed" in f.reason


def test_restored_run_reissues_pending_with_the_same_seeds():
    m = RunMachine(specs()[0])
    bo = FakeBO(3, 2, 2)
    drive_to_ready(m, bo)
    _, jobs = ask(m)
    rec = m.handle(ResultArrived(0, 1, "w", ok(5.0)))[0]
    # a restart: the engine is restored from the snapshot recorded with iteration 0
    m2 = RunMachine(specs()[0])
    cmds = m2.handle(Resumed(FakeBO.from_state(rec.state), told=1, best=5.0))
    assert [c.iteration for c in cmds] == [1, 2]  # no Started: the run had its snapshot
    assert [c.request for c in cmds] == [j.request for j in jobs[1:]]
    assert m2.state is RunState.RUNNING


def test_engine_failure_on_tell_records_the_data_and_aborts():
    class Boom(FakeBO):
        def tell(self, iteration, score):
            super().tell(iteration, score)
            raise FloatingPointError("GP likelihood is not finite")

    m = RunMachine(specs()[0])
    drive_to_ready(m, Boom(3, 2, 2))
    _, jobs = ask(m)
    cmds = m.handle(ResultArrived(0, 1, "w", ok(0.0)))
    assert isinstance(cmds[0], Record) and cmds[0].iteration == 0 and cmds[0].state is not None
    assert cmds[1] == CancelJobs([jobs[1].job_id, jobs[2].job_id])
    assert cmds[2].state is RunState.ABORTED and "FloatingPointError" in cmds[2].reason
    assert m.state is RunState.ABORTED and not m.pending
