"""The meta-learning flow through the service loop: every condition, developmental memory,
sources first, and two campaigns in sequence on one DuckDB file.

Real pieces: the memory (DuckDB file), the real BO engine (BORun), the memory-backed meta-learner
(PointNet similarity over the catalogue meshes, the bounds reducer, the bounding box); the
dispatcher is the in-process fake, scoring with a smooth function of the parameters so that the
reducer has a structure to find."""

from __future__ import annotations

import math

import pytest

from coordinator.meta.bounds import bounding_box_for_objects
from coordinator.service import Coordinator, MemoryMetaLearner, ObjectResolver, default_bo_factory, default_bo_restore
from memory import MemoryStore
from shared.evaluation import EvalOutcome, EvalStatus
from shared.space import DEFAULT_SPACE
from tests.farm.fakes import FakeDispatcher, JobDone, JobSpec

ALL = ["none", "bounds", "seed", "bounds+seed", "box", "extend"]  # consensus: its own test below

CAMPAIGN = """
name: every condition
known: [elbow_small, box_small]
objects: [elbow_large]
known_runs: 2
runs: 1
conditions: [none, bounds, seed, bounds+seed, box, extend]
sources_first: true
meta: {k: 2, n_seed: 3}
budget: {n_init: 6, n_infill: 2, n_final: 1}
seed: 21
"""


def smooth_score(params: dict[str, float]) -> float:
    """100 at u = 0.8 in every parameter (unit scale of the default bounds), decaying around it."""
    u = DEFAULT_SPACE.to_unit(DEFAULT_SPACE.point_to_array(params)[None, :])[0]
    return float(100.0 * math.exp(-float(((u - 0.8) ** 2).sum()) / 0.6))


class SmoothDispatcher(FakeDispatcher):
    """The fake dispatcher scoring with :func:`smooth_score`; ``on_submit`` sees every job."""

    def __init__(self, slots: int = 3, on_submit=None) -> None:
        super().__init__(slots)
        self.on_submit = on_submit

    def submit(self, job) -> None:
        if self.on_submit is not None:
            self.on_submit(job)
        super().submit(job)

    def work(self) -> int:
        self._fill()
        n = 0
        for job in self.inflight:
            out = EvalOutcome(status=EvalStatus.OK, score=smooth_score(job.request.params), evaluator="smooth")
            self.events.put(JobDone(job.job_id, 1, self.worker.worker_id, out))
            n += 1
        self.inflight = []
        return n


def make(path, disp):
    store = MemoryStore.open(path)
    resolver = ObjectResolver(store)
    c = Coordinator(store, disp, resolver=resolver, meta=MemoryMetaLearner(store, resolver),
                    bo_factory=default_bo_factory, bo_restore=default_bo_restore, job_spec=JobSpec)
    return c


def run_until_idle(c, disp, limit_s=240.0):
    import time

    t0 = time.time()
    while not c.is_idle():
        c.step(0.01)
        disp.work()
        c.drain_dispatcher()
        if time.time() - t0 > limit_s:
            raise AssertionError(f"not finished: {[(m.run_id, m.state, m.message) for m in c.machines.values()]}")


def flat(bounds):
    """{p: (lo, hi)} -> [lo1, hi1, lo2, ...] in name order (pytest.approx needs flat values)."""
    return [float(v) for n in sorted(bounds) for v in bounds[n]]


def inside(params, bounds, tol=1e-9):
    return all(bounds[n][0] - tol <= params[n] <= bounds[n][1] + tol for n in bounds)


@pytest.fixture(scope="module")
def flow(tmp_path_factory):
    """One campaign with every condition; records what the store held at each target job."""
    path = tmp_path_factory.mktemp("flow") / "m.duckdb"
    seen = {}
    holder = {}

    def on_submit(job):
        c = holder["c"]
        spec = c.machines[job.run_id].spec
        if spec.role == "target" and "first_target" not in seen:
            known = [r for r in c.store.list_runs() if r.object_name in ("elbow_small", "box_small")]
            seen["first_target"] = (
                sorted((r.run_id, r.status) for r in known),
                len(c.store.run_results()),
                [r.bounds_id for r in (c.store.latest_reduced_bounds("elbow_small", "paper"),) if r is not None],
            )

    disp = SmoothDispatcher(slots=3, on_submit=on_submit)
    c = make(path, disp)
    holder["c"] = c
    cid, n = c.submit(CAMPAIGN)
    assert n == 4 + 6
    run_until_idle(c, disp)
    yield c, cid, seen
    c.close()
    c.store.close()


