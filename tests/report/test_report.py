"""``build_report`` over a real DuckDB file written through MemoryStore (tests/report/synthetic.py).

Every number of the tables is recomputed here independently, by SQL straight over the file
(duckdb, not the report's code), and compared.
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
from pathlib import Path

import duckdb
import numpy as np
import pytest
from matplotlib import image as mpimg
from scipy import stats as sps

from coordinator.report import build_report, resolve_campaign
from memory import CampaignRecord, MemoryStore
from shared.errors import ReportError, UnknownCampaignError
from tests.report.synthetic import KNOWN, TARGETS, make_db, reduced, sha256

CID = "tiny-0a1b2c"
FIGS = ("fig5_iterations.png", "fig6_final_boxplot.png", "fig7_paired_means.png")
TABLES = ("results.csv", "results.md", "bounds.csv", "bounds.md", "tests.csv", "tests.md", "runs.csv",
          "iterations.csv", "report.json", "index.html")


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("mem") / "farm.duckdb"
    make_db(path)
    return path


@pytest.fixture(scope="module")
def report(db: Path, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("rep") / "report"
    before = sha256(db)
    with MemoryStore.open(db, read_only=True) as mem:
        rep = build_report(mem, CID, out)
    assert sha256(db) == before, "the report must not write to the memory"
    return rep


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _f(s: str) -> float:
    return float("nan") if s == "" else float(s)


def _sql(db: Path, sql: str) -> list[tuple]:
    con = duckdb.connect(str(db), read_only=True)
    try:
        return con.execute(sql).fetchall()
    finally:
        con.close()


FINALS = f"""
    SELECT run_id, object_name, condition, avg(score) AS m
    FROM episodic WHERE campaign_id = '{CID}' AND phase = 'final' AND status = 'ok'
    GROUP BY run_id, object_name, condition"""


def test_every_figure_and_table_is_written(report) -> None:
    out = report.out_dir
    for name in FIGS + TABLES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert report.skipped == {} and report.incomplete == []
    for name in FIGS:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        h, w, _ = mpimg.imread(out / name).shape
        assert h >= 400 and w >= 500, (name, h, w)


def test_index_page_links_every_figure_and_file(report) -> None:
    page = (report.out_dir / "index.html").read_text()
    srcs = re.findall(r"<img src='([^']+)'", page)
    assert sorted(srcs) == sorted(FIGS)
    hrefs = set(re.findall(r"href='([^']+)'", page))
    assert set(TABLES) - {"index.html"} <= hrefs
    for h in hrefs:
        assert (report.out_dir / h).is_file(), h  # relative paths that resolve
    assert "Table III" in page and "Table II" in page and "Wilcoxon" in page and "Mann-Whitney" in page


def test_results_table_equals_sql(db: Path, report) -> None:
    rows = {(r["object_name"], r["condition"]): r for r in _csv(report.out_dir / "results.csv")}
    targets = ", ".join(f"'{t}'" for t in TARGETS)
    per_obj = _sql(db, f"""
        WITH f AS ({FINALS})
        SELECT object_name, condition, count(*), avg(m), stddev_samp(m), median(m), min(m), max(m)
        FROM f GROUP BY ALL""")
    pooled = _sql(db, f"""
        WITH f AS ({FINALS})
        SELECT 'all targets', condition, count(*), avg(m), stddev_samp(m), median(m), min(m), max(m),
               quantile_cont(m, 0.25), quantile_cont(m, 0.75)
        FROM f WHERE object_name IN ({targets}) GROUP BY ALL""")
    assert len(per_obj) == len(TARGETS) * 2 + len(KNOWN)
    for obj, cond, n, mean, sd, med, lo, hi, *q in per_obj + pooled:
        r = rows[obj, cond]
        assert int(r["n_runs"]) == n
        assert r["role"] == ("all" if obj == "all targets" else "known" if obj in KNOWN else "target")
        for col, want in (("mean", mean), ("median", med), ("worst", lo), ("best", hi)):
            assert _f(r[col]) == pytest.approx(want, rel=1e-12), (obj, cond, col)
        if sd is None:
            assert math.isnan(_f(r["sd"]))
        else:
            assert _f(r["sd"]) == pytest.approx(sd, rel=1e-12)
        if q:
            assert (_f(r["q1"]), _f(r["q3"])) == pytest.approx(tuple(q), rel=1e-12)
    assert len(rows) == len(per_obj) + len(pooled)
    # Markdown: the same numbers, rounded
    md = (report.out_dir / "results.md").read_text()
    for obj, cond, n, mean, sd, *_ in per_obj:
        if sd is not None:
            assert f"| {obj} |" in md and f"{mean:.1f} ± {sd:.1f}" in md


def test_each_iteration_counts_once_and_matches_sql(db: Path, report) -> None:
    rows = _csv(report.out_dir / "iterations.csv")
    want = _sql(db, f"""
        SELECT condition, iteration + 1, count(*), avg(score), stddev_samp(score)
        FROM episodic
        WHERE campaign_id = '{CID}' AND status = 'ok' AND object_name IN ('tgt_a', 'tgt_b')
        GROUP BY ALL ORDER BY condition, 2""")
    got = {(r["condition"], int(r["iteration"])): r for r in rows}
    assert len(got) == len(want) == 2 * 8
    for cond, it, n, mean, sd in want:
        r = got[cond, it]
        assert int(r["n"]) == n == 6  # 2 objects x 3 runs; the failed attempt 0 is not counted
        assert _f(r["mean"]) == pytest.approx(mean, rel=1e-12)
        assert _f(r["sd"]) == pytest.approx(sd, rel=1e-12)
        assert 0 <= _f(r["loess"]) <= 100
        assert r["phase"] == ("initial" if it <= 3 else "infill" if it <= 6 else "final")


def test_tests_equal_scipy_on_sql_values(db: Path, report) -> None:
    f = _sql(db, FINALS)
    t = {(r["name"].split(",")[-1].strip(), r["condition"]): r for r in _csv(report.out_dir / "tests.csv")}

    def by_obj(cond: str, agg) -> list[float]:  # noqa: ANN001
        return [agg([m for _, o, c, m in f if o == obj and c == cond]) for obj in TARGETS]

    for key, agg in (("per-object means", np.mean), ("per-object worst runs", np.min)):
        base, meta = by_obj("none", agg), by_obj("bounds", agg)
        r = t[key, "bounds"]
        assert int(r["n"]) == len(TARGETS)
        assert _f(r["baseline_value"]) == pytest.approx(np.mean(base))
        assert _f(r["condition_value"]) == pytest.approx(np.mean(meta))
        assert _f(r["p_two_sided"]) == pytest.approx(sps.wilcoxon(meta, base).pvalue)
        assert _f(r["p_greater"]) == pytest.approx(sps.wilcoxon(meta, base, alternative="greater").pvalue)
    base = [m for _, o, c, m in f if c == "none" and o in TARGETS]
    meta = [m for _, o, c, m in f if c == "bounds" and o in TARGETS]
    r = t["all runs", "bounds"]
    assert int(r["n"]) == len(base) + len(meta) == 12
    mw = sps.mannwhitneyu(meta, base, alternative="two-sided")
    assert _f(r["statistic"]) == pytest.approx(mw.statistic)
    assert _f(r["p_two_sided"]) == pytest.approx(mw.pvalue)


def test_bounds_table_equals_the_runs_bounds(db: Path, report) -> None:
    rows = {r["object"]: r for r in _csv(report.out_dir / "bounds.csv")}
    assert set(rows) == {"default", *KNOWN}
    used = _sql(db, f"""SELECT similar_object, any_value(bounds), count(*), list(DISTINCT object_name)
                        FROM runs WHERE campaign_id = '{CID}' AND similar_object IS NOT NULL GROUP BY 1""")
    for src, bjson, n, objs in used:
        r = rows[src]
        b = json.loads(bjson)
        assert b == {k: list(v) for k, v in reduced(src).items()}
        for p, (lo, hi) in b.items():
            assert (_f(r[f"{p}_lo"]), _f(r[f"{p}_hi"])) == (lo, hi)
        assert int(r["n_runs"]) == n and r["targets"].split() == sorted(objs)
        nt, nb = _sql(db, f"SELECT n_total, n_best FROM reduced_bounds WHERE object_name = '{src}'")[0]
        assert (int(r["n_total"]), int(r["n_best"])) == (nt, nb)
    assert (_f(rows["default"]["p3_lo"]), _f(rows["default"]["p3_hi"])) == (16.0, 100.0)
    md = (report.out_dir / "bounds.md").read_text()
    assert "**8.0:15.0**" in md and "| default |" in md  # changed bounds highlighted


def test_report_json_is_standard_json(report) -> None:
    d = json.loads((report.out_dir / "report.json").read_text())
    assert d["campaign_id"] == CID and d["targets"] == list(TARGETS) and d["known"] == list(KNOWN)
    assert d["conditions"] == ["none", "bounds"] and d["budget"] == {"n_init": 3, "n_infill": 3, "n_final": 2}
    assert d["incomplete_runs"] == [] and set(FIGS) <= set(d["files"])


def test_a_campaign_name_resolves_and_an_unknown_one_lists_the_known(db: Path, tmp_path: Path) -> None:
    with MemoryStore.open(db, read_only=True) as mem:
        assert resolve_campaign(mem, "tiny") == resolve_campaign(mem, CID) == CID
        with pytest.raises(UnknownCampaignError, match=r"no campaign 'nope'.*\n.*tiny-0a1b2c\s+\(tiny, done\)"):
            build_report(mem, "nope", tmp_path / "b")
    assert not (tmp_path / "b").exists()


def test_an_ambiguous_name_asks_for_an_id(db: Path, tmp_path: Path) -> None:
    db = Path(shutil.copy(db, tmp_path / "m.duckdb"))
    with MemoryStore.open(db) as mem:
        mem.put_campaign(CampaignRecord(campaign_id="tiny-ffffff", name="tiny"))
    with MemoryStore.open(db, read_only=True) as mem, pytest.raises(UnknownCampaignError, match="2 campaigns are named"):
        build_report(mem, "tiny", tmp_path / "out")


def test_out_must_be_a_directory(db: Path, tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    with MemoryStore.open(db, read_only=True) as mem, pytest.raises(ReportError, match="not a directory"):
        build_report(mem, CID, f)


def test_incomplete_runs_are_named_and_the_rest_is_produced(tmp_path: Path) -> None:
    db = tmp_path / "m.duckdb"
    ids = make_db(db, unfinished=(0, 1))  # tgt_a / none runs 0 and 1: still running
    with MemoryStore.open(db, read_only=True) as mem:
        rep = build_report(mem, CID, tmp_path / "out")
    inc = [r.run_id for r in rep.incomplete]
    assert inc == [ids[2], ids[3]]
    for name in FIGS:
        assert (tmp_path / "out" / name).is_file()
    rows = {(r["object_name"], r["condition"]): r for r in _csv(tmp_path / "out" / "results.csv")}
    assert (rows["tgt_a", "none"]["n_runs"], rows["tgt_a", "none"]["n_incomplete"]) == ("1", "2")
    page = (tmp_path / "out" / "index.html").read_text()
    assert "Incomplete campaign" in page and ids[2] in page and ids[3] in page
    assert "0/2 final evaluations" in page and "status &#x27;running&#x27;" in page
    d = json.loads((tmp_path / "out" / "report.json").read_text())
    assert [r["run_id"] for r in d["incomplete_runs"]] == inc


def test_no_final_evaluation_at_all_still_gives_the_iteration_figure(tmp_path: Path) -> None:
    db = tmp_path / "m.duckdb"
    make_db(db, unfinished=tuple(range(12)))
    with MemoryStore.open(db, read_only=True) as mem:
        rep = build_report(mem, CID, tmp_path / "out")
    assert (tmp_path / "out" / "fig5_iterations.png").is_file()
    assert set(rep.skipped) == {"fig6_final_boxplot.png", "fig7_paired_means.png",
                                "final-performance tables and tests"}
    assert "no target run has final evaluations" in rep.skipped["fig6_final_boxplot.png"]
    assert len(rep.incomplete) == 12
    page = (tmp_path / "out" / "index.html").read_text()
    assert "Not produced" in page and "fig6_final_boxplot.png" in page
    assert re.findall(r"<img src='([^']+)'", page) == ["fig5_iterations.png"]
    t = _csv(tmp_path / "out" / "tests.csv")
    assert all(math.isnan(_f(r["p_two_sided"])) for r in t) and t  # tests listed, not computed


def test_a_campaign_without_runs_is_refused(tmp_path: Path) -> None:
    db = tmp_path / "m.duckdb"
    with MemoryStore.open(db) as mem:
        mem.put_campaign(CampaignRecord(campaign_id="empty-1", name="empty"))
    with MemoryStore.open(db, read_only=True) as mem, pytest.raises(ReportError, match="no runs"):
        build_report(mem, "empty-1", tmp_path / "out")


def test_runs_not_started_yet_are_listed_from_the_campaign_file(tmp_path: Path) -> None:
    db = tmp_path / "m.duckdb"
    ids = make_db(db, not_started=2)  # the coordinator writes a run when it starts
    with MemoryStore.open(db, read_only=True) as mem:
        rep = build_report(mem, CID, tmp_path / "out")
    missing = [f"{CID}/r{i:03d}" for i in (len(ids), len(ids) + 1)]
    assert [r.run_id for r in rep.incomplete] == missing
    assert all(r.status == "not started" and r.object_name == "tgt_b" and r.condition == "bounds"
               for r in rep.incomplete)
    rows = {(r["object_name"], r["condition"]): r for r in _csv(tmp_path / "out" / "results.csv")}
    assert (rows["tgt_b", "bounds"]["n_runs"], rows["tgt_b", "bounds"]["n_incomplete"]) == ("1", "2")
    assert "not started" in (tmp_path / "out" / "index.html").read_text()
