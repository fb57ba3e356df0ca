"""Infill criteria on the simulator: the paper's EQI against the alternatives, paired run by run.

``write DIR`` writes one campaign file per arm (``CRITERIA``: EQI, EI, EQI on the latent sd, and
a no-infill baseline, ``design_only``): the same 14 catalogue objects (the 7 pairs
of docs/objects.md), 3 runs each, condition ``none``, budget 10 + 20 + 5, 15 attempts and the
same campaign seed, so run ``i`` of every campaign has the same BO seed, the same initial design
and the same evaluation seeds (docs/campaigns.md, "Runs, ids and seeds"): the campaigns differ
only from the first infill point on (``design_only`` draws a 30-point design instead, so it
shares only the evaluation seeds with the others). ``table --db FILE [--db FILE ...]`` reads the
finished runs from the memory (several files, one campaign seed each, are pooled) and prints,
per arm, the mean / median / worst of the runs' results (``final_mean``: the
mean of the 5 final evaluations, 75 grasp attempts) and the paired difference to EQI::

    python benchmarks/criterion_sim.py write /tmp/crit
    farm coordinator --db crit.duckdb --listen tcp/127.0.0.1:7471 &
    farm worker --connect tcp/127.0.0.1:7471 --slots 2 &
    for f in /tmp/crit/*.yaml; do farm submit $f --connect tcp/127.0.0.1:7471; done
    python benchmarks/criterion_sim.py table --db crit.duckdb

The arm is read from each campaign's stored settings (``budget.n_infill``,
``bo.infill_criterion``, ``bo.eqi_sd``), not from its name. Figures: docs/bo.md ("On the simulator").
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import yaml

OBJECTS = [
    "elbow_small", "elbow_large", "pipe_short", "pipe_long", "bracket_narrow", "bracket_wide",
    "hammer_small", "hammer_large", "bottle_flat", "bottle_round", "box_small", "box_large",
    "ring_small", "ring_large",
]
BUDGET = {"n_init": 10, "n_infill": 20, "n_final": 5}
# label -> (the BOConfig settings that differ, the budget); everything else is the default.
# ``design_only`` is the no-infill baseline: the 30 search evaluations all from the maximin LHS,
# the final point chosen as in every run (best posterior mean of a GP fitted to them).
CRITERIA: dict[str, tuple[dict[str, str], dict[str, int]]] = {
    "eqi": ({"infill_criterion": "eqi", "eqi_sd": "noisy"}, BUDGET),
    "ei": ({"infill_criterion": "ei"}, BUDGET),
    "eqi_latent": ({"infill_criterion": "eqi", "eqi_sd": "latent"}, BUDGET),
    "design_only": ({}, {"n_init": 30, "n_infill": 0, "n_final": 5}),
}
BASELINE = "eqi"


def campaign(label: str, seed: int, runs: int) -> dict[str, object]:
    bo, budget = CRITERIA[label]
    return {
        "name": f"criterion-{label.replace('_', '-')}",
        "objects": OBJECTS,
        "runs": runs,
        "conditions": ["none"],
        "budget": budget,
        "attempts": 15,
        "seed": seed,
        "bo": bo,
    }


def label_of(cfg: dict[str, Any]) -> str:
    """The arm of a stored campaign form (``coordinator.campaign.stored_form``)."""
    if cfg.get("budget", {}).get("n_infill", 20) == 0:
        return "design_only"
    bo = cfg.get("bo", {})
    if bo.get("infill_criterion", "eqi") == "ei":
        return "ei"
    return "eqi_latent" if bo.get("eqi_sd") == "latent" else "eqi"


def write(out: Path, seed: int, runs: int) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for label in CRITERIA:
        path = out / f"criterion_{label}.yaml"
        path.write_text(yaml.safe_dump(campaign(label, seed, runs), sort_keys=False))
        print(path)


def load(db: Path) -> dict[str, dict[tuple[str, str], float]]:
    """``{arm: {(run index, object): final_mean}}`` of the finished runs."""
    con = duckdb.connect(str(db), read_only=True)
    rows = con.execute(
        "SELECT c.config, split_part(r.run_id, '/', 2), r.object_name, r.final_mean "
        "FROM run_results r JOIN campaigns c USING (campaign_id)"
    ).fetchall()
    con.close()
    out: dict[str, dict[tuple[str, str], float]] = {}
    seeds: dict[str, int] = {}
    for config, run, obj, mean in rows:
        cfg = json.loads(config)["campaign"]  # the coordinator stores {campaign, format, text}
        label = label_of(cfg)
        if seeds.setdefault(label, cfg["seed"]) != cfg["seed"] or (run, obj) in out.get(label, {}):
            raise SystemExit(
                f"{db}: two campaigns of arm {label!r}; keep one per arm in a file (another seed "
                "goes in its own memory file: pool them with --db repeated)"
            )
        out.setdefault(label, {})[(run, obj)] = float(mean)
    if len(set(seeds.values())) > 1:
        raise SystemExit(f"{db}: the campaigns have different seeds {seeds}; they do not pair")
    return out


def table(dbs: list[Path]) -> None:
    """The table over one or more memory files (one seed each; their runs are pooled)."""
    res: dict[str, dict[tuple[int, str, str], float]] = {}
    for i, db in enumerate(dbs):
        for label, per in load(db).items():
            res.setdefault(label, {}).update({(i, *k): v for k, v in per.items()})
    if BASELINE not in res:
        raise SystemExit(f"{', '.join(map(str, dbs))}: no finished EQI campaign (arm {BASELINE!r}) to pair with")
    base = res[BASELINE]
    print("| arm | runs | mean ± se | median | worst | paired − EQI | better / worse |")
    print("|---|---|---|---|---|---|---|")
    for label, per in sorted(res.items(), key=lambda kv: kv[0] != BASELINE):
        keys = sorted(per)
        v = np.array([per[k] for k in keys])
        cells = f"{v.mean():.1f} ± {v.std(ddof=1) / np.sqrt(v.size):.1f} | {np.median(v):.1f} | {v.min():.1f}"
        paired = "–"
        if label != BASELINE:
            common = [k for k in keys if k in base]
            d = np.array([per[k] - base[k] for k in common])  # design_only: other points, same seeds
            se = d.std(ddof=1) / np.sqrt(d.size)
            paired = f"{d.mean():+.1f} ± {se:.1f} ({d.size} pairs) | {int(np.sum(d > 0))} / {int(np.sum(d < 0))}"
        else:
            paired += " | –"
        print(f"| `{label}` | {v.size} | {cells} | {paired} |")
    print("\nper object, mean of the runs:")
    objs = sorted({o for per in res.values() for *_, o in per})
    labels = sorted(res, key=lambda lab: lab != BASELINE)
    print("| object | " + " | ".join(labels) + " |")
    print("|---" * (len(labels) + 1) + "|")
    for o in objs:
        cells = [np.mean([m for (*_, ob), m in res[lab].items() if ob == o]) for lab in labels]
        print(f"| {o} | " + " | ".join(f"{c:.1f}" for c in cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write", help="write the campaign files")
    w.add_argument("out", type=Path)
    w.add_argument("--seed", type=int, default=61)
    w.add_argument("--runs", type=int, default=3)
    t = sub.add_parser("table", help="the paired table from memory files (one per campaign seed)")
    t.add_argument("--db", type=Path, action="append", required=True, help="repeat to pool seeds")
    args = ap.parse_args()
    if args.cmd == "write":
        write(args.out, args.seed, args.runs)
    else:
        table(args.db)


if __name__ == "__main__":
    main()
