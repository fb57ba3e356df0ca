"""The engine's proposals are bit for bit those recorded, for every engine version recorded.

``tests/bo/data/recorded_proposals/vV/PLATFORM.json`` holds, for engine (state) version V, every
proposal and the final state of the fixed-seed cases of ``tests/bo/proposal_cases.py``, one file
per numeric platform (the last bits of a GP fit differ between numpy's SIMD levels and BLAS
kernels). ``v4`` was recorded with the engine of main at 04a8332, before the speed-ups of issue
18: run with the settings a version-4 state restores with, today's engine must still propose the
very same floats (every speed-up since computes the floats of the code it replaced). ``v5`` is
the current default search. On a platform with no recording of a version the case must equal
some recorded platform's (it cannot by chance); if it equals none, nothing can be checked there
and the test is skipped with the commands that record one.
"""

from __future__ import annotations

import json

import pytest

from coordinator.bo.run import STATE_VERSION
from tests.bo.proposal_cases import CASES, ENGINES, PLATFORM, RECORDINGS, run_case

RECORDED = {
    v: {p.stem: json.loads(p.read_text()) for p in sorted((RECORDINGS / f"v{v}").glob("*.json"))} for v in ENGINES
}


def test_every_platform_records_every_case_of_its_engine() -> None:
    assert ENGINES[-1] == STATE_VERSION
    assert len(RECORDED[4]) >= 2  # main at 04a8332 on the AVX2 and the AVX-512 host
    assert len(RECORDED[STATE_VERSION]) >= 1
    for v, platforms in RECORDED.items():
        for name, doc in platforms.items():
            assert sorted(doc) == sorted(CASES), (v, name)
            assert all(c["state"]["version"] == v for c in doc.values()), (v, name)


def _want(engine: int, name: str, got: dict) -> dict:
    """The recording ``got`` must equal: this platform's, else a matching platform's (or skip)."""
    platforms = RECORDED[engine]
    if PLATFORM in platforms:
        return platforms[PLATFORM][name]
    for doc in platforms.values():
        if doc[name] == got:
            return doc[name]
    how = ("record one from 04a8332" if engine == 4 else
           "record one with `python -m tests.bo.proposal_cases record`")
    pytest.skip(f"no engine-v{engine} proposal recording for this numeric platform {PLATFORM!r} and case {name!r} "
                f"matches none of {sorted(platforms)}: {how} (tests/bo/proposal_cases.py says how)")


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("name", sorted(CASES))
def test_proposals_identical_to_recorded(engine: int, name: str) -> None:
    got = run_case(name, engine)
    want = _want(engine, name, got)
    assert len(got["proposals"]) == len(want["proposals"])
    for g, w in zip(got["proposals"], want["proposals"]):
        assert g == w, f"engine v{engine}, case {name}: iteration {w[0]} proposed {g[1]}, recorded {w[1]}"
    assert got["state"] == want["state"]


@pytest.mark.parametrize("engine", ENGINES)
def test_fallback_paths_propose_the_same(engine: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """With the library paths forced (scipy's ``minimize``, ``cmaes``'s own ``tell`` /
    ``should_stop`` / eigendecomposition, as for another scipy or cmaes) the engine still
    reproduces the recorded proposals."""
    from coordinator.bo import gp, infill

    monkeypatch.setattr(gp, "_LBFGSB_FAST", False)
    monkeypatch.setattr(infill, "_can_tell_population", lambda es: False)
    for name in ("default_n30", "batch3"):
        got = run_case(name, engine)
        assert got == _want(engine, name, got)


def test_a_recorded_old_state_restores_and_continues_as_recorded() -> None:
    """The final state recorded by the version-4 engine restores (with version 4's settings)
    and writes itself back unchanged but for the version and the fields added since."""
    from coordinator.bo import BORun
    from tests.bo.proposal_cases import as_version

    doc = RECORDED[4].get(PLATFORM) or next(iter(RECORDED[4].values()))
    for name in ("default", "batch3"):
        old = doc[name]["state"]
        run = BORun.from_state(old)
        assert run.config.cma_tol_fun_gens == 10 and run.config.cma_restart_sigma is None
        assert as_version(json.loads(json.dumps(run.to_state())), 4) == old