def target_runs(c, cid):
    return {r.condition: r for r in c.store.list_runs(campaign_id=cid) if r.object_name == "elbow_large"}


def test_targets_wait_for_their_sources_and_their_procedural_memory(flow):
    c, cid, seen = flow
    statuses, n_results, paper_ids = seen["first_target"]
    # when the first target job was submitted, every known run was done, its optimum stored,
    # and the sources' reduced bounds already recomputed by the developmental update
    assert len(statuses) == 4 and all(st == "done" for _, st in statuses)
    assert n_results == 4
    assert len(paper_ids) == 1
    assert all(r.status == "done" for r in c.store.list_runs(campaign_id=cid))


def test_run_results_hold_each_runs_optimum(flow):
    c, cid, _ = flow
    res = {r.run_id: r for r in c.store.run_results()}
    assert len(res) == 10
    for r in res.values():
        finals = [e for e in c.store.evaluations(run_id=r.run_id) if e.phase.value == "final"]
        assert len(finals) == 1 and finals[0].params == pytest.approx(r.best_params)
        assert r.final_mean == pytest.approx(finals[0].score)


def test_similar_object_chosen_by_similarity_and_recorded(flow):
    c, cid, _ = flow
    runs = target_runs(c, cid)
    assert set(runs) == set(ALL)
    assert runs["none"].similar_object is None and runs["none"].setup is None and runs["none"].bounds is None
    for cond in ALL[1:]:
        r = runs[cond]
        s = r.setup
        assert s["condition"] == cond and not s["pinned"]
        assert s["candidates"] == ["box_small", "elbow_small"]
        # PointNet (or the fallback) puts the elbow's sibling nearest
        assert r.similar_object == s["source"] == "elbow_small"
        assert r.similar_distance == pytest.approx(s["distance"]) and r.similar_distance >= 0
    box = runs["box"].setup["similar"]
    assert [x["object"] for x in box] == ["elbow_small", "box_small"]
    assert box[0]["distance"] <= box[1]["distance"]


def test_reduced_bounds_come_from_the_procedural_memory(flow):
    c, cid, _ = flow
    runs = target_runs(c, cid)
    paper = c.store.latest_reduced_bounds("elbow_small", "paper")
    known_runs = sorted(r.run_id for r in c.store.list_runs(campaign_id=cid) if r.object_name == "elbow_small")
    assert sorted(paper.source_runs) == known_runs and paper.provenance["N"] == paper.n_total == 16
    n_paper = c.store.query("SELECT count(*) FROM reduced_bounds WHERE object_name = 'elbow_small' AND method = 'paper'")[1][0][0]
    assert n_paper == 1  # computed once, when elbow_small's runs completed; both conditions reused it
    for cond in ("bounds", "bounds+seed"):
        r = runs[cond]
        assert r.setup["bounds_id"] == paper.bounds_id and r.setup["bounds_reused"] is True
        assert r.setup["bounds_method"] == "paper"
        assert flat(r.bounds) == pytest.approx(flat(paper.bounds))
    ext = runs["extend"]
    assert ext.setup["bounds_method"] == "extension"
    rec = c.store.latest_reduced_bounds("elbow_small", "extension")
    assert ext.setup["bounds_id"] == rec.bounds_id and flat(ext.bounds) == pytest.approx(flat(rec.bounds))
    assert rec.provenance["thresholds"]["extension"] is not None


def test_seed_points_are_the_sources_best_parameters(flow):
    c, cid, _ = flow
    runs = target_runs(c, cid)
    best = [dict(r.best_params) for r in sorted(c.store.run_results("elbow_small"), key=lambda r: (-r.final_mean, r.run_id))]
    seed = runs["seed"].setup
    assert seed["seed_points"] == [pytest.approx(p) for p in best[:2]]  # 2 runs < n_seed = 3
    initial = [e.params for e in c.store.evaluations(run_id=runs["seed"].run_id) if e.phase.value == "initial"]
    for p in seed["seed_points"]:
        assert any(q == pytest.approx(p) for q in initial)
    bs = runs["bounds+seed"].setup
    assert len(bs["seed_points"]) + len(bs["seed_points_outside"]) == 2
    for p in bs["seed_points"]:
        assert inside(p, runs["bounds+seed"].bounds)
    for p in bs["seed_points_outside"]:
        assert not inside(p, runs["bounds+seed"].bounds)
    assert runs["bounds"].setup["seed_points"] == [] and runs["box"].setup["seed_points"] == []


