"""The engine's proposals are bit for bit those recorded from main before the speed-ups.

``tests/bo/data/recorded_proposals/PLATFORM.json`` was written by ``python -m
tests.bo.proposal_cases record`` with the engine of main at 04a8332 (docs/bo.md, "Proposal
time"), one file per numeric platform (the last bits of a GP fit differ between numpy's SIMD
levels and BLAS kernels); every speed-up of the GP fit, EQI and the CMA-ES loop since is meant to
compute the same floats, so each case must reproduce every proposal (exact, ``float.hex``) and
the final state (RNG, warm start, observations, result). On a platform with no recording the
case must equal some recorded platform's (it cannot by chance); if it equals none, nothing can be
checked there and the test is skipped with the commands that record one.
"""

from __future__ import annotations

import json

import pytest

from tests.bo.proposal_cases import CASES, DATA, RECORDINGS, run_case

PLATFORMS = {p.stem: json.loads(p.read_text()) for p in sorted(RECORDINGS.glob("*.json"))}
HERE = DATA.stem
RECORDED = PLATFORMS.get(HERE)


def test_every_platform_records_every_case() -> None:
    assert len(PLATFORMS) >= 2
    for name, doc in PLATFORMS.items():
        assert sorted(doc) == sorted(CASES), name


def _want(name: str, got: dict) -> dict:
    """The recording ``got`` must equal: this platform's, else a matching platform's (or skip)."""
    if RECORDED is not None:
        return RECORDED[name]
    for doc in PLATFORMS.values():
        if doc[name] == got:
            return doc[name]
    pytest.skip(f"no proposal recording for this numeric platform {HERE!r} and case {name!r} matches none of "
                f"{sorted(PLATFORMS)}: record one from 04a8332 (tests/bo/proposal_cases.py says how)")


@pytest.mark.parametrize("name", sorted(CASES))
def test_proposals_identical_to_recorded_main(name: str) -> None:
    got = run_case(name)
    want = _want(name, got)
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
        got = run_case(name)
        assert got == _want(name, got)
