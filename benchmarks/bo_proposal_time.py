"""Proposal time of the BO engine: GP fit + EQI optimisation (CMA-ES) at n evaluated points.

For each n in --ns (default 10, 20, 30) and each of --reps seeds: a run in the default 9-D space
with ``n_init = n`` is told n noisy scores of a test function, then the first infill ``ask()``
is timed with ``time.process_time`` (CPU time of this process: the GP fit with its random
starts and L-BFGS-B refinement, q_min, and the CMA-ES maximisation of EQI). Prints median and
p90 CPU ms per n, plus the generation count. Run: ``python benchmarks/bo_proposal_time.py``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coordinator.bo import BOConfig, BORun  # noqa: E402
from shared.space import DEFAULT_SPACE  # noqa: E402


def true_p(u: np.ndarray) -> float:
    """A 9-D bump (3 relevant dims) in the unit cube -> success probability."""
    return float(0.05 + 0.9 * np.exp(-6.0 * np.sum((u[:3] - np.array([0.3, 0.7, 0.4])) ** 2)))


# the infill search before BO state version 3 (docs/bo.md), timed beside the default
INFILL_V2 = {"cma_restart_only_best": False, "cma_max_resampling": 5, "cma_tol_fun": 0.01}
SETUPS = {"map": {"gp_fit": "map"}, "ml": {"gp_fit": "ml"}, "map_v2": {"gp_fit": "map", **INFILL_V2}}


def time_one(n: int, seed: int, kernel: str, variant: str, setup: str = "map") -> float:
    extra = SETUPS[setup] if kernel == "matern32" else {}
    cfg = BOConfig(n_init=n, n_infill=1, n_final=1, kernel=kernel, eqi_variant=variant, **extra)
    run = BORun(DEFAULT_SPACE, cfg, seed=seed)
    rng = np.random.default_rng(1000 + seed)
    for p in run.ask(n):
        u = DEFAULT_SPACE.to_unit(np.array([p.params[k] for k in DEFAULT_SPACE.names]))
        run.tell(p.iteration, 100.0 * rng.binomial(15, true_p(u)) / 15.0)
    t0 = time.process_time()
    props = run.ask()
    dt = time.process_time() - t0
    if len(props) != 1:
        raise RuntimeError("expected one infill proposal")
    return dt * 1000.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ns", type=int, nargs="+", default=[10, 20, 30])
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--kernel", default="matern32", choices=["matern32", "sklearn_ard_matern"])
    ap.add_argument("--variant", default="picheny", choices=["picheny", "mlrmbo"])
    ap.add_argument(
        "--setups", nargs="+", default=list(SETUPS), choices=list(SETUPS),
        help="matern32 set-ups to time, interleaved seed by seed in this one run: map (the "
        "default), ml (the paper's fit), map_v2 (the default fit with the infill search before "
        "state version 3); default: all three",
    )
    args = ap.parse_args()
    fits = args.setups if args.kernel == "matern32" else ["ml"]
    print(f"BO proposal CPU time, 9-D, kernel={args.kernel}, eqi={args.variant}, reps={args.reps}")
    print(f"{'n':>4} {'setup':>6} {'median ms':>10} {'p90 ms':>8} {'min ms':>8} {'max ms':>8}")
    for n in args.ns:
        ts: dict[str, list[float]] = {f: [] for f in fits}
        for s in range(args.reps):
            for f in fits:
                ts[f].append(time_one(n, s, args.kernel, args.variant, f))
        for f in fits:
            t = np.array(ts[f])
            print(f"{n:>4} {f:>6} {np.median(t):>10.1f} {np.percentile(t, 90):>8.1f} {t.min():>8.1f} {t.max():>8.1f}")


if __name__ == "__main__":
    main()
