"""coordinator.meta.conditions (pure set-up logic) and the campaign file's meta-learning fields."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from coordinator.campaign import Condition, expand_runs, parse_campaign
from coordinator.meta.conditions import BoundsChoice, MetaSetup, choose_source_runs, plan_setup, reduction_seed
from shared.errors import ConfigError, MetaLearningError
from shared.space import DEFAULT_SPACE

LOW = {n: p.lo for n, p in zip(DEFAULT_SPACE.names, DEFAULT_SPACE.parameters)}
MID = {n: p.lo + 0.5 * p.width for n, p in zip(DEFAULT_SPACE.names, DEFAULT_SPACE.parameters)}
UPPER_HALF = {n: (p.lo + 0.4 * p.width, p.hi) for n, p in zip(DEFAULT_SPACE.names, DEFAULT_SPACE.parameters)}


class Meta:
    """A meta-learner with every optional method; distances = index in ``order``."""

    def __init__(self, order=("a", "b", "c")):
        self.order = list(order)
        self.calls = []

    def most_similar(self, target, candidates):
        return self.nearest(target, candidates, 1)[0]

    def nearest(self, target, candidates, k):
        self.calls.append(("nearest", target, tuple(candidates), k))
        ranked = sorted(candidates, key=self.order.index)
        return [(n, float(self.order.index(n))) for n in ranked[:k]]

    def reduced_bounds(self, source, seed):
        raise AssertionError("source_bounds is preferred when present")

    def source_bounds(self, source, method):
        self.calls.append(("bounds", source, method))
        return BoundsChoice(bounds=dict(UPPER_HALF), method=method, bounds_id=7, source_runs=("r1",))

    def bounding_box(self, sources, margin=0.0):
        self.calls.append(("box", tuple(sources), margin))
        return BoundsChoice(bounds=dict(UPPER_HALF), method="bbox")

    def seed_points(self, source, k):
        self.calls.append(("seed", source, k))
        return [dict(MID), dict(LOW)][:k]


def spec(cond, text_extra=""):
    c = parse_campaign(
        f"name: t\nobjects: [x]\nconditions: [{cond}]\nbudget: {{n_init: 6, n_infill: 1, n_final: 1}}\n{text_extra}"
    )
    return expand_runs(c, "cid")[0]


def test_none_needs_nothing():
    m = Meta()
    s = plan_setup(spec("none"), ["a"], m)
    assert s == MetaSetup(condition="none") and m.calls == [] and s.space() == DEFAULT_SPACE and s.message() is None


@pytest.mark.parametrize("cond", ["bounds", "seed", "bounds+seed", "box", "extend", "transfer"])
def test_meta_condition_without_source_fails_with_what_to_do(cond):
    with pytest.raises(MetaLearningError, match="pin one with `source"):
        plan_setup(spec(cond), ["x"], Meta())  # only the target itself has runs


def test_bounds_picks_the_nearest_and_records_it():
    m = Meta()
    s = plan_setup(spec("bounds"), ["c", "b", "x"], m)
    assert (s.source, s.distance, s.pinned, s.candidates) == ("b", 1.0, False, ("b", "c"))
    assert s.bounds == UPPER_HALF and s.bounds_choice.bounds_id == 7 and s.seed_points == ()
    assert ("bounds", "b", "paper") in m.calls
    j = s.to_json()
    assert j["bounds_id"] == 7 and j["bounds"]["p1"] == list(UPPER_HALF["p1"]) and j["similar"] == [{"object": "b", "distance": 1.0}]
    assert "similar object: b (distance 1)" == s.message()


def test_pinned_source_skips_the_similarity_module():
    m = Meta()
    s = plan_setup(spec("extend", "source: {x: c}\n"), [], m)
    assert (s.source, s.distance, s.pinned, s.candidates) == ("c", None, True, ())
    assert not any(c[0] == "nearest" for c in m.calls) and ("bounds", "c", "extension") in m.calls
    assert "(pinned)" in s.message()


def test_seed_points_default_count_and_bounds_seed_keeps_only_points_inside():
    m = Meta()
    s = plan_setup(spec("seed"), ["a"], m)
    assert ("seed", "a", 3) in m.calls  # n_init // 2
    assert s.bounds is None and s.seed_points == (MID, LOW)
    s2 = plan_setup(spec("bounds+seed"), ["a"], Meta())
    # LOW lies below the reduced lower bounds: not seeded, recorded as such
    assert s2.seed_points == (MID,) and s2.seed_points_outside == (LOW,)
    assert "1 outside the bounds not seeded" in s2.message()
    s3 = plan_setup(spec("seed", "meta: {n_seed: 1}\n"), ["a"], m)
    assert s3.seed_points == (MID,)


def test_box_uses_the_k_nearest():
    m = Meta()
    s = plan_setup(spec("box", "meta: {k: 2, box_margin: 0.1}\n"), ["c", "a", "b"], m)
    assert [n for n, _ in s.similar] == ["a", "b"] and s.source == "a" and s.distance == 0.0
    assert ("box", ("a", "b"), 0.1) in m.calls and s.bounds_choice.method == "bbox"
    assert s.space().bounds() == UPPER_HALF


def test_transfer_uses_the_k_nearest_in_the_default_bounds_without_seeds():
    m = Meta()
    s = plan_setup(spec("transfer", "meta: {k: 2}\n"), ["c", "a", "b"], m)
    assert [n for n, _ in s.similar] == ["a", "b"] and s.bounds is None and s.seed_points == ()
    assert not any(c[0] in ("bounds", "box", "seed") for c in m.calls)  # the TransferRun does the rest
    assert Condition.TRANSFER.transfers and not Condition.TRANSFER.reduces_bounds
    s = MetaSetup(condition="transfer", source="a", distance=0.0, similar=(("a", 0.0), ("b", 1.0)),
                  transfer_sources=({"name": "a", "used": True, "reason": None},
                                    {"name": "b", "used": False, "reason": "3 usable points"}))
    assert s.message() == "similar object: a (distance 0); transfer from a (b skipped: 3 usable points)"
    assert s.to_json()["transfer_sources"][1]["reason"] == "3 usable points"


def test_transfer_engine_default_and_eager():
    import numpy as np

    from coordinator.meta.transfer import SourceRun, TransferConfig
    from coordinator.service.setup import transfer_run

    rng = np.random.default_rng(0)
    src = [SourceRun("a", DEFAULT_SPACE.from_unit(rng.random((12, DEFAULT_SPACE.dim))), list(np.linspace(0, 60, 12)))]
    run = transfer_run(spec("transfer"), DEFAULT_SPACE, src)
    assert run.transfer == TransferConfig() and run.config.n_init == 6 and run.seed == spec("transfer").bo_seed
    eager = transfer_run(spec("transfer", "meta: {transfer: eager}\n"), DEFAULT_SPACE, src)
    assert eager.transfer == TransferConfig.eager() and len(eager.sources[0].seed_points) == 3
    with pytest.raises(ConfigError, match="meta.transfer"):
        spec("transfer", "meta: {transfer: greedy}\n")


def test_minimal_meta_learner_supports_the_paper_conditions_only():
    class Minimal:
        def most_similar(self, target, candidates):
            return candidates[0], 0.5

        def reduced_bounds(self, source, seed):
            return dict(UPPER_HALF)

        def seed_points(self, source, k):
            return [dict(MID)]

    s = plan_setup(spec("bounds+seed"), ["a"], Minimal())
    assert s.bounds == UPPER_HALF and s.seed_points == (MID,)
    with pytest.raises(MetaLearningError, match="cannot compute a bounding box"):
        plan_setup(spec("box"), ["a"], Minimal())
    with pytest.raises(MetaLearningError, match="cannot compute extension bounds"):
        plan_setup(spec("extend"), ["a"], Minimal())


@dataclass
class R:
    run_id: str
    status: str
    bounds: dict | None


def test_choose_source_runs():
    red = {"p1": (0.0, 1.0)}
    runs = [R("r1", "done", None), R("r2", "done", red), R("r3", "aborted", None), R("r4", "done", None), R("r5", "done", red),
            R("r6", "done", red)]
    assert choose_source_runs(runs) == ["r1", "r4"]
    assert choose_source_runs(runs, prefer_default=False) == ["r2", "r5", "r6"]
    assert choose_source_runs(runs[1:2]) == ["r2"]  # no default-bounds run: the reduced ones
    assert choose_source_runs([R("r1", "done", None)], prefer_default=False) == ["r1"]
    assert choose_source_runs([R("r1", "running", None)]) == []


def test_reduction_seed_depends_on_the_runs_seeds_only():
    from types import SimpleNamespace as Run

    a, b = Run(run_id="c1/r000", object_name="mug", seed=11), Run(run_id="c1/r001", object_name="mug", seed=12)
    assert reduction_seed([a, b]) == reduction_seed([b, a]) != reduction_seed([a, Run(run_id="c1/r002", object_name="mug", seed=13)])
    # a rerun of the campaign: new campaign id, so new run ids, the same run seeds -> the same seed
    rerun = [Run(run_id="c2/r000", object_name="mug", seed=11), Run(run_id="c2/r001", object_name="mug", seed=12)]
    assert reduction_seed(rerun) == reduction_seed([a, b])
    assert reduction_seed([a]) != reduction_seed([Run(run_id="c1/r000", object_name="cup", seed=11)])
    assert 0 <= reduction_seed([a]) < 2**31


def test_campaign_meta_fields_are_validated():
    c = parse_campaign("name: t\nobjects: [x]\nconditions: [none, bounds+seed, box, extend]\nmeta: {k: 4}\n")
    assert [x.value for x in c.conditions] == ["none", "bounds+seed", "box", "extend"]
    assert expand_runs(c, "cid")[3].meta.k == 4 and expand_runs(c, "cid")[1].n_seed == 5
    assert Condition.BOUNDS_SEED.reduces_bounds and Condition.BOUNDS_SEED.seeds_design
    assert not Condition.BOX.reduces_bounds and Condition.EXTEND.reduces_bounds and Condition.BOX.needs_source
    with pytest.raises(ConfigError, match=r"meta.n_seed \(11\) is larger than the initial design"):
        parse_campaign("name: t\nobjects: [x]\nmeta: {n_seed: 11}\n")
    with pytest.raises(ConfigError, match=r"meta.k: Input should be greater than or equal to 1 \(got 0\)"):
        parse_campaign("name: t\nobjects: [x]\nmeta: {k: 0}\n")
    with pytest.raises(ConfigError, match=r"meta.boxk: Extra inputs are not permitted"):
        parse_campaign("name: t\nobjects: [x]\nmeta: {boxk: 2}\n")
    with pytest.raises(ConfigError, match=r"conditions\[0\]: Input should be 'none', 'bounds', 'seed', 'bounds\+seed', 'box', 'extend', 'consensus' or 'transfer'"):
        parse_campaign("name: t\nobjects: [x]\nconditions: [bound]\n")
