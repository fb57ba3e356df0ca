"""CPU cost of one simulated evaluation (15 attempts, N = 10 objects).

For each catalogue object: median / max CPU seconds per evaluation over ``--seeds`` seeds at
the default point, physics steps per CPU second, and the share of time spent in physics
steps versus rendering + pipeline. Target: median <= 0.8 s CPU.

    nice -n 10 python benchmarks/sim_perf.py --seeds 10 [--objects box_large pipe_long ...]
    nice -n 10 python benchmarks/sim_perf.py --seeds 10 --settings legacy     # the old default
    nice -n 10 python benchmarks/sim_perf.py --seeds 10 --paired              # version 2 vs today's (5), paired
    nice -n 10 python benchmarks/sim_perf.py --sim '{"resettle_max_s": 0.6}'  # explicit settings

``--settings default`` (the default) measures ``SimSettings()`` (simulator version 5), ``v2``
version 2's default ``SimSettings(sim_version=2)``, ``legacy`` version 2's old default
``SimSettings.legacy()``; ``--sim JSON`` overrides fields of any. ``--paired`` runs v2 and default, in
one process, alternating evaluation by evaluation (same object, same seed; the order flips every
seed), so both see the same load; it prints both tables and the ratio. The load average is
printed at the start and the end.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared import catalogue as C  # noqa: E402
from shared.evaluation import EvalRequest, SimSettings  # noqa: E402


def _settings(name: str, sim: dict) -> SimSettings:
    if name == "legacy":
        return SimSettings.legacy(**sim)
    if name == "v2":
        return SimSettings(**{"sim_version": 2, **sim})
    return SimSettings(**sim)


def main() -> None:  # noqa: C901
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--objects", nargs="*", default=None)
    ap.add_argument("--settings", choices=["default", "v2", "legacy"], default="default",
                    help="default: SimSettings() (simulator version 4); v2: SimSettings(sim_version=2), version 2's "
                    "default; legacy: version 2's old default SimSettings.legacy()")
    ap.add_argument("--sim", default="{}", help="JSON object of SimSettings fields that override --settings")
    ap.add_argument("--paired", action="store_true",
                    help="measure v2 and default (version 4) alternately, paired")
    ap.add_argument("--out", default=None, help="also write the markdown table(s) here")
    args = ap.parse_args()

    import worker.sim.world as W
    from worker.sim import DEFAULT_POINT, evaluate
    from worker.sim.assets import cache_dir, prepare_assets

    sim = json.loads(args.sim)
    names = ["v2", "default"] if args.paired else [args.settings]
    configs = {n: _settings(n, sim) for n in names}
    # count physics steps and their CPU time by wrapping BinWorld.step
    stats = {"steps": 0, "step_cpu": 0.0}
    orig = W.BinWorld.step

    def step(self: W.BinWorld, n: int = 1) -> None:
        t = time.process_time()
        orig(self, n)
        stats["step_cpu"] += time.process_time() - t
        stats["steps"] += n

    W.BinWorld.step = step  # type: ignore[method-assign]
    head = ["| object | CPU s median | CPU s max | score mean | steps / eval | steps / CPU s (physics only) | physics share |",
            "|---|---|---|---|---|---|---|"]
    rows = {n: list(head) for n in names}
    medians: dict[str, list[float]] = {n: [] for n in names}
    load0 = os.getloadavg()
    print(f"load average at the start {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}", flush=True)
    for name in args.objects or C.names():
        mesh = C.write_mesh(name, cache_dir() / "meshes")
        spec = C.get(name)
        for s in configs.values():  # decomposition is cached: not timed
            prepare_assets(mesh, s.max_convex_pieces, hull_vertex_budget=s.hull_vertex_budget)
        res: dict[str, dict[str, list[float]]] = {n: {"cpu": [], "score": [], "steps": [], "step_cpu": []} for n in names}
        for seed in range(args.seeds):
            for n in (names if seed % 2 == 0 else names[::-1]):
                stats.update(steps=0, step_cpu=0.0)
                req = EvalRequest(object_name=name, params=DEFAULT_POINT, seed=seed, settings=configs[n])
                out = evaluate(req, spec, mesh)
                r = res[n]
                r["cpu"].append(out.cpu_s)
                r["score"].append(out.score if out.score is not None else float("nan"))
                r["steps"].append(stats["steps"])
                r["step_cpu"].append(stats["step_cpu"])
        for n in names:
            r = res[n]
            med = float(np.median(r["cpu"]))
            medians[n].append(med)
            rate = sum(r["steps"]) / max(sum(r["step_cpu"]), 1e-9)
            share = sum(r["step_cpu"]) / sum(r["cpu"])
            row = (f"| {name} | {med:.2f} | {max(r['cpu']):.2f} | {np.nanmean(r['score']):.1f} | {np.mean(r['steps']):.0f} | "
                   f"{rate:.0f} | {100 * share:.0f} % |")
            rows[n].append(row)
            print(f"{n:8s} {row}", flush=True)
    load1 = os.getloadavg()
    text = ""
    for n in names:
        m = medians[n]
        rows[n].append(f"| **all objects** | **{np.median(m):.2f}** (median of medians) | {max(m):.2f} (worst median) | "
                       f"{sum(x <= 0.8 for x in m)} of {len(m)} objects <= 0.80 s | | | |")
        s = configs[n]
        text += (f"### {n}: {args.seeds} seeds per object, default point, fingerprint {s.fingerprint()}, settings "
                 f"{s.model_dump()}\n\n" + "\n".join(rows[n]) + "\n\n")
    if args.paired:
        a, b = medians["v2"], medians["default"]
        objs = args.objects or C.names()
        v = configs["default"].sim_version
        text += (f"### paired: CPU s median, version 2 -> version {v} (default)\n\n| object | v2 | v{v} | ratio |\n"
                 "|---|---|---|---|\n"
                 + "".join(f"| {o} | {x:.2f} | {y:.2f} | {y / x:.2f} |\n" for o, x, y in zip(objs, a, b))
                 + f"| **median of medians** | **{np.median(a):.2f}** | **{np.median(b):.2f}** | "
                 f"{np.median(b) / np.median(a):.2f} |\n\n")
    text += (f"load average (1, 5, 15 min) at the start {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, "
             f"at the end {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}\n")
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
