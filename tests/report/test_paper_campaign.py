"""examples/paper.yaml: a valid campaign that follows the paper's protocol (issue 7, item 5)."""

from __future__ import annotations

from pathlib import Path

from coordinator.campaign import Condition, expand_runs, load_campaign
from shared import catalogue as cat

PAPER = Path(__file__).resolve().parents[2] / "examples" / "paper.yaml"


def test_paper_campaign_follows_the_protocol() -> None:
    c = load_campaign(PAPER, known_objects=cat.catalogue().keys())
    assert c.name == "paper"
    assert len(c.objects) == 7 and sorted(c.source.items()) == sorted(cat.pairs())  # each with its sibling
    assert sorted(c.known) == sorted(c.source.values()) and c.sources_first  # known objects first
    assert c.runs == 6 and c.conditions == [Condition.NONE, Condition.BOUNDS]
    assert (c.budget.n_init, c.budget.n_infill, c.budget.n_final) == (10, 20, 5)
    assert c.settings.attempts == 15
    runs = expand_runs(c, "paper-000000")
    targets = [r for r in runs if r.role == "target"]
    assert len(targets) == 7 * 2 * 6 and all(r.wait_for_sources for r in targets)
    assert all(r.source == c.source[r.object_name] for r in targets if r.condition is Condition.BOUNDS)


def test_the_transfer_companion_runs_the_same_targets_on_the_known_runs_in_memory() -> None:
    """examples/paper_transfer.yaml: the paper's targets under `transfer` (eager), the same pairs,
    budget, attempts and seed, and no known runs of its own (it learns from paper.yaml's)."""
    paper = load_campaign(PAPER, known_objects=cat.catalogue().keys())
    c = load_campaign(PAPER.with_name("paper_transfer.yaml"), known_objects=cat.catalogue().keys())
    assert c.objects == paper.objects and c.source == paper.source and not c.known
    assert c.conditions == [Condition.TRANSFER] and c.meta.transfer == "eager"
    assert (c.runs, c.budget, c.settings.attempts, c.seed) == (paper.runs, paper.budget, paper.settings.attempts, paper.seed)
