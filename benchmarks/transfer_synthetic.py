"""Transfer BO (coordinator.meta.transfer) against plain BO and the paper's bounds, on synthetic
sibling problems whose shared structure is known (coordinator.meta.siblings).

Per seed: one target landscape (9-D, the default space, 3 relevant parameters, a main peak of
0.95 and a secondary one of 0.45) and its sources, each optimised first by **2 plain BO runs**
(the engine's defaults, 10 + 20 + 5, as the paper campaign's `known_runs: 2`):

- ``matched``: the target's optimum moved a little, other height and width (transfers);
- ``decoy``: the peak heights swapped: the source's optimum is the target's *secondary* peak;
- ``unrelated``: one peak elsewhere, over other parameters;
- ``mixed``: the matched and the unrelated sources together (which one does transfer trust?).

Conditions, each a run of 10 + 20 + 5 evaluations on the target (scores: 100·Binomial(15, p)/15):
``none`` (plain BO, default bounds); ``bounds`` (the paper: BO inside the DvdM + Wilcoxon box of
the source's pooled search iterations; for ``mixed`` the matched source's box); ``seed`` (Petit
2018: the source's 3 best observed points seeded into the initial design); ``transfer``
(TransferRun's default: the ranking-weighted ensemble alone, no seeds, no box);
``transfer_seed`` (the ensemble + 3 seed points); ``transfer_eager`` (``TransferConfig.eager()``:
the ensemble + 3 seed points + 3 initial points inside the sources' boxes + the trust-gated box).

Reported per family and condition, over the seeds: the mean ± se of the **true** score 100·p of
the point each run returns, the paired difference with ``none`` (mean ± se, wins/losses), the
initial-design mean (observed scores of the 10 initial points), the search evaluations each
needs until a point whose true score reaches ``none``'s final true score of that seed (31 if
never), and how many runs end on the main peak (true score ≥ 60; the secondary peak is 45).
For ``mixed``: the matched source's mean weight over the infill proposals.

Run: ``nice -n 10 python benchmarks/transfer_synthetic.py --seeds 30 --jobs 2 --jsonl out.jsonl``
(``--quick``: 4 seeds; ``--jsonl`` resumes: seeds already in the file are not run again;
``--from-jsonl FILE...`` prints the tables of stored files). All random choices derive from the seed: a rerun prints the same figures.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coordinator.bo import BOConfig, BORun  # noqa: E402
from coordinator.meta.bounds import reduce_bounds  # noqa: E402
from coordinator.meta.siblings import Landscape, sibling_family  # noqa: E402
from coordinator.meta.transfer import SourceRun, TransferConfig, TransferRun  # noqa: E402
from shared.space import DEFAULT_SPACE as SPACE  # noqa: E402

FAMILIES = ("matched", "decoy", "unrelated", "mixed")
CONDITIONS = ("none", "bounds", "seed", "transfer", "transfer_seed", "transfer_eager")
TRANSFER = {
    "transfer": TransferConfig(),  # the default: the RGPE ensemble alone
    "transfer_seed": TransferConfig(n_seed=3),
    "transfer_eager": TransferConfig.eager(),  # seeds + box points + trust-gated box
}
# names in files written before the default changed (same settings, same runs)
_OLD_NAMES = {"rgpe": "transfer", "rgpe_seed": "transfer_seed", "transfer": "transfer_eager"}


def _load(line: str) -> dict[str, Any]:
    r = json.loads(line)
    if any("rgpe" in r[f] for f in FAMILIES):
        for f in FAMILIES:
            r[f] = {_OLD_NAMES.get(k, k): v for k, v in r[f].items()}
    return r
CFG = BOConfig()


def drive(run: BORun, land: Landscape, rng: np.random.Generator) -> dict[str, Any]:
    """Run to the end; returns the true score of the result, the observed initial mean and the
    true score of every search evaluation in order."""
    true_trace: list[float] = []
    init: list[float] = []
    while not run.done:
        for q in run.ask():
            u = SPACE.to_unit(np.array([q.params[n] for n in SPACE.names]))
            s = land.score(u, rng)
            if q.iteration < CFG.n_search:
                true_trace.append(100.0 * land.p(u))
                if q.iteration < CFG.n_init:
                    init.append(s)
            run.tell(q.iteration, s)
    u = SPACE.to_unit(np.array([run.result.best_params[n] for n in SPACE.names]))
    return {"final": 100.0 * land.p(u), "init_mean": float(np.mean(init)), "trace": true_trace}


def source_runs(fam: Any, kind: str, seed: int) -> list[SourceRun]:
    out = []
    for k in range(2):
        r = BORun(SPACE, CFG, seed=10_000 + 100 * seed + 10 * FAMILIES.index(kind) + k)
        drive(r, fam.source(kind), np.random.default_rng([seed, 7, FAMILIES.index(kind), k]))
        out.append(SourceRun.from_run(kind, r))
    return out


def bounds_space(runs: list[SourceRun], seed: int) -> Any:
    X = np.concatenate([np.asarray([[p[n] for n in SPACE.names] for p in r.points]) for r in runs])
    y = np.concatenate([np.asarray(r.scores, dtype=float) for r in runs])
    return reduce_bounds(SPACE.to_unit(X), y, SPACE, rng=seed).space


def one_seed(seed: int) -> dict[str, Any]:
    fam = sibling_family(seed)
    t0 = time.perf_counter()
    src = {k: source_runs(fam, k, seed) for k in ("matched", "decoy", "unrelated")}
    src["mixed"] = src["matched"] + src["unrelated"]
    noise = lambda: np.random.default_rng([seed, 99])  # noqa: E731  same noise stream for every condition
    out: dict[str, Any] = {"seed": seed, "none": drive(BORun(SPACE, CFG, seed=seed), fam.target, noise())}
    for fname in FAMILIES:
        runs = src[fname]
        res: dict[str, Any] = {}
        if fname == "mixed":  # bounds and seed use the matched source alone: the matched family's runs
            res["bounds"], res["seed"] = out["matched"]["bounds"], out["matched"]["seed"]
        else:
            res["bounds"] = drive(BORun(bounds_space(runs, seed), CFG, seed=seed), fam.target, noise())
            best = sorted(((s, p) for r in runs for p, s in zip(r.points, r.scores)), key=lambda t: -t[0])[:3]
            res["seed"] = drive(BORun(SPACE, CFG, seed=seed, seed_points=[p for _, p in best]), fam.target, noise())
        for cond, tc in TRANSFER.items():
            run = TransferRun(SPACE, runs, CFG, tc, seed=seed)
            res[cond] = drive(run, fam.target, noise())
            inf = [t["weights"] for t in run.trust if t["phase"] == "infill"]
            res[cond]["weights"] = {k: float(np.mean([w[k] for w in inf])) for k in inf[0]}
            res[cond]["box_share"] = float(np.mean([t["box"] is not None for t in run.trust if t["phase"] == "infill"]))
        out[fname] = res
    out["seconds"] = time.perf_counter() - t0
    return out


def evals_to_reach(trace: list[float], level: float) -> int:
    best = -math.inf
    for i, v in enumerate(trace):
        best = max(best, v)
        if best >= level:
            return i + 1
    return len(trace) + 1


def ms(x: np.ndarray) -> str:
    x = np.asarray(x, dtype=float)
    return f"{x.mean():6.1f} ± {x.std(ddof=1) / math.sqrt(len(x)):4.1f}"


def report(results: list[dict[str, Any]]) -> None:
    n = len(results)
    none = np.array([r["none"]["final"] for r in results])
    none_init = np.array([r["none"]["init_mean"] for r in results])
    none_evals = np.array([evals_to_reach(r["none"]["trace"], r["none"]["final"]) for r in results])
    print(f"{n} seeds; true score 100·p of the returned point (mean ± se); Δ = paired difference with none")
    print(f"none: final {ms(none)}  init-design mean {ms(none_init)}  evals to reach its own final "
          f"{ms(none_evals)}  final ≥ 60 (the main peak) {int((none >= 60).sum())}/{n}")
    for fname in FAMILIES:
        print(f"\n## {fname}")
        print(f"{'condition':15s} {'final':>14s} {'Δ vs none':>14s} {'wins/losses':>11s} {'worst Δ':>8s} "
              f"{'init mean':>14s} {'evals to none':>14s} {'≥ 60':>6s}")
        for cond in CONDITIONS[1:]:
            f = np.array([r[fname][cond]["final"] for r in results])
            init = np.array([r[fname][cond]["init_mean"] for r in results])
            ev = np.array([evals_to_reach(r[fname][cond]["trace"], r["none"]["final"]) for r in results])
            d = f - none
            print(f"{cond:15s} {ms(f):>14s} {ms(d):>14s} {int((d > 0.5).sum()):>5d}/{int((d < -0.5).sum()):<5d} "
                  f"{d.min():8.1f} {ms(init):>14s} {ms(ev):>14s} {int((f >= 60).sum()):>3d}/{n}")
        if fname == "mixed":
            for cond in TRANSFER:
                wm = np.array([r[fname][cond]["weights"]["matched"] for r in results])
                wu = np.array([r[fname][cond]["weights"]["unrelated"] for r in results])
                print(f"  {cond}: mean infill weight matched {ms(wm)}, unrelated {ms(wu)}; matched > "
                      f"unrelated in {int((wm > wu).sum())}/{n} seeds, both 0 in {int(((wm == 0) & (wu == 0)).sum())}")
    secs = sum(r["seconds"] for r in results)
    print(f"\nCPU time: {secs:.0f} s over {n} seeds")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="4 seeds")
    ap.add_argument("--jsonl", type=Path, help="append each seed's figures here as it finishes; seeds "
                    "already in the file are not run again (resume)")
    ap.add_argument("--from-jsonl", type=Path, nargs="*", help="only print the tables of these files")
    a = ap.parse_args()
    if a.from_jsonl:
        results = [_load(line) for p in a.from_jsonl for line in p.read_text().splitlines() if line.strip()]
    else:
        seeds = list(range(a.seed_start, a.seed_start + (4 if a.quick else a.seeds)))
        results = []
        if a.jsonl and a.jsonl.exists():
            results = [_load(line) for line in a.jsonl.read_text().splitlines() if line.strip()]
            results = [r for r in results if r["seed"] in seeds]
        todo = [s for s in seeds if s not in {r["seed"] for r in results}]

        def keep(r: dict[str, Any]) -> None:
            results.append(r)
            if a.jsonl:
                with a.jsonl.open("a") as f:
                    f.write(json.dumps(r) + "\n")

        if a.jobs > 1:
            with ProcessPoolExecutor(a.jobs) as ex:
                for r in ex.map(one_seed, todo):
                    keep(r)
        else:
            for s in todo:
                keep(one_seed(s))
    report(sorted(results, key=lambda r: r["seed"]))


if __name__ == "__main__":
    main()
