"""The service loop with a fake dispatcher and fake BO engine, over a real DuckDB memory file.

Extra fast tests of the loop's logic; test_service.py runs it with the real Zenoh dispatcher,
real worker processes and the real BO engine."""

from __future__ import annotations

import time

import pytest

from coordinator.campaign import RunSpec
from coordinator.service import Coordinator, ObjectResolver
from memory import MemoryStore
from shared.errors import ConfigError, UnknownObjectError
from shared.objects import ObjectSpec
from shared.protocol_control import (
    CancelRequest,
    ListRequest,
    StatusRequest,
    SubmitRequest,
)
from shared.space import DEFAULT_SPACE
from tests.farm.fakes import FakeBO, FakeDispatcher, JobSpec

OBJECTS = [
    ObjectSpec(name=n, mass_kg=0.1, friction=0.5, mesh_sha256=c * 64) for n, c in (("obj_a", "a"), ("obj_b", "b"), ("obj_c", "c"))
]

CAMPAIGN = """
name: fast
known: [obj_a]
objects: [obj_b]
runs: 2
known_runs: 1
conditions: [none, bounds, seed]
sources_first: true
budget: {n_init: 3, n_infill: 2, n_final: 2}
seed: 5
"""


class FakeMeta:
    def __init__(self):
        self.calls = []

    def most_similar(self, target, candidates):
        self.calls.append(("similar", target, tuple(candidates)))
        return candidates[0], 0.25

    def reduced_bounds(self, source, seed):
        self.calls.append(("bounds", source))
        return {n: (p.lo, p.lo + 0.5 * p.width) for n, p in zip(DEFAULT_SPACE.names, DEFAULT_SPACE.parameters)}

    def seed_points(self, source, k):
        self.calls.append(("seed", source, k))
        return [{n: p.lo for n, p in zip(DEFAULT_SPACE.names, DEFAULT_SPACE.parameters)}]


def factory(log):
    def make(spec: RunSpec, space, seed_points):
        log.append((spec.run_id, space, seed_points))
        b = spec.budget
        return FakeBO(b.n_init, b.n_infill, b.n_final, seed=spec.bo_seed)

    return make


def restore(state):
    return FakeBO.from_state(state)


def make_coord(tmp_path, disp=None, db="m.duckdb", real_bo=False):
    from coordinator.service import default_bo_factory, default_bo_restore

    store = MemoryStore.open(tmp_path / db)
    made = []
    disp = disp or FakeDispatcher(slots=2)
    c = Coordinator(
        store,
        disp,
        resolver=ObjectResolver(store, use_catalogue=False, extra=OBJECTS),
        meta=FakeMeta(),
        bo_factory=default_bo_factory if real_bo else factory(made),
        bo_restore=default_bo_restore if real_bo else restore,
        job_spec=JobSpec,
    )
    return c, disp, made


def run_until_idle(c, disp, limit_s=20.0, stop_after=None):
    t0 = time.time()
    n_jobs = 0
    while not c.is_idle():
        c.step(0.01)
        n_jobs += disp.work()
        c.drain_dispatcher()
        if stop_after is not None and n_jobs >= stop_after:
            return n_jobs
        if time.time() - t0 > limit_s:
            raise AssertionError(f"campaign did not finish: {[m.state for m in c.machines.values()]}")
    return n_jobs


def results(store):
    return sorted((r.run_id, r.final_mean, tuple(r.final_scores)) for r in store.run_results())