def test_box_spans_the_best_points_of_the_k_most_similar(flow):
    c, cid, _ = flow
    box = target_runs(c, cid)["box"]
    # recomputed from the memory now: the two known objects' runs (the targets' runs came later
    # and are not objects of the box)
    ref = bounding_box_for_objects(c.store, ["elbow_small", "box_small"], DEFAULT_SPACE)
    known = {r.run_id for r in c.store.list_runs(campaign_id=cid) if r.object_name in ("elbow_small", "box_small")}
    assert set(box.setup["bounds_source_runs"]) == known
    assert box.setup["bounds_method"] == "bbox" and flat(box.bounds) == pytest.approx(flat(ref.space.bounds()))
    assert box.bounds != DEFAULT_SPACE.bounds()


def test_every_evaluation_lies_in_its_runs_bounds(flow):
    c, cid, _ = flow
    for r in c.store.list_runs(campaign_id=cid):
        b = r.bounds or DEFAULT_SPACE.bounds()
        evs = c.store.evaluations(run_id=r.run_id)
        assert len(evs) == 9
        assert all(inside(e.params, b) for e in evs), r.condition


def test_the_targets_own_procedural_memory_is_updated_too(flow):
    c, cid, _ = flow
    rec = c.store.latest_reduced_bounds("elbow_large", "paper")
    # elbow_large's finished runs: 6, in several bounds; the default-bounds ones (none, seed)
    # give 2 x 8 = 16 search iterations
    assert rec is not None
    assert sorted(rec.source_runs) == sorted(r.run_id for c_, r in target_runs(c, cid).items() if c_ in ("none", "seed"))


def test_report_reads_every_condition(flow, tmp_path):
    from coordinator.report import build_report

    c, cid, _ = flow
    rep = build_report(c.store, cid, tmp_path / "rep")
    assert rep.data.conditions == ALL
    assert {t.condition for t in rep.tests} == set(ALL[1:])
    assert (tmp_path / "rep" / "index.html").exists()
    assert {r.condition for r in rep.results if r.object_name == "elbow_large"} == set(ALL)
    used = {u.source: u for u in rep.data.bounds_used}
    assert used["box(elbow_small, box_small)"].method == "bbox"
    paper = c.store.latest_reduced_bounds("elbow_small", "paper")
    by_id = {u.bounds_id: u for u in rep.data.bounds_used if u.source == "elbow_small"}
    assert paper.bounds_id in by_id and by_id[paper.bounds_id].n_total == 16
    assert "box(elbow_small, box_small)" in (tmp_path / "rep" / "bounds.md").read_text()


def test_two_campaigns_in_sequence_on_one_file(tmp_path):
    """The second campaign, in a new coordinator on the same file, finds the first's object by
    similarity and searches in the reduced bounds stored when that object's runs completed."""
    path = tmp_path / "seq.duckdb"
    d1 = SmoothDispatcher()
    c1 = make(path, d1)
    cid1, _ = c1.submit("name: first\nobjects: [elbow_small, box_small]\nruns: 2\n"
                        "budget: {n_init: 6, n_infill: 2, n_final: 1}\nseed: 2\n")
    run_until_idle(c1, d1)
    stored = c1.store.latest_reduced_bounds("elbow_small", "paper")
    assert stored is not None and sorted(stored.source_runs) == sorted(
        r.run_id for r in c1.store.list_runs(campaign_id=cid1) if r.object_name == "elbow_small")
    assert c1.store.latest_reduced_bounds("box_small", "paper") is not None
    c1.close()
    c1.store.close()

    d2 = SmoothDispatcher()
    c2 = make(path, d2)
    assert c2.resume() == 0
    cid2, n = c2.submit("name: second\nobjects: [elbow_large]\nruns: 2\nconditions: [bounds]\n"
                        "budget: {n_init: 6, n_infill: 2, n_final: 1}\nseed: 3\n")
    assert n == 2
    run_until_idle(c2, d2)
    for r in c2.store.list_runs(campaign_id=cid2):
        assert r.status == "done" and r.similar_object == "elbow_small"
        assert r.setup["candidates"] == ["box_small", "elbow_small"] and r.similar_distance is not None
        assert r.setup["bounds_id"] == stored.bounds_id and r.setup["bounds_reused"]
        assert flat(r.bounds) == pytest.approx(flat(stored.bounds))
    n_paper = c2.store.query("SELECT count(*) FROM reduced_bounds WHERE object_name = 'elbow_small'")[1][0][0]
    assert n_paper == 1  # nothing recomputed: the second campaign used the stored bounds
    # and the new object now has its own procedural memory, from its runs in reduced bounds
    own = c2.store.latest_reduced_bounds("elbow_large", "paper")
    assert own is not None and sorted(own.source_runs) == sorted(r.run_id for r in c2.store.list_runs(campaign_id=cid2))
    assert flat(own.source_bounds) == pytest.approx(flat(stored.bounds))
    c2.close()
    c2.store.close()


