"""``farm report``: the paper's figures, tables and tests for one campaign, from the memory alone.

Usage::

    from memory import MemoryStore
    from coordinator.report import build_report
    with MemoryStore.open("farm.duckdb", read_only=True) as mem:
        rep = build_report(mem, "paper", "report/")      # campaign id, or a unique name
    rep.files      # {"index.html": Path, "fig5_iterations.png": Path, ...}
    rep.skipped    # {item: why it was not produced}; rep.incomplete: runs without final evaluations

Modules: :mod:`~coordinator.report.data` (SQL extraction), :mod:`~coordinator.report.stats`
(Table III rows, Wilcoxon / Mann-Whitney tests), :mod:`~coordinator.report.lowess`,
:mod:`~coordinator.report.figures` (PNG), :mod:`~coordinator.report.tables` (Markdown/CSV),
:mod:`~coordinator.report.html` (index page). See docs/report.md.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from coordinator.report import figures, tables
from coordinator.report.data import CampaignData, RunInfo, load_campaign_data, resolve_campaign
from coordinator.report.html import index_page
from coordinator.report.stats import ResultRow, StatTest, iteration_table, results_table, significance_tests
from memory import MemoryStore
from shared.errors import ReportError

__all__ = ["CampaignData", "Report", "build_report", "load_campaign_data", "resolve_campaign"]

FIG5 = "fig5_iterations.png"
FIG6 = "fig6_final_boxplot.png"
FIG7 = "fig7_paired_means.png"


@dataclass
class Report:
    """What :func:`build_report` wrote. ``files``: file name -> path; ``skipped``: item -> reason."""

    out_dir: Path
    data: CampaignData
    results: list[ResultRow]
    tests: list[StatTest]
    files: dict[str, Path] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)

    @property
    def incomplete(self) -> list[RunInfo]:
        return self.data.incomplete

    @property
    def index(self) -> Path:
        return self.files["index.html"]


def _runs_csv(data: CampaignData) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run_id", "object_name", "role", "condition", "status", "similar_object", "similar_distance",
                "n_scored", "n_failed", "n_final", "final_mean", "complete"])
    for r in data.runs:
        w.writerow([r.run_id, r.object_name, r.role, r.condition, r.status, r.similar_object or "",
                    "" if r.similar_distance is None else repr(r.similar_distance), r.n_scored, r.n_failed,
                    len(r.final_scores), "" if r.final_mean is None else repr(r.final_mean), r.complete])
    return buf.getvalue()


def _clean(d: dict[str, object]) -> dict[str, object]:
    """nan -> None, so the JSON is standard."""
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}


def build_report(store: MemoryStore, campaign: str, out_dir: str | Path, seed: int = 0) -> Report:
    """Write the report of ``campaign`` (id or unique name) into ``out_dir`` (created if missing).

    Reads the memory only (open it with ``read_only=True``). Figures that need final
    evaluations are skipped, with the reason in ``Report.skipped`` and on the index page, when no
    run has them; incomplete runs are listed. ``seed``: the points' jitter in the figures.
    Raises :class:`UnknownCampaignError` (listing known campaigns) or :class:`ReportError`.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ReportError(f"--out {out} exists and is not a directory; give a directory for the report")
    data = load_campaign_data(store, campaign)
    if not data.runs:
        raise ReportError(f"campaign {data.campaign_id!r} has no runs in the memory: nothing to report")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ReportError(f"cannot create the report directory {out}: {e.strerror or e}") from e
    results = results_table(data)
    stat = significance_tests(data)
    rep = Report(out, data, results, stat)

    def write(name: str, text: str) -> None:
        p = out / name
        p.write_text(text, encoding="utf-8")
        rep.files[name] = p

    figs: dict[str, str] = {}
    for name, title, fn in (
        (FIG5, "Per-iteration performance over all runs, by condition (paper Fig. 5)",
         lambda p: figures.iterations_figure(data, p, seed=seed)),
        (FIG6, "Final performance per condition, one dot per run (paper Fig. 6)",
         lambda p: figures.final_boxplot(data, p, seed=seed)),
        (FIG7, "Per-object mean final performance, without vs with meta-learning (paper Fig. 7)",
         lambda p: figures.paired_means_figure(data, p)),
    ):
        try:
            rep.files[name] = fn(out / name)
            figs[title] = name
        except ReportError as e:
            rep.skipped[name] = str(e)
    if not any(r.n_runs for r in results if r.role == "all"):
        rep.skipped["final-performance tables and tests"] = "no target run has final evaluations yet"

    write("results.csv", tables.results_csv(results))
    write("results.md", tables.results_md(results))
    write("bounds.csv", tables.bounds_csv(data))
    write("bounds.md", tables.bounds_md(data))
    write("tests.csv", tables.tests_csv(stat))
    write("tests.md", tables.tests_md(stat))
    write("runs.csv", _runs_csv(data))
    write("iterations.csv", tables.iterations_csv(iteration_table(data)))
    write("report.json", json.dumps({
        "campaign_id": data.campaign_id, "name": data.name, "status": data.status,
        "targets": data.targets, "known": data.known, "conditions": data.conditions,
        "budget": {"n_init": data.n_init, "n_infill": data.n_infill, "n_final": data.n_final},
        "results": [_clean(r.as_dict()) for r in results], "tests": [_clean(t.as_dict()) for t in stat],
        "incomplete_runs": [{"run_id": r.run_id, "why": r.why_incomplete()} for r in data.incomplete],
        "skipped": rep.skipped, "files": sorted([*rep.files, "index.html"]),
    }, indent=2, default=str, allow_nan=False))
    links = {"results table (CSV)": "results.csv", "results table (Markdown)": "results.md",
             "reduced bounds (CSV)": "bounds.csv", "reduced bounds (Markdown)": "bounds.md",
             "statistical tests (CSV)": "tests.csv", "statistical tests (Markdown)": "tests.md",
             "every run (CSV)": "runs.csv", "per-iteration mean, sd, LOESS (CSV)": "iterations.csv", "summary (JSON)": "report.json"}
    write("index.html", index_page(data, results, stat, figs, rep.skipped, links))
    return rep
