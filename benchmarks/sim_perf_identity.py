"""Bit-identity check for simulator speed-ups: record or compare a fingerprint of evaluations.

A speed-up of the simulator must not change any score (docs/simulator.md, "Simulator version").
This script runs a fixed list of evaluations and records, per evaluation, the full
``EvalOutcome`` (timings removed), a SHA-256 of every height map the pipeline was given (noise
included: it covers the rasteriser, the RNG draws and their order), the chosen candidate of
every attempt as exact hex floats, and the final pose of every heap object as hex floats (it
covers the physics). Record on the reference tree, then compare on the changed tree:

    cd /work/main && python /path/to/benchmarks/sim_perf_identity.py --record /tmp/ref.json [--quick]
    python benchmarks/sim_perf_identity.py --compare /tmp/ref.json [--quick] [--settings legacy|default|v3|v4|v5]

The evaluations use ``SimSettings.legacy()`` (version 2's old default, which every recorded
reference was made with) unless ``--settings default`` asks for version 2's later default
``SimSettings(sim_version=2)``, ``--settings v3`` / ``v4`` for versions 3's and 4's
``SimSettings(sim_version=3)`` / ``SimSettings(sim_version=4)``, or ``--settings v5`` for today's
``SimSettings()`` (version 5).

The script imports the simulator of the current working directory (``sys.path[0] = cwd``), so
the same file records on one tree and compares on another. ``--compare`` exits 1 on the first
difference and says where. ``--quick`` runs the 4 cases of the regression test
``tests/worker/sim/test_sim_identity.py`` (which compares with a committed fixture).

Bit identity holds on one *numeric platform* (:func:`numeric_platform`, printed by every run):
numpy and OpenBLAS choose their kernels by the CPU they run on, so the same code gives other
last bits, then other grasps and scores, on an AVX-512 Intel host than on an AVX2 AMD one.
References are recorded, and compared, per platform; the regression test keeps one fixture
directory per platform (``tests/worker/sim/data/identity/PLATFORM/``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, os.getcwd())

from shared import catalogue as C  # noqa: E402
from shared.evaluation import EvalRequest, SimSettings  # noqa: E402
from shared.space import DEFAULT_SPACE  # noqa: E402

#: (object, point index (0 = default point, k > 0 = k-th random point), seed, attempts, n_instances)
QUICK_CASES = [
    ("box_small", 0, 1, 6, 6),
    ("hammer_large", 1, 2, 6, 6),
    ("ball", 2, 0, 6, 6),
    ("bottle_flat", 3, 4, 6, 6),
]


def full_cases() -> list[tuple[str, int, int, int, int]]:
    """Every catalogue object at the default point (seed 0, full settings) plus random points."""
    cases = [(name, 0, 0, 15, 10) for name in C.names()]
    for k, name in enumerate(["elbow_large", "pipe_long", "hammer_small", "bottle_round", "ring_large", "cross"]):
        cases.append((name, 1 + k % 4, 3 + k, 15, 10))
        cases.append((name, 1 + (k + 2) % 4, 7 + k, 15, 10))
    return cases + QUICK_CASES


def point(index: int) -> dict[str, float]:
    """The default point (0) or the ``index``-th of 4 fixed random points of the default box."""
    from worker.sim import DEFAULT_POINT

    if index == 0:
        return dict(DEFAULT_POINT)
    rng = np.random.default_rng(12345)
    us = rng.uniform(size=(4, DEFAULT_SPACE.dim))
    return DEFAULT_SPACE.array_to_point(DEFAULT_SPACE.from_unit(us[index - 1]))


def numeric_platform() -> str:
    """The float code paths this process's numpy and BLAS take, e.g. ``x86_64-avx2-openblas_Haswell``:
    the machine, numpy's widest SIMD level in use (``avx512`` when its AVX-512 (SKX) kernels
    run, ``avx512_icl`` when the Ice Lake-level ones do, else ``avx2`` / ``baseline``) and the BLAS library with the kernel set it picked for
    this CPU (threadpoolctl; ``blas_unknown`` without it)."""
    import platform

    from numpy._core._multiarray_umath import __cpu_features__ as cpu

    simd = "avx512" if cpu.get("AVX512_SKX") else "avx2" if cpu.get("AVX2") else "baseline"
    if cpu.get("AVX512_ICL"):  # Ice Lake-level AVX-512 (e.g. AMD Zen 4): other kernels, other last bits
        simd = "avx512_icl"
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        blas = "blas_unknown"
    else:
        blas = next((f"{i['internal_api']}_{i.get('architecture')}" for i in threadpool_info()
                     if i.get("user_api") == "blas"), "blas_none")
    return f"{platform.machine()}-{simd}-{blas}"


def _hex(xs) -> list[str]:
    return [float(x).hex() for x in xs]


def _v2_default(**overrides: object) -> SimSettings:
    return SimSettings(**{"sim_version": 2, **overrides})


def _v3_default(**overrides: object) -> SimSettings:
    return SimSettings(**{"sim_version": 3, **overrides})


def _v4_default(**overrides: object) -> SimSettings:
    return SimSettings(**{"sim_version": 4, **overrides})


#: the settings an identity run uses: ``legacy`` (simulator version 2's old default, which the
#: first references were made with; ``SimSettings.legacy()``), ``default`` (version 2's default
#: since its cheaper physics: ``SimSettings(sim_version=2)``), ``v3`` / ``v4`` (versions 3's and
#: 4's defaults, ``SimSettings(sim_version=3)``, ``SimSettings(sim_version=4)``; ``v4`` recorded
#: when it was the default, ``SimSettings()``) or ``v5`` (today's ``SimSettings()``, version 5)
SETTINGS = {"legacy": SimSettings.legacy, "default": _v2_default, "v3": _v3_default, "v4": _v4_default,
            "v5": SimSettings}


def fingerprint(case: tuple[str, int, int, int, int], settings_name: str = "legacy") -> dict:
    """Run one evaluation with hooks that only observe, and return its fingerprint.

    ``settings_name``: a key of :data:`SETTINGS`; the case's attempts and heap size replace its."""
    import importlib

    E = importlib.import_module("worker.sim.evaluate")  # the package re-exports a function of that name
    W = importlib.import_module("worker.sim.world")
    from worker.sim.assets import cache_dir, prepare_assets

    name, pidx, seed, attempts, n = case
    settings = SETTINGS[settings_name](attempts=attempts, n_instances=n)
    mesh = C.write_mesh(name, cache_dir() / "meshes")
    prepare_assets(mesh, settings.max_convex_pieces)
    frames: list[str] = []
    picks: list[list[str]] = []
    poses: list[list[str]] = []
    orig_render, orig_close = W.BinWorld.render_height_mm, W.BinWorld.close
    # the pipeline of the settings' version (older trees called ``E.detect`` by name)
    pipelines = getattr(E, "PIPELINES", None)
    orig_detect = pipelines[settings.sim_version] if pipelines else E.detect

    def render(self, *a, **k):
        out = orig_render(self, *a, **k)
        h = out[0] if isinstance(out, tuple) else out
        frames.append(hashlib.sha256(np.ascontiguousarray(h, dtype=np.float64).tobytes()).hexdigest()[:16])
        return out

    def close(self):
        if not poses:
            for b in self.bodies:
                p, q = self.client.getBasePositionAndOrientation(b)
                poses.append(_hex((*p, *q)))
        return orig_close(self)

    def detect(*a, **k):
        det = orig_detect(*a, **k)
        c = det.best
        picks.append([] if c is None else _hex((c.x_mm, c.y_mm, c.yaw_rad, c.top_mm, c.grasp_mm, c.rank)))
        return det

    def patch(fn) -> None:
        if pipelines:
            pipelines[settings.sim_version] = fn
        else:
            E.detect = fn

    W.BinWorld.render_height_mm, W.BinWorld.close = render, close
    patch(detect)
    try:
        out = E.evaluate(EvalRequest(object_name=name, params=point(pidx), seed=seed, settings=settings),
                         C.get(name), mesh)
    finally:
        W.BinWorld.render_height_mm, W.BinWorld.close = orig_render, orig_close
        patch(orig_detect)
    d = out.model_dump(mode="json", exclude={"cpu_s", "wall_s"})
    for a in d["attempts"]:
        a.pop("wall_s")
    return {"case": list(case), "outcome": d, "frames": frames, "picks": picks, "final_poses": poses,
            "cpu_s": out.cpu_s, "settings_fingerprint": settings.fingerprint()}


