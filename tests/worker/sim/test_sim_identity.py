"""Speed-ups of the simulator must not change scores: compare evaluations with fixtures.

``data/sim_v2_identity.json`` was recorded with ``benchmarks/sim_perf_identity.py --record
--quick`` on main at 7cd1870 (simulator version 2), before the rasteriser/pipeline speed-ups.
Each case compares the full outcome (per-attempt statuses, reasons, simulated times), a hash of
every height map the pipeline saw, the chosen grasp of every attempt and the final heap poses as
exact floats. A difference means scores moved: bump ``SIM_VERSION`` (and re-record) only if that
is intended. The fixture was recorded on this project's machine (x86-64, numpy's OpenBLAS with
its SkylakeX kernels, the pinned PyBullet wheel): BLAS and Bullet floats may differ on another
CPU, where the fixture must first be re-recorded from the reference commit.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
SCRIPT = HERE.parents[2] / "benchmarks" / "sim_perf_identity.py"
#: the old default (``SimSettings.legacy()``): recorded before any speed-up and before the
#: cheaper-physics settings existed; settings equal to the old values must still reproduce it
FIXTURE = json.loads((HERE / "data" / "sim_v2_identity.json").read_text())
#: today's default ``SimSettings()`` (recorded with ``--quick --settings default`` when the
#: cheaper-physics settings became the default): a change to what the default computes shows here
FIXTURE_DEFAULT = json.loads((HERE / "data" / "sim_v2_default_identity.json").read_text())
CASES = [("legacy", i) for i in range(len(FIXTURE))] + [("default", i) for i in range(len(FIXTURE_DEFAULT))]


def _script():
    spec = importlib.util.spec_from_file_location("sim_perf_identity", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BOFARM_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def test_the_fixtures_cover_the_quick_cases() -> None:
    mod = _script()
    assert [tuple(r["case"]) for r in FIXTURE] == [tuple(c) for c in mod.QUICK_CASES]
    assert [tuple(r["case"]) for r in FIXTURE_DEFAULT] == [tuple(c) for c in mod.QUICK_CASES]
    from shared.evaluation import SimSettings

    # the legacy fixture is the old default's, under the fingerprint it always had
    assert SimSettings.legacy(attempts=6, n_instances=6).fingerprint() != SimSettings(attempts=6, n_instances=6).fingerprint()
    assert {r["settings_fingerprint"] for r in FIXTURE_DEFAULT} == {SimSettings(attempts=6, n_instances=6).fingerprint()}
    # the cases exercise grasps that deliver, drop and miss, not just empty heaps
    statuses = {a["status"] for r in FIXTURE for a in r["outcome"]["attempts"]}
    assert {"delivered", "dropped", "missed"} <= statuses


@pytest.mark.parametrize(("settings", "index"), CASES,
                         ids=[f"{s}-{(FIXTURE if s == 'legacy' else FIXTURE_DEFAULT)[i]['case'][0]}" for s, i in CASES])
def test_evaluation_is_bit_identical_to_the_recorded_one(settings: str, index: int) -> None:
    mod = _script()
    ref = (FIXTURE if settings == "legacy" else FIXTURE_DEFAULT)[index]
    got = mod.fingerprint(tuple(ref["case"]), settings)
    assert len(got["frames"]) == len(ref["outcome"]["attempts"])
    assert mod.compare(ref, got) is None, mod.compare(ref, got)
