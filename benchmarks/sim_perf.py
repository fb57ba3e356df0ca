"""CPU cost of one simulated evaluation (15 attempts, N = 10 objects, default settings).

For each catalogue object: median / max CPU seconds per evaluation over ``--seeds`` seeds at
the default point, physics steps per CPU second, and the share of time spent in physics
steps versus rendering + pipeline. Target: median <= 0.8 s CPU.

    nice -n 10 python benchmarks/sim_perf.py --seeds 10 [--objects box_large pipe_long ...]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared import catalogue as C  # noqa: E402
from shared.evaluation import EvalRequest, SimSettings  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--objects", nargs="*", default=None)
    ap.add_argument("--out", default=None, help="also write the markdown table here")
    args = ap.parse_args()

    import worker.sim.world as W
    from worker.sim import DEFAULT_POINT, evaluate
    from worker.sim.assets import cache_dir, prepare_assets

    settings = SimSettings()
    # count physics steps and their CPU time by wrapping BinWorld.step
    stats = {"steps": 0, "step_cpu": 0.0}
    orig = W.BinWorld.step

    def step(self: W.BinWorld, n: int = 1) -> None:
        t = time.process_time()
        orig(self, n)
        stats["step_cpu"] += time.process_time() - t
        stats["steps"] += n

    W.BinWorld.step = step  # type: ignore[method-assign]
    rows = ["| object | CPU s median | CPU s max | score mean | steps / eval | steps / CPU s (physics only) | physics share |",
            "|---|---|---|---|---|---|---|"]
    medians = []
    for name in args.objects or C.names():
        mesh = C.write_mesh(name, cache_dir() / "meshes")
        prepare_assets(mesh, settings.max_convex_pieces)  # decomposition is cached: not timed
        spec = C.get(name)
        cpu, scores, steps, step_cpu = [], [], [], []
        for seed in range(args.seeds):
            stats.update(steps=0, step_cpu=0.0)
            out = evaluate(EvalRequest(object_name=name, params=DEFAULT_POINT, seed=seed, settings=settings), spec, mesh)
            cpu.append(out.cpu_s)
            scores.append(out.score if out.score is not None else float("nan"))
            steps.append(stats["steps"])
            step_cpu.append(stats["step_cpu"])
        med = float(np.median(cpu))
        medians.append(med)
        rate = sum(steps) / max(sum(step_cpu), 1e-9)
        share = sum(step_cpu) / sum(cpu)
        row = (f"| {name} | {med:.2f} | {max(cpu):.2f} | {np.nanmean(scores):.1f} | {np.mean(steps):.0f} | "
               f"{rate:.0f} | {100 * share:.0f} % |")
        rows.append(row)
        print(row, flush=True)
    rows.append(f"| **all objects** | **{np.median(medians):.2f}** (median of medians) | {max(medians):.2f} (worst median) | | | | |")
    text = (f"{args.seeds} seeds per object, default point, settings {settings.model_dump()}\n\n" + "\n".join(rows) + "\n")
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