def compare(ref: dict, got: dict) -> str | None:
    """The first difference between two fingerprints (None when identical). A reference with no
    picks at all was recorded before the script watched its version's pipeline (version 3's
    first fixtures): its picks are not compared."""
    for key in ("outcome", "frames", "picks", "final_poses"):
        if key == "picks" and not ref[key]:
            continue
        if ref[key] != got[key]:
            if key == "frames":
                i = next((i for i, (a, b) in enumerate(zip(ref[key], got[key])) if a != b), min(len(ref[key]), len(got[key])))
                return f"{key} differ from frame {i} on ({len(ref[key])} vs {len(got[key])} frames)"
            return f"{key} differ: {json.dumps(ref[key])[:300]} vs {json.dumps(got[key])[:300]}"
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--record", type=Path)
    g.add_argument("--compare", type=Path)
    ap.add_argument("--quick", action="store_true", help="only the regression test's 4 small cases")
    ap.add_argument("--settings", choices=sorted(SETTINGS), default="legacy",
                    help="legacy: the old default the recorded references use (default); default: SimSettings()")
    args = ap.parse_args()
    cases = QUICK_CASES if args.quick else full_cases()
    print(f"numeric platform: {numeric_platform()}")
    if args.record:
        res = []
        for case in cases:
            res.append(fingerprint(case, args.settings))
            print(case, res[-1]["outcome"]["score"], f"{res[-1]['cpu_s']:.2f} s", flush=True)
        args.record.write_text(json.dumps(res, indent=1) + "\n")
        print(f"recorded {len(res)} evaluations in {args.record}")
        return
    ref = {tuple(r["case"]): r for r in json.loads(args.compare.read_text())}
    bad = 0
    cpu_ref, cpu_new = 0.0, 0.0
    for case in cases:
        if tuple(case) not in ref:
            print(f"{case}: not in the reference file")
            bad += 1
            continue
        got = fingerprint(case, args.settings)
        diff = compare(ref[tuple(case)], got)
        cpu_ref += ref[tuple(case)].get("cpu_s", 0.0)
        cpu_new += got["cpu_s"]
        print(f"{case}: {'IDENTICAL' if diff is None else 'DIFFERENT: ' + diff} "
              f"(score {got['outcome']['score']}, {len(got['frames'])} frames, cpu {got['cpu_s']:.2f} s)", flush=True)
        bad += diff is not None
    print(f"{len(cases) - bad} of {len(cases)} evaluations identical (CPU s total: reference run {cpu_ref:.1f}, "
          f"this run {cpu_new:.1f}; not paired)")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
