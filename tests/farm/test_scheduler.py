"""The scheduler: priority, then age, round-robin across runs, capacity in points."""

from coordinator.scheduler import Candidate, Scheduler


def cand(run, camp, idx, prio=0, order=0, size=1):
    return Candidate(run, camp, idx, prio, order, size)


def test_no_capacity_no_pick():
    assert Scheduler().pick([cand("a", "c", 0)], 0) == []


def test_priority_then_age():
    cs = [cand("old0", "old", 0, 0, 1), cand("new0", "new", 0, 0, 2), cand("hi0", "hi", 0, 5, 3)]
    assert Scheduler().pick(cs, 3) == ["hi0", "old0", "new0"]
    assert Scheduler().pick(cs, 1) == ["hi0"]


def test_round_robin_within_a_campaign():
    s = Scheduler()
    cs = [cand(f"r{i}", "c", i) for i in range(4)]
    assert s.pick(cs, 2) == ["r0", "r1"]
    assert s.pick(cs, 2) == ["r2", "r3"]
    assert s.pick(cs, 3) == ["r0", "r1", "r2"]
    assert s.pick([c for c in cs if c.run_id != "r3"], 1) == ["r0"]


def test_batch_sizes_consume_capacity():
    s = Scheduler()
    cs = [cand("a", "c", 0, size=10), cand("b", "c", 1, size=10)]
    assert s.pick(cs, 2) == ["a"]  # one idle slot is enough to start a batch
    assert s.pick(cs, 11) == ["b", "a"]