def test_campaign_runs_to_completion_with_meta_learning(tmp_path):
    c, disp, made = make_coord(tmp_path)
    cid, n = c.submit(CAMPAIGN)
    assert n == 7
    run_until_idle(c, disp)
    store = c.store
    assert store.get_campaign(cid).status == "done"
    assert len(store.run_results()) == 7
    evals = store.evaluations()
    assert len(evals) == 7 * 7  # every run: 3 + 2 + 2, nothing lost, nothing redone
    assert len({(e.run_id, e.iteration) for e in evals}) == len(evals)
    # every evaluation seed is a function of (campaign seed, run index, iteration)
    for e in evals:
        spec = c.machines[e.run_id].spec
        assert e.seed == spec.eval_seed(e.iteration)
    # the known run set up first, with the default space; targets waited for it
    assert made[0][0] == f"{cid}/r000" and made[0][1] == DEFAULT_SPACE
    by_cond = {c.machines[r].spec.condition.value: (space, sp) for r, space, sp in made[1:]}
    assert by_cond["bounds"][0] != DEFAULT_SPACE and by_cond["seed"][1] is not None
    runs = {r.run_id: r for r in store.list_runs(campaign_id=cid)}
    assert runs[f"{cid}/r003"].similar_object == "obj_a" and runs[f"{cid}/r003"].bounds is not None
    assert all(r.status == "done" for r in runs.values())


def test_bad_campaigns_rejected_while_running_one_carries_on(tmp_path):
    c, disp, _ = make_coord(tmp_path)
    cid, _ = c.submit(CAMPAIGN)
    c.step(0.01)
    disp.work()
    c.drain_dispatcher()
    with pytest.raises(UnknownObjectError, match=r"objects\[0\]: unknown object 'nope' \(known: obj_a, obj_b, obj_c\)"):
        c.submit("name: bad\nobjects: [nope]\n")
    with pytest.raises(ConfigError, match="budget.n_init"):
        c.submit("name: bad\nobjects: [obj_a]\nbudget: {n_init: 0}\n")
    replies = []
    from coordinator.service import ControlItem

    for endpoint, payload in [
        ("submit", b"not json"),
        ("submit", b'{"v": 1, "kind": "submit", "text": "name: x\\nobjects: [zz]\\n"}'),
        ("status", b'{"v": 9, "kind": "status"}'),
        ("cancel", b'{"v": 1, "kind": "status"}'),
        ("list", b'{"v": 1, "kind": "list", "extra": 1}'),
        ("cancel", CancelRequest(campaign_id="missing").encode()),
    ]:
        c.inbox.put(ControlItem(endpoint, payload, replies.append))
    run_until_idle(c, disp)
    assert [r.ok for r in replies] == [False] * 6
    assert "not valid JSON" in replies[0].error
    assert "unknown object 'zz'" in replies[1].error
    assert "protocol version 9" in replies[2].error
    assert "'status' request was sent to the 'cancel' endpoint" in replies[3].error
    assert "extra" in replies[4].error
    assert "no campaign 'missing'" in replies[5].error
    assert c.store.get_campaign(cid).status == "done" and len(c.store.run_results()) == 7


def test_status_list_and_cancel(tmp_path):
    c, disp, _ = make_coord(tmp_path)
    cid, _ = c.submit(CAMPAIGN)
    c.step(0.05)
    st = c.answer(StatusRequest())
    assert st.ok and st.campaigns[0].campaign_id == cid and len(st.campaigns[0].runs) == 7
    assert st.workers[0].worker_id == "fake-w1"
    waiting = [r for r in st.campaigns[0].runs if r.state == "waiting"]
    assert len(waiting) == 6 and "waiting for the known" in waiting[0].message
    assert c.answer(ListRequest()).campaigns[0].runs == []
    rep = c.answer(CancelRequest(campaign_id=cid))
    assert rep.ok and rep.cancelled_runs == 7
    assert c.is_idle() and c.store.get_campaign(cid).status == "cancelled"
    assert all(r.status == "cancelled" for r in c.store.list_runs(campaign_id=cid))
    assert not c.answer(CancelRequest(campaign_id=cid)).ok
    assert c.answer(SubmitRequest(text="name: x\nobjects: [obj_c]\nbudget: {n_init: 2, n_infill: 0, n_final: 1}\n")).ok


def test_poisoned_job_is_recorded_and_told_as_failure(tmp_path):
    c, disp, _ = make_coord(tmp_path)
    cid, _ = c.submit("name: p\nobjects: [obj_a]\nbudget: {n_init: 3, n_infill: 1, n_final: 1}\n")
    disp.fail_next.add(f"{cid}/r000/1")
    run_until_idle(c, disp)
    ev = {e.iteration: e for e in c.store.evaluations()}
    assert ev[1].outcome.status.value == "failed" and "poisoned" in ev[1].outcome.failure_reason
    assert len(ev) == 5


