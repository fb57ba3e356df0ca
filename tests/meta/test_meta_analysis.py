"""benchmarks/meta_analysis.py on a small synthetic campaign: it runs, finds the pair, checks the
stored source box, and its numbers equal what the memory holds."""

from __future__ import annotations

from pathlib import Path

import duckdb
import numpy as np

from coordinator.meta.bounds import reduce_bounds_for_object
from coordinator.meta.conditions import reduction_seed
from memory import CampaignRecord, MemoryStore
from tests.benchmark_scripts import load_benchmark
from tests.memory.synthetic import fill



def test_analysis_of_a_synthetic_campaign(tmp_path: Path) -> None:
    db = tmp_path / "m.duckdb"
    with MemoryStore.open(db) as m:
        src = fill(m, object_name="src", campaign_id="C1", conditions=("none",), n_runs=2, seed=1)
        fill(m, object_name="tgt", campaign_id="C1", conditions=("none", "bounds"), n_runs=3, seed=2)
        m.put_campaign(CampaignRecord(campaign_id="C1", name="synthetic", status="done",
                                      config={"known": ["src"], "objects": ["tgt"], "source": {"tgt": "src"}}))
        runs = sorted(src["none"])
        seed = reduction_seed([r for r in m.list_runs(object_name="src") if r.run_id in runs])
        m.put_reduced_bounds(reduce_bounds_for_object(m, "src", rng=seed, runs=runs).to_record())
    ma = load_benchmark("meta_analysis")
    text = ma.analyse(ma.Campaign(str(db), "C1"), [], n_perm=2)
    for sec in ("## A.", "## B.", "## C0.", "## C.", "## D.", "## E.", "## G.", "## H."):
        assert sec in text
    assert "| src | yes |" in text  # the recomputed box equals the stored row
    con = duckdb.connect(str(db), read_only=True)
    none_mean = con.execute("SELECT avg(final_mean) FROM final_scores WHERE object_name = 'tgt' AND condition = 'none'").fetchone()[0]
    con.close()
    row = next(line for line in text.splitlines() if line.startswith("| tgt | src |"))
    assert row.split(" | ")[2] == f"{none_mean:.1f}"
    # the containment helper: a box's own corners are inside, a point beyond is not
    box = np.stack([ma.LO, ma.HI], 1)
    assert ma.inside(np.stack([ma.LO, ma.HI]), box).all()
    assert not ma.inside((ma.HI + 1)[None, :], box).any()
    assert np.allclose(ma.iou(box, box), 1.0) and ma.volume(box) == 1.0
