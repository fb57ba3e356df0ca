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