@pytest.mark.parametrize("real_bo", [False, True], ids=["fake-bo", "real-bo"])
def test_resume_from_the_file_gives_the_same_results(tmp_path, real_bo):
    # uninterrupted
    c, disp, _ = make_coord(tmp_path, db="a.duckdb", real_bo=real_bo)
    c.submit(CAMPAIGN)
    run_until_idle(c, disp)
    ref = [(r[0].split("/", 1)[1], r[1], r[2]) for r in results(c.store)]
    ref_evals = sorted((e.run_id.split("/", 1)[1], e.iteration, e.seed, e.score) for e in c.store.evaluations())
    c.close()
    # interrupted after 12 evaluations, restarted on the same file (state lost with the process)
    c1, d1, _ = make_coord(tmp_path, db="b.duckdb", real_bo=real_bo)
    c1.submit(CAMPAIGN)
    run_until_idle(c1, d1, stop_after=12)
    c1.close()
    c1.store.close()
    c2, d2, _ = make_coord(tmp_path, db="b.duckdb", real_bo=real_bo)
    assert c2.resume() == 1
    run_until_idle(c2, d2)
    got = [(r[0].split("/", 1)[1], r[1], r[2]) for r in results(c2.store)]
    got_evals = sorted((e.run_id.split("/", 1)[1], e.iteration, e.seed, e.score) for e in c2.store.evaluations())
    assert got == ref
    assert got_evals == ref_evals  # nothing lost, nothing redone


def test_real_bo_engine_failed_evaluation_is_reproposed(tmp_path):
    """The real BORun behind the loop: a FAILED evaluation is re-proposed (policy `repropose`) as
    a new job with its own seed and record attempt id; the campaign still ends complete."""
    from coordinator.service import default_bo_factory, default_bo_restore

    store = MemoryStore.open(tmp_path / "m.duckdb")
    disp = FakeDispatcher(slots=2)
    c = Coordinator(
        store,
        disp,
        resolver=ObjectResolver(store, use_catalogue=False, extra=OBJECTS),
        meta=FakeMeta(),
        bo_factory=default_bo_factory,
        bo_restore=default_bo_restore,
        job_spec=JobSpec,
    )
    cid, _ = c.submit("name: real\nobjects: [obj_a]\nbudget: {n_init: 3, n_infill: 2, n_final: 2}\nbatch_size: 2\nseed: 3\n")
    disp.bad_outcome.add(f"{cid}/r000/1")
    run_until_idle(c, disp, limit_s=60)
    ev = store.evaluations()
    keys = sorted((e.iteration, e.attempt_id) for e in ev)
    assert keys == [(0, 0), (1, 0), (1, 1), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0)]
    spec = c.machines[f"{cid}/r000"].spec
    seeds = {(e.iteration, e.attempt_id): e.seed for e in ev}
    assert seeds[(1, 0)] == spec.eval_seed(1) and seeds[(1, 1)] == spec.eval_seed(1, 1) != seeds[(1, 0)]
    assert f"{cid}/r000/1.1" in [j.job_id for j in disp.submitted]
    (res,) = store.run_results()
    assert len(res.final_scores) == 2 and store.get_run(f"{cid}/r000").status == "done"
    # the infill batch of 2 was asked at once (q = batch_size)
    infill_jobs = [j for j in disp.submitted if 3 <= j.iteration <= 4]
    assert len(infill_jobs) == 2


