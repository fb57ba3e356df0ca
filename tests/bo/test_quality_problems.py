"""The problem families of benchmarks/bo_quality.py: what their docstring promises of them."""

from __future__ import annotations

import numpy as np

from tests.benchmark_scripts import load_benchmark


def test_corner_basin_is_the_corner_optimum_with_a_basin_as_large_as_the_bumps() -> None:
    q = load_benchmark("bo_quality")
    seeds = range(8)
    share = {f: np.median([q.basin_share(f, s, n=3000) for s in seeds]) for f in ("bump", "corner", "corner_basin")}
    assert share["corner"] < 0.05  # the needle
    assert abs(share["corner_basin"] - share["bump"]) < 0.05, share
    for s in seeds:
        # the same draws with smaller curvatures: corner_basin is at least the needle everywhere
        needle, basin = q.make_problem("corner", s), q.make_problem("corner_basin", s)
        u = np.random.default_rng(s).random((500, q.D))
        pn, pb = np.array([needle(x) for x in u]), np.array([basin(x) for x in u])
        assert np.all(pb >= pn - 1e-12) and pb.mean() > pn.mean() + 0.05