def test_a_pinned_source_is_used_and_recorded_as_pinned(flow):
    """Pinned to box_small although elbow_small is nearer: no similarity choice, no distance."""
    c, _, _ = flow
    disp = c.dispatcher
    cid, _ = c.submit("name: pinned\nobjects: [elbow_large]\nconditions: [seed]\nsource: {elbow_large: box_small}\n"
                      "meta: {n_seed: 1}\nbudget: {n_init: 3, n_infill: 0, n_final: 1}\nseed: 4\n")
    run_until_idle(c, disp)
    (r,) = c.store.list_runs(campaign_id=cid)
    assert r.status == "done" and r.similar_object == "box_small" and r.similar_distance is None
    assert r.setup["pinned"] and r.setup["candidates"] == [] and r.setup["distance"] is None
    best = max(c.store.run_results("box_small"), key=lambda x: (x.final_mean, x.run_id))
    assert r.setup["seed_points"] == [pytest.approx(best.best_params)]


CONSENSUS_CAMPAIGN = """
name: consensus
known: [elbow_small]
objects: [elbow_large]
source: {elbow_large: elbow_small}
known_runs: 2
runs: 1
conditions: [bounds, consensus]
sources_first: true
budget: {n_init: 8, n_infill: 4, n_final: 1}
seed: 5
"""


def test_consensus_condition_searches_the_hull_of_per_run_boxes(tmp_path):
    from coordinator.meta.bounds import reduce_bounds_per_run_for_object
    from coordinator.meta.conditions import reduction_seed

    disp = SmoothDispatcher(slots=3)
    c = make(tmp_path / "m.duckdb", disp)
    try:
        cid, n = c.submit(CONSENSUS_CAMPAIGN)
        assert n == 2 + 2
        run_until_idle(c, disp)
        runs = target_runs(c, cid)
        assert all(r.status == "done" for r in c.store.list_runs(campaign_id=cid))
        cons = runs["consensus"]
        assert cons.setup["bounds_method"] == "consensus" and cons.similar_object == "elbow_small"
        known_runs = [r for r in c.store.list_runs(campaign_id=cid) if r.object_name == "elbow_small"]
        known = sorted(r.run_id for r in known_runs)
        # recomputed from the memory: each known run reduced alone, the hull of their boxes
        ref = reduce_bounds_per_run_for_object(c.store, "elbow_small", rng=reduction_seed(known_runs), runs=known)
        assert len(ref.per_run) == 2 and sorted(ref.source_runs) == known
        assert flat(cons.bounds) == pytest.approx(flat(ref.space.bounds()))
        rec = c.store.latest_reduced_bounds("elbow_small", "consensus")
        assert cons.setup["bounds_id"] == rec.bounds_id and sorted(rec.source_runs) == known
        assert len(rec.provenance["per_run"]) == 2
        for per in ref.per_run:
            for p, (lo, hi) in per.space.bounds().items():
                assert cons.bounds[p][0] <= lo + 1e-9 and hi <= cons.bounds[p][1] + 1e-9
        # the paper's pooled box is a different box (the hull of per-run boxes is never narrower
        # than either run's box, the pooled one can be)
        assert runs["bounds"].setup["bounds_method"] == "paper"
        for r in runs.values():
            assert all(inside(e.params, r.bounds) for e in c.store.evaluations(run_id=r.run_id))
    finally:
        c.close()
        c.store.close()


