"""The report's HTML index page: figures by relative path, tables, statistics, warnings.

A single self-contained file (inline CSS, no script) next to the PNG/CSV/MD files it links.
"""

from __future__ import annotations

import html
from collections.abc import Sequence

from coordinator.report.data import CampaignData
from coordinator.report.stats import ResultRow, StatTest, fmt, fmt_p
from coordinator.report.tables import bounds_rows
from memory.records import PARAM_NAMES

_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0 1.4em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 3px 8px; text-align: right; }
th { background: #eee; } td.l, th.l { text-align: left; }
tr.all td { font-weight: bold; background: #f6f6f6; }
.changed { background: #fff3c4; font-weight: bold; }
.warn { background: #fff0f0; border: 1px solid #d66; padding: 0.6em 1em; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.4em 0; }
code { background: #f3f3f3; padding: 0 3px; }
"""


def _e(s: object) -> str:
    return html.escape(str(s))


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], left: int = 1,
           row_class: Sequence[str] | None = None) -> str:
    out = ["<table><tr>" + "".join(f'<th class="l">{_e(h)}</th>' if i < left else f"<th>{_e(h)}</th>"
                                   for i, h in enumerate(header)) + "</tr>"]
    for k, r in enumerate(rows):
        cls = f' class="{row_class[k]}"' if row_class and row_class[k] else ""
        out.append(f"<tr{cls}>" + "".join(f'<td class="l">{c}</td>' if i < left else f"<td>{c}</td>"
                                          for i, c in enumerate(r)) + "</tr>")
    return "\n".join(out) + "</table>"


def index_page(data: CampaignData, results: list[ResultRow], tests: list[StatTest],
               figures: dict[str, str], skipped: dict[str, str], files: dict[str, str]) -> str:
    """The index page. ``figures``: title -> PNG file name; ``skipped``: item -> why not made;
    ``files``: link text -> file name (tables as CSV/Markdown)."""
    cfg = data.config
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>bofarm report: {_e(data.name)}</title>"
             f"<style>{_CSS}</style></head><body>",
             f"<h1>Campaign report: {_e(data.name)}</h1>",
             f"<p>Campaign <code>{_e(data.campaign_id)}</code>, status <b>{_e(data.status)}</b>, created "
             f"{_e(str(data.created_at)[:19])} (UTC). Target objects: {_e(', '.join(data.targets) or '-')}; "
             f"known (source) objects optimised first: {_e(', '.join(data.known) or '-')}; conditions: "
             f"{_e(', '.join(data.conditions) or '-')}; runs per target and condition: {_e(cfg.get('runs', '?'))}; "
             f"budget {data.n_init} initial + {data.n_infill} infill + {data.n_final} final evaluations"
             f"{'; ' + _e(cfg.get('attempts')) + ' grasp attempts per evaluation' if cfg.get('attempts') else ''}."
             f" A run's <i>final performance</i> is the mean success (%) of its final evaluations.</p>"]
    inc = data.incomplete
    if inc or skipped:
        parts.append("<div class='warn'><b>Incomplete campaign.</b>")
        if inc:
            parts.append(f"<p>{len(inc)} of {len(data.runs)} runs have no (complete) final evaluations and are left "
                         "out of the final-performance tables, figures and tests:</p><ul>")
            parts += [f"<li><code>{_e(r.run_id)}</code> ({_e(r.object_name)}, {_e(r.condition)}): "
                      f"{_e(r.why_incomplete())}</li>" for r in inc]
            parts.append("</ul>")
        if skipped:
            parts.append("<p>Not produced:</p><ul>" + "".join(
                f"<li>{_e(k)}: {_e(v)}</li>" for k, v in skipped.items()) + "</ul>")
        parts.append("</div>")

    parts.append("<h2>Figures</h2>")
    for title, fname in figures.items():
        parts.append(f"<h3>{_e(title)}</h3><a href='{_e(fname)}'><img src='{_e(fname)}' alt='{_e(title)}'></a>")

    parts.append("<h2>Results (like the paper's Table III)</h2>"
                 "<p>Final performance over complete runs (%): mean ± sd, median, worst and best run, "
                 "first and third quartiles.</p>")
    rows = [[_e(r.object_name), _e(r.role), _e(r.condition), _e(r.similar or "-"),
             f"{r.n_runs}" + (f" (+{r.n_incomplete} incomplete)" if r.n_incomplete else ""),
             f"{fmt(r.mean)} ± {fmt(r.sd)}", fmt(r.median), fmt(r.worst), fmt(r.best), fmt(r.q1), fmt(r.q3)]
            for r in results]
    parts.append(_table(["object", "role", "condition", "similar object", "runs", "mean ± sd", "median", "worst run",
                         "best run", "Q1", "Q3"], rows, left=4, row_class=["all" if r.role == "all" else "" for r in results]))

    parts.append("<h2>Statistics</h2>")
    if tests:
        parts.append(_table(
            ["test", "condition vs baseline", "n", "baseline (%)", "condition (%)", "statistic", "p (two-sided)",
             "p (one-sided: condition better)", "note"],
            [[_e(t.name), _e(f"{t.condition} vs {t.baseline}"), str(t.n), fmt(t.baseline_value),
              fmt(t.condition_value), fmt(t.statistic, 1), fmt_p(t.p_two_sided), fmt_p(t.p_greater), _e(t.note)]
             for t in tests], left=2))
        parts.append("<p>Paired Wilcoxon signed-rank tests over target objects (on each object's mean, and on its "
                     "worst run); the overall test on all runs is a Mann-Whitney U test (Wilcoxon rank-sum), "
                     "since the runs of two conditions are independent samples. Baseline values are means over "
                     "objects (paired tests) or over runs (overall test).</p>")
    else:
        parts.append("<p>No test: the campaign has no baseline condition <code>none</code> and a meta-learning "
                     "condition to compare.</p>")

    parts.append("<h2>Reduced bounds used (like the paper's Table II)</h2>")
    b_rows, classes = [], []
    d = data.default_bounds
    for lab, b, u in bounds_rows(data):
        cells = []
        for p in PARAM_NAMES:
            lo, hi = b[p]
            ch = u is not None and (abs(lo - d[p][0]) > 1e-9 or abs(hi - d[p][1]) > 1e-9)
            cells.append(f"<span class='changed'>{lo:.1f}:{hi:.1f}</span>" if ch else f"{lo:.1f}:{hi:.1f}")
        used = "-" if u is None else _e(f"{', '.join(u.targets)} ({len(u.run_ids)} run{'s' if len(u.run_ids) != 1 else ''})")
        nn = "-" if u is None or u.n_total is None else f"{u.n_total} / {u.n_best}"
        b_rows.append([_e(lab), used, *cells, nn])
        classes.append("")
    parts.append(_table(["object", "used by", *PARAM_NAMES, "N / n"], b_rows, left=2))
    if not data.bounds_used:
        parts.append("<p>No run of this campaign searched in reduced bounds.</p>")
    else:
        parts.append("<p>Highlighted: bounds the reducer changed. N: scored search iterations of the source "
                     "object used, n: best ones kept (procedural memory).</p>")

    parts.append("<h2>Files</h2><ul>" + "".join(f"<li><a href='{_e(f)}'>{_e(t)}</a></li>" for t, f in files.items())
                 + "</ul></body></html>")
    return "\n".join(parts)
