"""The results table and the tests on hand-built campaign data (hand-known p-values)."""

from __future__ import annotations

import math

import pytest

from coordinator.report.data import CampaignData, RunInfo
from coordinator.report.stats import ALL, results_table, significance_tests


def _run(i: int, obj: str, cond: str, finals: tuple[float, ...], status: str = "done") -> RunInfo:
    return RunInfo(run_id=f"c/r{i:03d}", object_name=obj, condition=cond, role="target", status=status,
                   similar_object="src" if cond != "none" else None, similar_distance=None, bounds=None,
                   n_scored=len(finals), n_failed=0, final_scores=finals, n_final_expected=2)


def _data(runs: list[RunInfo], targets: list[str]) -> CampaignData:
    return CampaignData(campaign_id="c", name="c", status="done", created_at=None, config={}, targets=targets,
                        known=[], conditions=["none", "bounds"], n_init=3, n_infill=3, n_final=2, runs=runs,
                        evaluations=[])


def test_seven_objects_all_better_gives_the_exact_signed_rank_p() -> None:
    objs = [f"o{k}" for k in range(7)]
    runs, i = [], 0
    for k, o in enumerate(objs):
        for cond, gain in (("none", 0.0), ("bounds", 1.0 + k)):  # distinct gains: no ties
            for r in range(2):
                runs.append(_run(i, o, cond, (50.0 + k + gain + r, 52.0 + k + gain + r)))
                i += 1
    res = {t.name: t for t in significance_tests(_data(runs, objs))}
    means = res["paired Wilcoxon signed-rank, per-object means"]
    assert means.n == 7 and means.statistic == 0.0
    assert means.p_two_sided == pytest.approx(2 / 128) and means.p_greater == pytest.approx(1 / 128)
    assert means.note.startswith("exact") and "7 of 7 objects better" in means.note
    mw = res["Mann-Whitney U (Wilcoxon rank-sum), all runs"]
    assert mw.n == 28 and 0 < mw.p_two_sided < 1 and mw.p_greater < mw.p_two_sided


def test_all_zero_differences_are_reported_not_tested() -> None:
    runs = [_run(0, "a", "none", (50.0, 60.0)), _run(1, "a", "bounds", (55.0, 55.0))]
    res = significance_tests(_data(runs, ["a"]))
    assert res[0].note == "all paired differences are zero" and math.isnan(res[0].p_two_sided)


def test_table_rows_use_complete_runs_only() -> None:
    runs = [_run(0, "a", "none", (40.0, 60.0)), _run(1, "a", "none", (70.0, 80.0)),
            _run(2, "a", "none", (), status="running"), _run(3, "a", "bounds", (90.0,), status="running"),
            _run(4, "a", "bounds", (80.0, 90.0))]
    rows = {(r.object_name, r.condition): r for r in results_table(_data(runs, ["a"]))}
    r = rows["a", "none"]
    assert (r.n_runs, r.n_incomplete, r.mean, r.worst, r.best) == (2, 1, 62.5, 50.0, 75.0)
    assert r.sd == pytest.approx(math.sqrt(2 * 12.5**2))
    b = rows["a", "bounds"]
    assert (b.n_runs, b.n_incomplete, b.mean, b.similar) == (1, 1, 85.0, "src") and math.isnan(b.sd)
    assert rows[ALL, "bounds"].n_runs == 1