def test_a_rerun_of_a_meta_campaign_learns_the_same_bounds_and_results(tmp_path):
    """The same campaign file submitted again (a new campaign id, so new run ids) on a fresh memory
    gives the same reduced bounds — the DvdM Monte-Carlo p-values included, which depend on the
    reducer's seed — the same target bounds and the same results."""
    got = []
    for k in (1, 2):
        disp = SmoothDispatcher(slots=3)
        c = make(tmp_path / f"m{k}.duckdb", disp)
        try:
            cid, _ = c.submit(CONSENSUS_CAMPAIGN)
            run_until_idle(c, disp)
            rec = c.store.latest_reduced_bounds("elbow_small", "paper")
            results = sorted((r.object_name, r.condition, r.final_mean, sorted(r.best_params.items()))
                             for r in c.store.run_results() if r.campaign_id == cid)
            targets = {cond: r.bounds for cond, r in target_runs(c, cid).items()}
            prov = {k: v for k, v in rec.provenance.items() if k != "source_runs"}  # the ids differ, of course
            got.append((cid, rec.source_runs, (rec.bounds, prov, targets, results)))
        finally:
            c.close()
            c.store.close()
    (cid1, runs1, same1), (cid2, runs2, same2) = got
    assert cid1 != cid2 and set(runs1).isdisjoint(runs2)
    assert any("p_dvdm" in p for p in same1[1]["params"])  # the Monte-Carlo p-values are compared
    assert same1 == same2


def test_consensus_with_too_few_iterations_per_run_aborts_the_run_with_the_reason(tmp_path):
    disp = SmoothDispatcher(slots=3)
    c = make(tmp_path / "m.duckdb", disp)
    try:
        # 6 + 2 = 8 search iterations per known run: the pooled reduction has 16, enough; a
        # single run needs 12
        cid, _ = c.submit(CONSENSUS_CAMPAIGN.replace("n_init: 8, n_infill: 4", "n_init: 6, n_infill: 2"))
        run_until_idle(c, disp)
        runs = target_runs(c, cid)
        assert runs["bounds"].status == "done"
        bad = runs["consensus"]
        assert bad.status == "aborted"
        msg = bad.status_reason or ""  # stored with the run (also in `farm status` and the log)
        assert msg == c.machines[bad.run_id].message
        assert "elbow_small" in msg and "too short" in msg and "condition `bounds`" in msg
        assert c.store.evaluations(run_id=bad.run_id) == []
    finally:
        c.close()
        c.store.close()


LEGACY_SIM = "sim: {sim_version: 2, resettle_max_s: 0.6, settle_check_steps: 6, freeze_when_clear: false, hull_vertex_budget: null}\n"


def test_meta_learning_only_learns_from_runs_under_the_same_simulator_settings(tmp_path):
    """A known object optimised under the old simulator default cannot feed a target measured
    under the new one (another score level): the set-up fails saying so; under the old settings
    the same target learns from those runs."""
    from shared.evaluation import SimSettings

    disp = SmoothDispatcher(slots=3)
    c = make(tmp_path / "m.duckdb", disp)
    try:
        base = "budget: {n_init: 6, n_infill: 2, n_final: 1}\n"
        src, _ = c.submit("name: source\nobjects: [elbow_small]\nruns: 2\nseed: 3\n" + base + LEGACY_SIM)
        run_until_idle(c, disp)
        old_runs = sorted(r.run_id for r in c.store.list_runs(campaign_id=src))
        assert c.store.runs_with_other_settings(SimSettings()) == set(old_runs)
        assert c.store.runs_with_other_settings(SimSettings.legacy()) == set()
        # attempts and the time limit do not change the score level
        assert c.store.runs_with_other_settings(SimSettings.legacy(attempts=6, time_limit_s=30.0)) == set()
        target = "objects: [elbow_large]\nconditions: [bounds, box, seed]\nsource: {elbow_large: elbow_small}\nseed: 4\n" + base
        new, _ = c.submit("name: new settings\n" + target)
        run_until_idle(c, disp)
        runs = c.store.list_runs(campaign_id=new)
        assert {r.status for r in runs} == {"aborted"}
        assert all("other settings" in (r.status_reason or "") for r in runs), [r.status_reason for r in runs]
        old, _ = c.submit("name: old settings\n" + target + LEGACY_SIM)
        run_until_idle(c, disp)
        runs = {r.condition: r for r in c.store.list_runs(campaign_id=old)}
        assert {r.status for r in runs.values()} == {"done"}
        assert runs["bounds"].bounds is not None and runs["bounds"].similar_object == "elbow_small"
        setup = runs["bounds"].setup
        assert sorted(setup["bounds_source_runs"]) == old_runs
        # the source optimised again under the new settings: its developmental memory is
        # recomputed from those runs only, not from a mix of both settings
        again, _ = c.submit("name: source again\nobjects: [elbow_small]\nruns: 2\nseed: 5\n" + base)
        run_until_idle(c, disp)
        new_runs = sorted(r.run_id for r in c.store.list_runs(campaign_id=again))
        assert sorted(c.store.latest_reduced_bounds("elbow_small", "paper").source_runs) == new_runs
    finally:
        c.close()
