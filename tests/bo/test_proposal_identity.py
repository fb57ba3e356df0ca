"""The engine's proposals are bit for bit those recorded from main before the speed-ups.

``tests/bo/data/recorded_proposals.json`` was written by ``python -m tests.bo.proposal_cases
record`` with the engine of main at 04a8332 (docs/bo.md, "Proposal time"); every speed-up of
the GP fit, EQI and the CMA-ES loop since is meant to compute the same floats, so each case
must reproduce every proposal (exact, ``float.hex``) and the final state (RNG, warm start,
observations, result).
"""

from __future__ import annotations

import json

import pytest

from tests.bo.proposal_cases import CASES, DATA, run_case

RECORDED = json.loads(DATA.read_text())


def test_every_case_is_recorded() -> None:
    assert sorted(RECORDED) == sorted(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_proposals_identical_to_recorded_main(name: str) -> None:
    got = run_case(name)
    want = RECORDED[name]
    assert len(got["proposals"]) == len(want["proposals"])
    for g, w in zip(got["proposals"], want["proposals"]):
        assert g == w, f"case {name}: iteration {w[0]} proposed {g[1]}, recorded {w[1]}"
    assert got["state"] == want["state"]


def test_fallback_paths_propose_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the library paths forced (scipy's ``minimize``, ``cmaes``'s own ``tell`` /
    ``should_stop`` / eigendecomposition, as for another scipy or cmaes) the engine still
    reproduces the recorded proposals."""
    from coordinator.bo import gp, infill

    monkeypatch.setattr(gp, "_LBFGSB_FAST", False)
    monkeypatch.setattr(infill, "_can_tell_population", lambda es: False)
    for name in ("default_n30", "batch3"):
        assert run_case(name) == RECORDED[name]
