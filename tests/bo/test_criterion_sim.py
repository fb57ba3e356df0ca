"""benchmarks/criterion_sim.py: its campaign files differ only in the criterion, and its paired
table reads the criteria from a real memory file's stored campaign settings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coordinator.campaign import load_campaign, stored_form
from memory import CampaignRecord, MemoryStore, RunRecord, RunResultRecord
from shared.space import DEFAULT_SPACE
from tests.benchmark_scripts import load_benchmark

cs = load_benchmark("criterion_sim")
CENTRE = DEFAULT_SPACE.array_to_point(DEFAULT_SPACE.from_unit(np.full(DEFAULT_SPACE.dim, 0.5)))


def test_campaign_files_pair_and_differ_only_in_the_arm(tmp_path: Path) -> None:
    cs.write(tmp_path, seed=5, runs=2)
    camps = {p.stem.removeprefix("criterion_"): load_campaign(p) for p in sorted(tmp_path.glob("*.yaml"))}
    assert set(camps) == set(cs.CRITERIA)
    forms = {k: stored_form(c) for k, c in camps.items()}
    base = forms["eqi"]
    for label, f in forms.items():
        assert cs.label_of(f) == label  # read back from the stored settings, not the name
        same = {k: v for k, v in f.items() if k not in ("name", "bo", "budget")}
        assert same == {k: v for k, v in base.items() if k not in ("name", "bo", "budget")}
        assert same["seed"] == 5 and same["runs"] == 2
        assert {k for k in f["bo"] if f["bo"][k] != base["bo"][k]} <= {"infill_criterion", "eqi_sd"}
        n_search = f["budget"]["n_init"] + f["budget"]["n_infill"]
        assert (n_search, f["budget"]["n_final"]) == (30, 5)
    assert forms["design_only"]["budget"]["n_infill"] == 0 and forms["ei"]["bo"]["infill_criterion"] == "ei"


def _memory(path: Path, results: dict[str, tuple[dict[str, str], int, list[float]]]) -> None:
    with MemoryStore.open(path) as m:
        for cid, (bo, seed, means) in results.items():
            m.put_campaign(CampaignRecord(campaign_id=cid, name=cid, status="done",
                                          config={"campaign": {"seed": seed, "bo": bo}}))
            for i, mean in enumerate(means):
                obj = ["box_small", "ring_small"][i % 2]
                rid = f"{cid}/r{i:03d}"
                m.put_run(RunRecord(run_id=rid, campaign_id=cid, object_name=obj, condition="none", seed=i))
                m.put_run_result(RunResultRecord(run_id=rid, campaign_id=cid, object_name=obj,
                                                 condition="none", best_params=CENTRE, final_scores=[mean],
                                                 final_mean=mean, n_search=30))


def test_paired_table_from_a_memory_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "m.duckdb"
    _memory(db, {
        "a": ({"infill_criterion": "eqi", "eqi_sd": "noisy"}, 61, [40.0, 50.0, 60.0, 20.0]),
        "b": ({"infill_criterion": "ei", "eqi_sd": "noisy"}, 61, [44.0, 46.0, 70.0, 30.0]),
    })
    cs.table([db])
    out = capsys.readouterr().out
    # EI − EQI per pair: +4, −4, +10, +10 -> mean +5.0, sd 6.63, se 3.32; better 3, worse 1
    assert "| `ei` | 4 | 47.5 ± 8.3 | 45.0 | 30.0 | +5.0 ± 3.3 (4 pairs) | 3 / 1 |" in out
    assert "| `eqi` | 4 | 42.5 ± 8.5 | 45.0 | 20.0 | – | – |" in out
    assert "| box_small | 50.0 | 57.0 |" in out  # runs 0 and 2


def test_campaigns_of_other_seeds_do_not_pair(tmp_path: Path) -> None:
    db = tmp_path / "m.duckdb"
    _memory(db, {"a": ({"infill_criterion": "eqi"}, 61, [40.0]), "b": ({"infill_criterion": "ei"}, 62, [41.0])})
    with pytest.raises(SystemExit, match="different seeds"):
        cs.table([db])


def test_memory_files_of_two_seeds_pool(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    one, two = tmp_path / "s61.duckdb", tmp_path / "s62.duckdb"
    _memory(one, {"a": ({"infill_criterion": "eqi"}, 61, [40.0, 50.0]), "b": ({"infill_criterion": "ei"}, 61, [42.0, 49.0])})
    _memory(two, {"a": ({"infill_criterion": "eqi"}, 62, [30.0, 60.0]), "b": ({"infill_criterion": "ei"}, 62, [36.0, 60.0])})
    cs.table([one, two])
    out = capsys.readouterr().out
    # differences +2, -1, +6, 0 over the 4 pairs of both files
    assert "| `ei` | 4 | 46.8 ± 5.2 | 45.5 | 36.0 | +1.8 ± 1.5 (4 pairs) | 2 / 1 |" in out
