"""Paired CPU comparison of two simulator trees (e.g. ``main`` vs this branch) under the same load.

On a shared machine the absolute CPU seconds of ``sim_perf.py`` move with the load (the same code
measured 1.4-2.2 s for one object within an hour). This script runs two persistent worker
processes, one importing the simulator from ``--base`` (a checkout, e.g. made with
``git worktree add /tmp/base main`` or ``git archive main | tar -x -C /tmp/base``) and one from
this tree, and alternates them evaluation by evaluation (same object, same seed, default point,
15 attempts, N = 10), so both see the same load. It prints per object the median CPU seconds of
each, their ratio and the mean scores.

    nice -n 10 python benchmarks/sim_perf_paired.py --base /tmp/base --seeds 6 [--objects elbow_large ...]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parents[1]

WORKER = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
from shared import catalogue as C
from shared.evaluation import EvalRequest, SimSettings
from worker.sim import DEFAULT_POINT, evaluate
from worker.sim.assets import cache_dir, prepare_assets
s = SimSettings()
for line in sys.stdin:
    name, seed = line.split()
    mesh = C.write_mesh(name, cache_dir() / "meshes")
    kw = {'hull_vertex_budget': s.hull_vertex_budget} if hasattr(s, 'hull_vertex_budget') else {}  # older trees
    prepare_assets(mesh, s.max_convex_pieces, **kw)  # cached after the first call: not timed
    out = evaluate(EvalRequest(object_name=name, params=DEFAULT_POINT, seed=int(seed), settings=s), C.get(name), mesh)
    print(json.dumps({"cpu_s": out.cpu_s, "score": out.score}), flush=True)
"""


class Worker:
    def __init__(self, tree: Path) -> None:
        self.p = subprocess.Popen([sys.executable, "-c", WORKER, str(tree)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=str(tree))

    def run(self, name: str, seed: int) -> dict:
        assert self.p.stdin is not None and self.p.stdout is not None
        self.p.stdin.write(f"{name} {seed}\n")
        self.p.stdin.flush()
        line = self.p.stdout.readline()
        if not line:
            raise RuntimeError("a worker died (see its tree's imports)")
        return json.loads(line)

    def close(self) -> None:
        if self.p.stdin is not None:
            self.p.stdin.close()
        self.p.wait(timeout=60)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=True, help="the other simulator tree (repository root)")
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--objects", nargs="*", default=None)
    args = ap.parse_args()
    sys.path.insert(0, str(HERE))
    from shared import catalogue as C

    base, new = Worker(Path(args.base).resolve()), Worker(HERE)
    import os

    load0 = os.getloadavg()
    rows = ["| object | base CPU s median | this tree CPU s median | ratio | base score mean | this score mean "
            "| same score (seeds) |", "|---|---|---|---|---|---|---|"]
    mb, mn = [], []
    try:
        for name in args.objects or C.names():
            base.run(name, 0), new.run(name, 0)  # warm-up: decomposition, imports (not counted)
            a, b = [], []
            for seed in range(args.seeds):
                first, second = (base, new) if seed % 2 == 0 else (new, base)  # alternate the order
                r1, r2 = first.run(name, seed), second.run(name, seed)
                (a if first is base else b).append(r1)
                (b if first is base else a).append(r2)
            ca, cb = float(np.median([r["cpu_s"] for r in a])), float(np.median([r["cpu_s"] for r in b]))
            mb.append(ca)
            mn.append(cb)
            sa = np.mean([r["score"] for r in a if r["score"] is not None])
            sb = np.mean([r["score"] for r in b if r["score"] is not None])
            same = sum(ra["score"] == rb["score"] for ra, rb in zip(a, b))  # a[i], b[i]: seed i
            row = f"| {name} | {ca:.2f} | {cb:.2f} | {cb / ca:.2f} | {sa:.1f} | {sb:.1f} | {same} of {len(a)} |"
            rows.append(row)
            print(row, flush=True)
    finally:
        base.close()
        new.close()
    rows.append(f"| **median of medians** | **{np.median(mb):.2f}** | **{np.median(mn):.2f}** | "
                f"{np.median(mn) / np.median(mb):.2f} | | | |")
    load1 = os.getloadavg()
    print("\n".join(rows))
    print(f"load average (1, 5, 15 min) at the start {load0[0]:.1f} {load0[1]:.1f} {load0[2]:.1f}, "
          f"at the end {load1[0]:.1f} {load1[1]:.1f} {load1[2]:.1f}")


if __name__ == "__main__":
    main()
