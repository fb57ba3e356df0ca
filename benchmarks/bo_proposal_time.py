"""Proposal time of the BO engine: GP fit + EQI optimisation (CMA-ES) at n evaluated points.

For each n in --ns (default 10, 20, 30) and each of --reps seeds: a run in the default 9-D space
with ``n_init = n`` is told n noisy scores of a test function, then the first infill ``ask()``
is timed with ``time.process_time`` (CPU time of this process: the GP fit with its random
starts and L-BFGS-B refinement, q_min, and the CMA-ES maximisation of EQI). Prints median and
p90 CPU ms per n, plus the generation count. Run: ``python benchmarks/bo_proposal_time.py``.

``--baseline DIR`` times another checkout of the project too (e.g. main's tree), in one run:
each engine lives in its own process (this script serving timings, with DIR's packages first on
``sys.path``; the baseline's process writes no bytecode into DIR), and the two are asked seed by
seed in turn, so both see the same machine state. Each proposal's raw floats are compared
between the two and the count of identical proposals is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

if __name__ == "__main__" and "--serve" in sys.argv:  # a timing server for the tree given after it
    sys.path.insert(0, str(Path(sys.argv[sys.argv.index("--serve") + 1]).resolve()))
else:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coordinator.bo import BOConfig, BORun  # noqa: E402
from shared.space import DEFAULT_SPACE  # noqa: E402


def true_p(u: np.ndarray) -> float:
    """A 9-D bump (3 relevant dims) in the unit cube -> success probability."""
    return float(0.05 + 0.9 * np.exp(-6.0 * np.sum((u[:3] - np.array([0.3, 0.7, 0.4])) ** 2)))


# the infill search and fit tolerance of BO state versions 3-4 (a 10-generation plateau, IPOP
# restarts at sigma0, scipy's L-BFGS-B ftol) and the search before version 3 (docs/bo.md), timed
# beside the default (version 5: a 7-generation plateau, restarts at 0.05 around the last mean,
# ftol 1e-4)
INFILL_V4 = {"cma_tol_fun_gens": 10, "cma_restart_sigma": None, "gp_ftol": 2.220446049250313e-09}
INFILL_V2 = {"cma_restart_only_best": False, "cma_max_resampling": 5, "cma_tol_fun": 0.01, **INFILL_V4}
SETUPS = {
    "map": {"gp_fit": "map"},
    "map_v4": {"gp_fit": "map", **INFILL_V4},
    "ml": {"gp_fit": "ml"},
    "map_v2": {"gp_fit": "map", **INFILL_V2},
    # a 20 % log-EQI plateau on the version-4 search (bo_quality.py: bo_tol02)
    "tol02": {"gp_fit": "map", "cma_tol_fun": 0.2, **INFILL_V4},
}


def time_one(n: int, seed: int, kernel: str, variant: str, setup: str = "map", in_run: bool = False) -> float:
    return time_and_propose(n, seed, kernel, variant, setup, in_run)[0]


def time_and_propose(
    n: int, seed: int, kernel: str, variant: str, setup: str = "map", in_run: bool = False
) -> tuple[float, list[str]]:
    """``(CPU ms of one infill ask at n evaluated points, its proposal's floats as float.hex)``.

    Default: the first infill ask after an initial design of n points (a cold GP fit: no
    previous hyperparameters). ``in_run``: a design of n − 1 points, one infill proposal asked
    and told, then the next ask is timed — a proposal as most of a run's are, its GP fit
    warm-started from the previous fit's hyperparameters.
    """
    extra = SETUPS[setup] if kernel == "matern32" else {}
    n_init = n - 1 if in_run else n
    cfg = BOConfig(n_init=n_init, n_infill=2 if in_run else 1, n_final=1, kernel=kernel, eqi_variant=variant, **extra)
    run = BORun(DEFAULT_SPACE, cfg, seed=seed)
    rng = np.random.default_rng(1000 + seed)

    def tell_all(props: list) -> None:
        for p in props:
            u = DEFAULT_SPACE.to_unit(np.array([p.params[k] for k in DEFAULT_SPACE.names]))
            run.tell(p.iteration, 100.0 * rng.binomial(15, true_p(u)) / 15.0)

    tell_all(run.ask(n_init))
    if in_run:
        tell_all(run.ask())
    t0 = time.process_time()
    props = run.ask()
    dt = time.process_time() - t0
    if len(props) != 1:
        raise RuntimeError("expected one infill proposal")
    return dt * 1000.0, [float(props[0].params[k]).hex() for k in DEFAULT_SPACE.names]


def serve() -> None:
    """Answer one JSON request a line on stdin (``[n, seed, kernel, variant, setup, in_run]``) with
    ``[ms, floats]`` on stdout; a warm-up proposal first, so imports and caches are not timed."""
    time_and_propose(10, 10_000, "matern32", "picheny", "map")
    print(json.dumps({"engine": str(Path(sys.modules["coordinator.bo"].__file__).resolve().parents[2])}), flush=True)
    for line in sys.stdin:
        n, seed, kernel, variant, setup, in_run = json.loads(line)
        print(json.dumps(time_and_propose(int(n), int(seed), kernel, variant, setup, bool(in_run))), flush=True)


class _Server:
    """A ``--serve`` process of this script for the checkout at ``tree``."""

    def __init__(self, tree: Path) -> None:
        env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-B", str(Path(__file__).resolve()), "--serve", str(tree)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=str(tree),
        )
        hello = json.loads(self._line())
        self.engine = hello["engine"]

    def _line(self) -> str:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the timing process for {self.engine if hasattr(self, 'engine') else '?'} died")
        return line

    def ask(self, *req: object) -> tuple[float, list[str]]:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(list(req)) + "\n")
        self.proc.stdin.flush()
        ms, floats = json.loads(self._line())
        return float(ms), list(floats)

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait(timeout=30)


def _blas_note() -> str:
    try:
        from threadpoolctl import threadpool_info

        info = [i for i in threadpool_info() if i.get("user_api") == "blas"]
        return ", ".join(f"{i.get('internal_api')} {i.get('architecture')}" for i in info) or "no BLAS found"
    except Exception as e:  # pragma: no cover - informational only
        return f"threadpoolctl: {e}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ns", type=int, nargs="+", default=[10, 20, 30])
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--kernel", default="matern32", choices=["matern32", "sklearn_ard_matern"])
    ap.add_argument("--variant", default="picheny", choices=["picheny", "mlrmbo"])
    ap.add_argument(
        "--setups", nargs="+", default=["map", "map_v4"], choices=list(SETUPS),
        help="matern32 set-ups to time, interleaved seed by seed in this one run: map (the "
        "default), map_v4 (the infill search of state versions 3-4, the default before issue 18's "
        "cheaper search), ml (the paper's fit), map_v2 (the default fit with the infill search "
        "before state version 3), tol02 (a 20 %% log-EQI plateau, screened and not adopted: "
        "docs/bo.md); default: the first two",
    )
    ap.add_argument(
        "--in-run", action="store_true",
        help="time the second infill proposal at n points (design of n - 1, one infill told): the "
        "GP fit warm-started from the previous fit, as in most of a run's proposals; default: the "
        "first infill proposal after a design of n (a cold fit)",
    )
    ap.add_argument(
        "--baseline", type=Path, default=None,
        help="another checkout of the project (e.g. /work/main) timed in the same run, seed by "
        "seed in turn with this one, each in its own process",
    )
    args = ap.parse_args()
    fits = args.setups if args.kernel == "matern32" else ["ml"]
    print(f"BO proposal CPU time, 9-D, kernel={args.kernel}, eqi={args.variant}, reps={args.reps}, "
          f"{'in-run (warm fit)' if args.in_run else 'first infill (cold fit)'}; BLAS: {_blas_note()}; "
          f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}")
    if args.baseline is None:
        print(f"{'n':>4} {'setup':>6} {'median ms':>10} {'p90 ms':>8} {'min ms':>8} {'max ms':>8}")
        for n in args.ns:
            ts: dict[str, list[float]] = {f: [] for f in fits}
            for s in range(args.reps):
                for f in fits:
                    ts[f].append(time_one(n, s, args.kernel, args.variant, f, args.in_run))
            for f in fits:
                t = np.array(ts[f])
                print(f"{n:>4} {f:>6} {np.median(t):>10.1f} {np.percentile(t, 90):>8.1f} {t.min():>8.1f} {t.max():>8.1f}")
        return
    ours = _Server(Path(__file__).resolve().parents[1])
    base = _Server(args.baseline)
    print(f"this engine: {ours.engine}; baseline: {base.engine}; asked seed by seed in turn (order alternating)")
    print(f"{'n':>4} {'setup':>6} {'engine':>8} {'median ms':>10} {'p90 ms':>8} {'min ms':>8} {'max ms':>8} {'ratio':>6} {'identical':>10}")
    try:
        for n in args.ns:
            for f in fits:
                t_o, t_b, same = [], [], 0
                for s in range(args.reps):
                    req = (n, s, args.kernel, args.variant, f, args.in_run)
                    first, second = (ours, base) if s % 2 == 0 else (base, ours)
                    r1, r2 = first.ask(*req), second.ask(*req)
                    ro, rb = (r1, r2) if first is ours else (r2, r1)
                    t_o.append(ro[0])
                    t_b.append(rb[0])
                    same += ro[1] == rb[1]
                for name, t in (("this", np.array(t_o)), ("baseline", np.array(t_b))):
                    ratio = f"{np.median(t_o) / np.median(t_b):>6.2f}" if name == "this" else f"{'':>6}"
                    ident = f"{same}/{args.reps}" if name == "this" else ""
                    print(f"{n:>4} {f:>6} {name:>8} {np.median(t):>10.1f} {np.percentile(t, 90):>8.1f} "
                          f"{t.min():>8.1f} {t.max():>8.1f} {ratio} {ident:>10}")
    finally:
        ours.close()
        base.close()


if __name__ == "__main__":
    if "--serve" in sys.argv:
        serve()
    else:
        main()
