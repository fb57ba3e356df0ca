"""Speed-ups of the simulator must not change scores: compare evaluations with fixtures.

``data/identity/PLATFORM/legacy.json`` holds the old default (``SimSettings.legacy()``), recorded
with ``benchmarks/sim_perf_identity.py --record --quick`` on the code of 7cd1870 (simulator
version 2, before the rasteriser/pipeline speed-ups and before the cheaper-physics settings);
``default.json`` simulator version 2's later default ``SimSettings(sim_version=2)``, recorded
with ``--quick --settings default`` on 1e347c7 (when those settings became the default);
``v3.json`` simulator version 3's default ``SimSettings(sim_version=3)``, recorded with ``--quick
--settings v3`` on 568b747 (version 3's code of record; on ``x86_64-avx512_icl-openblas_SkylakeX``
and ``x86_64-avx2-openblas_Haswell``); ``v4.json`` version 4's default (then ``SimSettings()``),
recorded with ``--quick --settings v4`` on its code of record, and ``v5.json`` version 5's
default ``SimSettings()``, recorded with ``--quick --settings v5`` on its code of record
(``REFERENCE``; both so far on ``x86_64-avx2-openblas_Haswell`` only). Each case compares the full outcome
(per-attempt statuses, reasons, simulated times), a hash of every height map the pipeline saw,
the chosen grasp of every attempt and the final heap poses as exact floats. A difference means
scores moved: bump ``SIM_VERSION`` (and re-record) only if that is intended.

Exact floats hold on one numeric platform (``numeric_platform()`` of the script: the CPU's SIMD
level numpy uses and the BLAS kernels chosen for it): the AVX-512 Intel host the first fixtures
were recorded on and an AVX2 AMD host give different last bits, then different grasps, for the
same code. So there is one fixture directory per platform. On a platform without one the test
accepts floats identical to any recorded platform's (that cannot happen by chance); otherwise it
cannot check anything there, so it is skipped (reported as such, never as a pass) with the
commands that record the platform's fixture from the reference commits (never from the code
under test).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.benchmark_scripts import load_benchmark

HERE = Path(__file__).resolve().parent
IDENTITY = HERE / "data" / "identity"
#: per fixture kind: the commit whose simulator is the code of record, and the commit whose
#: identity script records it (the script came after 7cd1870; its first version fits that tree)
REFERENCE = {"legacy": ("7cd1870", "2beee66"), "default": ("1e347c7", "1e347c7"), "v3": ("568b747", "568b747"),
             "v4": ("3eecf9a", "3eecf9a"), "v5": ("cf18e16", "cf18e16")}
#: the ``--settings`` of the identity script that records each kind
SETTINGS_FLAG = {"legacy": "", "default": " --settings default", "v3": " --settings v3", "v4": " --settings v4",
                 "v5": " --settings v5"}


MOD = load_benchmark("sim_perf_identity")
PLATFORM = MOD.numeric_platform()
CASES = [(kind, i) for kind in REFERENCE for i in range(len(MOD.QUICK_CASES))]


def _fixture(platform_dir: Path, kind: str) -> list[dict]:
    return json.loads((platform_dir / f"{kind}.json").read_text())


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BOFARM_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def test_every_platform_fixture_covers_the_quick_cases() -> None:
    from shared.evaluation import SimSettings

    platforms = sorted(p for p in IDENTITY.iterdir() if p.is_dir())
    assert len(platforms) >= 2
    default_fp = SimSettings(sim_version=2, attempts=6, n_instances=6).fingerprint()
    # the legacy fixture is the old default's, under the fingerprint it always had
    assert SimSettings.legacy(attempts=6, n_instances=6).fingerprint() != default_fp
    for p in platforms:
        legacy, default = _fixture(p, "legacy"), _fixture(p, "default")
        assert [tuple(r["case"]) for r in legacy] == [tuple(c) for c in MOD.QUICK_CASES], p.name
        assert [tuple(r["case"]) for r in default] == [tuple(c) for c in MOD.QUICK_CASES], p.name
        assert {r["settings_fingerprint"] for r in default} == {default_fp}, p.name
        # the cases exercise grasps that deliver, drop and miss, not just empty heaps
        statuses = {a["status"] for r in legacy for a in r["outcome"]["attempts"]}
        assert {"delivered", "dropped", "missed"} <= statuses, p.name
        for version in (3, 4, 5):  # recorded on the platforms the project ran on since that version
            if not (p / f"v{version}.json").exists():
                continue
            fx = _fixture(p, f"v{version}")
            assert [tuple(r["case"]) for r in fx] == [tuple(c) for c in MOD.QUICK_CASES], p.name
            fp = SimSettings(sim_version=version, attempts=6, n_instances=6).fingerprint()
            assert {r["settings_fingerprint"] for r in fx} == {fp}
            assert {r["outcome"]["evaluator"] for r in fx} == {f"pybullet/sim-v{version}"}
            assert "delivered" in {a["status"] for r in fx for a in r["outcome"]["attempts"]}
    assert all(any((p / f"v{v}.json").exists() for p in platforms) for v in (4, 5))


@pytest.mark.parametrize(("kind", "index"), CASES, ids=[f"{k}-{MOD.QUICK_CASES[i][0]}" for k, i in CASES])
def test_evaluation_is_bit_identical_to_the_recorded_one(kind: str, index: int) -> None:
    here = IDENTITY / PLATFORM
    known = sorted(p for p in IDENTITY.iterdir() if p.is_dir() and (p / f"{kind}.json").exists())
    # this platform's fixture; on a platform without one, every recorded platform's: floats
    # equal to one of them bit for bit (every height map, grasp and final pose) can only come
    # from code that computes what the reference computed
    candidates = [here] if (here / f"{kind}.json").exists() else known
    case = MOD.QUICK_CASES[index]
    got = MOD.fingerprint(tuple(case), kind)
    diffs = {}
    for p in candidates:
        ref = _fixture(p, kind)[index]
        assert tuple(ref["case"]) == tuple(case)
        assert len(got["frames"]) == len(ref["outcome"]["attempts"])
        diffs[p.name] = MOD.compare(ref, got)
    if any(d is None for d in diffs.values()):
        return
    if candidates == [here]:
        pytest.fail(f"differs from this platform's ({PLATFORM}) fixture: {diffs[PLATFORM]}")
    settings = SETTINGS_FLAG[kind]
    code, script = REFERENCE[kind]
    pytest.skip(
        f"no {kind} identity fixture for this numeric platform {PLATFORM!r}, and the evaluation matches none "
        f"of the recorded platforms' ({diffs}). If the code is unchanged, record this platform's fixture "
        f"from the reference code, not from the code under test: git worktree add /tmp/ref {code} && "
        f"git show {script}:benchmarks/sim_perf_identity.py > /tmp/identity.py && mkdir -p {here} && "
        f"cd /tmp/ref && python /tmp/identity.py --record {here / (kind + '.json')} --quick{settings}"
    )
