"""Markdown table of ``bo_quality.py --json`` results (and of its baseline cache).

``python benchmarks/bo_quality_table.py RESULTS.json [...] [--cache CACHE.json --seeds A-B]``:
one row per method, mean ± standard error / median / worst of the true score per family and
over all families. Methods found in several files are taken from the first; cached baselines
(random, tpe, optuna_gp) fill in methods that no file holds, for the seeds ``A..B``.
``--pool``: a method found in several files (disjoint seed ranges) is concatenated over them
instead (pooled seeds). ``--paired A B`` (repeatable) adds the paired difference A − B (same problem and noise stream
per run): mean ± standard error and how many runs A did better, per family and over all.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

FAMILIES = ["bump", "multimodal", "corner", "corner_basin"]


def cell(v: np.ndarray) -> str:
    se = v.std(ddof=1) / np.sqrt(v.size)
    return f"{v.mean():.1f} ± {se:.1f} / {np.median(v):.1f} / {v.min():.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, nargs="*")
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--seeds", default=None, help="A-B: the seeds to take from the cache")
    ap.add_argument("--pool", action="store_true", help="concatenate a method over the files")
    ap.add_argument("--paired", nargs=2, action="append", default=[], metavar=("A", "B"))
    args = ap.parse_args()
    rows: dict[str, dict[str, list[float]]] = {}
    for path in args.results:
        doc = json.loads(path.read_text())
        for fam, per in doc["results"].items():
            for m, vals in per.items():
                if args.pool and m in rows and fam in rows[m]:
                    rows[m][fam] += list(vals)
                    continue
                if m in rows and fam in rows[m] and path != args.results[0]:
                    continue
                rows.setdefault(m, {})[fam] = list(vals)
    if args.cache is not None and args.seeds is not None:
        a, b = (int(x) for x in args.seeds.split("-"))
        scores = json.loads(args.cache.read_text())["scores"]
        for m in ("random", "tpe", "optuna_gp"):
            if m in rows:
                continue
            per = {f: [scores.get(f"{m}/{f}/{s}") for s in range(a, b + 1)] for f in FAMILIES}
            if all(v is not None for vals in per.values() for v in vals):
                rows[m] = per  # type: ignore[assignment]
    fams = [f for f in FAMILIES if any(f in r for r in rows.values())]
    n_seeds = {m: max(len(v) for v in per.values()) for m, per in rows.items()}  # runs per family
    print("| method | seeds | " + " | ".join(f"{f} mean ± se / median / worst" for f in fams) + " | all mean ± se / median / worst |")
    print("|---" * (len(fams) + 3) + "|")
    for m, per in rows.items():
        cells = [cell(np.array(per[f])) if f in per else "–" for f in fams]
        allv = np.concatenate([np.array(per[f]) for f in fams if f in per])
        print(f"| `{m}` | {n_seeds[m]} | " + " | ".join(cells) + f" | {cell(allv)} |")
    for a, b in args.paired:
        parts = []
        for f in fams + ["all"]:
            fs = fams if f == "all" else [f]
            d = np.concatenate([np.array(rows[a][g]) - np.array(rows[b][g]) for g in fs])
            se = d.std(ddof=1) / np.sqrt(d.size)
            parts.append(f"{f} {d.mean():+.1f} ± {se:.1f} ({int(np.sum(d > 0))}/{d.size} better)")
        print(f"\n`{a}` − `{b}`: " + "; ".join(parts))


if __name__ == "__main__":
    main()
