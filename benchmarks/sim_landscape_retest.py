"""Noise ceiling of the landscape benchmark: the same object, the same 100 parameter sets, other
evaluation seeds (3000 + i instead of 1000 + i). The Spearman ρ between the two runs is the
most any pair can reach at these settings.

    nice -n 10 python benchmarks/sim_landscape_retest.py box_large pipe_long ring_large
"""

from __future__ import annotations

import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import sim_landscape as L  # noqa: E402


def main() -> None:
    from scipy.stats import spearmanr

    objs = sys.argv[1:] or ["box_large", "pipe_long", "ring_large"]
    sets = L.param_sets(100, 2026)
    jobs = [(n, f"t{i}", p, 3000 + i, {"attempts": 6, "n_instances": 6}) for i, p in enumerate(sets) for n in objs]
    out = HERE / "results" / "sim_landscape_retest.jsonl"
    with ProcessPoolExecutor(2) as pool, open(out, "w") as f:
        for r in pool.map(L._job, jobs, chunksize=2):
            f.write(json.dumps(r) + "\n")
    first = {}
    for line in (HERE / "results" / "sim_landscape.jsonl").read_text().splitlines():
        r = json.loads(line)
        first[(r["object"], r["tag"])] = r["score"]
    again = {}
    for line in out.read_text().splitlines():
        r = json.loads(line)
        again[(r["object"], r["tag"])] = r["score"]
    for n in objs:
        a = np.array([first[(n, f"r{i}")] for i in range(100)])
        b = np.array([again[(n, f"t{i}")] for i in range(100)])
        print(f"{n}: retest Spearman rho {spearmanr(a, b).statistic:.2f}")


if __name__ == "__main__":
    main()