def test_results_do_not_depend_on_slots_or_completion_order(tmp_path):
    """Real BORun, batch_size 2: 1 slot, 3 slots, and 5 slots completing in reverse order all
    give the same evaluations and results (asks depend only on tells, never on timing)."""
    text = "name: det\nobjects: [obj_a, obj_b]\nbudget: {n_init: 4, n_infill: 4, n_final: 2}\nbatch_size: 2\nseed: 9\n"
    outs = []
    for i, (slots, rev) in enumerate([(1, False), (3, False), (5, True)]):
        d = FakeDispatcher(slots=slots)
        d.reverse = rev
        c, disp, _ = make_coord(tmp_path, disp=d, db=f"d{i}.duckdb", real_bo=True)
        cid, _ = c.submit(text)
        run_until_idle(c, disp, limit_s=120)
        ev = sorted((e.run_id.split("/", 1)[1], e.iteration, e.seed, e.score, tuple(sorted(e.params.items()))) for e in c.store.evaluations())
        outs.append((ev, [(r[0].split("/", 1)[1], r[1]) for r in results(c.store)]))
        c.close()
    assert outs[0] == outs[1] == outs[2]
    assert len(outs[0][0]) == 2 * 10


def test_status_of_a_campaign_finished_before_a_restart(tmp_path):
    c, disp, _ = make_coord(tmp_path)
    cid, _ = c.submit("name: old\nobjects: [obj_a]\nruns: 2\nbudget: {n_init: 3, n_infill: 1, n_final: 1}\n")
    run_until_idle(c, disp)
    live = c.answer(StatusRequest(campaign_id=cid)).campaigns[0]
    c.close()
    c.store.close()
    c2, _, _ = make_coord(tmp_path)
    assert c2.resume() == 0  # nothing to resume: the campaign is done
    old = c2.answer(StatusRequest(campaign_id=cid)).campaigns[0]
    assert (old.state, old.n_runs, old.n_done, old.evaluations, old.planned_evaluations) == ("done", 2, 2, 10, 10)
    assert [(r.run_id, r.state, r.iteration, r.best, r.final_mean) for r in old.runs] == [
        (r.run_id, r.state, r.iteration, r.best, r.final_mean) for r in live.runs
    ]
    assert abs(old.created_at - live.created_at) < 1.0


def test_campaigns_are_stored_with_every_setting_pinned(tmp_path):
    """A queued campaign stores every simulator and BO setting (defaults resolved), and runs
    exactly what it stored; one stored by an older coordinator (only the fields its file set)
    resumes with the simulator settings of that time, not today's defaults, so its scores never
    mix two settings."""
    from coordinator.bo import BOConfig
    from coordinator.campaign import Campaign, parse_campaign
    from memory.records import CampaignRecord
    from shared.evaluation import SimSettings

    c, disp, _ = make_coord(tmp_path)
    cid, _ = c.submit(CAMPAIGN)
    doc = c.store.get_campaign(cid).config["campaign"]
    assert set(doc["sim"]) == set(SimSettings.model_fields) - {"attempts"}
    assert set(doc["bo"]) == set(BOConfig.model_fields) - {"n_init", "n_infill", "n_final"}
    assert doc["bo"]["cma_restart_only_best"] is True and doc["sim"]["resettle_max_s"] == SimSettings().resettle_max_s
    spec = next(m.spec for m in c.machines.values())
    assert spec.settings == SimSettings(attempts=15)
    assert BOConfig(**{**spec.bo, **spec.budget.model_dump()}) == BOConfig(**spec.budget.model_dump())
    c.close()
    c.store.close()

    # an older coordinator stored only what the file set
    old = parse_campaign("name: old\nobjects: [obj_a]\nbudget: {n_init: 3, n_infill: 2, n_final: 2}\n", "yaml")
    store = MemoryStore.open(tmp_path / "m.duckdb")
    store.put_campaign(CampaignRecord(
        campaign_id="old-000001", name="old", status="queued", priority=0,
        config={"campaign": old.model_dump(mode="json", exclude_unset=True), "text": "", "format": "yaml"},
    ))
    store.close()
    c2, _, _ = make_coord(tmp_path)
    assert c2.resume() == 2
    spec = c2.machines["old-000001/r000"].spec
    assert spec.settings == SimSettings.legacy(attempts=15)
    assert spec.settings.fingerprint() == SimSettings.legacy().fingerprint() != SimSettings().fingerprint()
    assert isinstance(c2.campaigns["old-000001"].campaign, Campaign)
    c2.close()
