"""Set up the run-consensus experiment of docs/reproduce.md on a *copy* of a campaign's memory.

For each source of the campaign (its known objects), compute the run-consensus box
(``coordinator.meta.bounds.reduce_bounds_per_run_for_object``: the hull of the per-run reduced
boxes, seeded with ``reduction_seed`` of the source runs) and store it in the copy as the
source's **latest ``paper`` row, with the same source runs** — so the unchanged coordinator reuses
it for condition ``bounds`` (``source_bounds`` reuses the latest row computed from the same runs).
The row's provenance says what it really is (``"experiment": "consensus stored as paper"``).
Never run this on a memory you keep: it is an experiment device, not a product path.

    python benchmarks/meta_consensus_setup.py --db /tmp/meta2/paper_run1.duckdb \
        --campaign paper-8bfb1f --out /tmp/meta2/exp/consensus.duckdb
    farm coordinator --db /tmp/meta2/exp/consensus.duckdb --listen tcp/127.0.0.1:7462 &
    nice -n 10 farm worker --connect tcp/127.0.0.1:7462 --slots 1 &
    farm submit benchmarks/meta_consensus.yaml --connect tcp/127.0.0.1:7462
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coordinator.meta.bounds import reduce_bounds_per_run_for_object  # noqa: E402
from coordinator.meta.conditions import choose_source_runs, reduction_seed  # noqa: E402
from memory import MemoryStore  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--db", required=True)
    ap.add_argument("--campaign", required=True)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    out = Path(a.out)
    if out.exists():
        raise SystemExit(f"{out} exists; remove it first")
    shutil.copyfile(a.db, out)
    with MemoryStore.open(out) as m:
        cfg = m.get_campaign(a.campaign).config
        cfg = cfg.get("campaign", cfg)
        for src in cfg["known"]:
            recs = m.list_runs(object_name=src)
            runs = choose_source_runs(recs, prefer_default=True)
            c = reduce_bounds_per_run_for_object(m, src, rng=reduction_seed([r for r in recs if r.run_id in runs]), runs=runs)
            rec = c.to_record(src)
            rec = rec.model_copy(update={"method": "paper", "provenance": {
                **rec.provenance, "experiment": "consensus stored as paper (benchmarks/meta_consensus_setup.py)"}})
            bid = m.put_reduced_bounds(rec)
            print(f"{src}: consensus of {len(c.per_run)} runs, {len(c.changed)} parameters cut "
                  f"({', '.join(c.changed) or '-'}), stored as bounds_id {bid}")


if __name__ == "__main__":
    main()
