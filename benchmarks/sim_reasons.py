"""Why attempts fail: the attempt outcomes and reasons per object over the landscape's random sets.

The diagnosis behind each simulator version (docs/simulator.md): for every object, ``--k`` of
``sim_landscape.py``'s random parameter sets (seed 2026, evaluation seed 1000 + i) at full
settings, the mean score and the most common attempt outcomes with their reasons (numbers
masked, so that like reasons count together).

    nice -n 5 python benchmarks/sim_reasons.py hammer_large dowel --k 6 [--sim-version 4] [--procs 2]
"""

from __future__ import annotations

import argparse
import re
import sys
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import sim_landscape as L  # noqa: E402  (the benchmark next door: sets, objects and meshes)
from shared.evaluation import EvalRequest, SimSettings  # noqa: E402


def _job(args: tuple[str, int, dict[str, float], dict]) -> tuple[str, int, float | None, float, list[tuple[str, str]]]:
    from worker.sim import evaluate

    name, i, params, settings = args
    spec, mesh = L.object_and_mesh(name)
    out = evaluate(EvalRequest(object_name=name, params=params, seed=1000 + i, settings=SimSettings(**settings)),
                   spec, mesh)
    return name, i, out.score, out.cpu_s, [(a.status.value, re.sub(r"[-\d.]+", "#", a.reason)) for a in out.attempts]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("objects", nargs="+", help="catalogue objects or held-out everyday parts")
    ap.add_argument("--k", type=int, default=6, help="random sets per object (the landscape's first k)")
    ap.add_argument("--sim-version", type=int, default=None, help="simulator version (default: today's)")
    ap.add_argument("--procs", type=int, default=2)
    ap.add_argument("--top", type=int, default=7, help="reasons shown per object")
    args = ap.parse_args()
    settings = {} if args.sim_version is None else {"sim_version": args.sim_version}
    sets = L.param_sets(args.k, 2026)
    jobs = [(o, i, sets[i], settings) for o in args.objects for i in range(args.k)]
    scores: dict[str, list[float]] = {o: [] for o in args.objects}
    cpu: dict[str, list[float]] = {o: [] for o in args.objects}
    tally: dict[str, Counter] = {o: Counter() for o in args.objects}
    with ProcessPoolExecutor(args.procs) as pool:
        for name, _, score, cpu_s, attempts in pool.map(_job, jobs):
            scores[name].append(float("nan") if score is None else score)
            cpu[name].append(cpu_s)
            tally[name].update(attempts)
    for o in args.objects:
        s, n = scores[o], sum(tally[o].values())
        print(f"{o}: mean {sum(s) / len(s):.1f} % over {len(s)} sets, {sum(cpu[o]) / len(cpu[o]):.2f} s CPU each; "
              f"{n} attempts:")
        for (status, reason), c in tally[o].most_common(args.top):
            print(f"  {c:4d}  {status:12s} {reason}")


if __name__ == "__main__":
    main()
