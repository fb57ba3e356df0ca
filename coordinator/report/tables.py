"""The report's tables as Markdown and CSV text (results = Table III, bounds = Table II, tests).

CSV files carry full-precision numbers (``repr`` of the float; empty for nan) so they can be
checked against SQL; Markdown rounds to 1 decimal (%, bounds) or 3 significant digits (p).
"""

from __future__ import annotations

import csv
import io
import math

from coordinator.report.data import BoundsUsed, CampaignData
from coordinator.report.stats import IterationRow, ResultRow, StatTest, fmt, fmt_p
from memory.records import PARAM_NAMES, Bounds


def _num(v: object) -> object:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return "" if v is None else v


def _csv(header: list[str], rows: list[list[object]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([_num(v) for v in r])
    return buf.getvalue()


def _md(header: list[str], rows: list[list[str]], align: list[str] | None = None) -> str:
    align = align or ["---"] * len(header)
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


RESULT_FIELDS = ["object_name", "role", "condition", "similar", "n_runs", "n_incomplete",
                 "mean", "sd", "median", "worst", "best", "q1", "q3"]


def results_csv(rows: list[ResultRow]) -> str:
    return _csv(RESULT_FIELDS, [[getattr(r, f) for f in RESULT_FIELDS] for r in rows])


def results_md(rows: list[ResultRow]) -> str:
    header = ["object", "role", "condition", "similar object", "runs", "mean ± sd (%)", "median (%)",
              "worst run (%)", "best run (%)", "Q1 (%)", "Q3 (%)"]
    body = []
    for r in rows:
        runs = f"{r.n_runs}" + (f" (+{r.n_incomplete} incomplete)" if r.n_incomplete else "")
        body.append([f"**{r.object_name}**" if r.role == "all" else r.object_name, r.role, r.condition,
                     r.similar or "-", runs, f"{fmt(r.mean)} ± {fmt(r.sd)}", fmt(r.median), fmt(r.worst),
                     fmt(r.best), fmt(r.q1), fmt(r.q3)])
    return _md(header, body, ["---"] * 4 + ["--:"] * 7)


def _b(lo: float, hi: float) -> str:
    return f"{lo:.1f}:{hi:.1f}"


def bounds_rows(data: CampaignData) -> list[tuple[str, Bounds, BoundsUsed | None]]:
    """``(label, bounds, used)``: the default bounds first, then every source object's."""
    return [("default", data.default_bounds, None)] + [(u.source, u.bounds, u) for u in data.bounds_used]


def bounds_csv(data: CampaignData) -> str:
    header = ["object", "role", "targets", "n_runs", "bounds_id", "method", "n_total", "n_best"]
    header += [f"{p}_{s}" for p in PARAM_NAMES for s in ("lo", "hi")]
    rows = []
    for label, b, u in bounds_rows(data):
        meta = (["default", "", "", "", "", "", ""] if u is None else
                ["source", " ".join(u.targets), len(u.run_ids), u.bounds_id, u.method, u.n_total, u.n_best])
        rows.append([label, *meta, *[x for p in PARAM_NAMES for x in b.get(p, (math.nan, math.nan))]])
    return _csv(header, rows)


def bounds_md(data: CampaignData) -> str:
    header = ["object", "used by", *PARAM_NAMES, "N", "n"]
    body = []
    d = data.default_bounds
    for label, b, u in bounds_rows(data):
        cells = []
        for p in PARAM_NAMES:
            lo, hi = b.get(p, (math.nan, math.nan))
            s = _b(lo, hi)
            changed = u is not None and p in d and (abs(lo - d[p][0]) > 1e-9 or abs(hi - d[p][1]) > 1e-9)
            cells.append(f"**{s}**" if changed else s)
        used = "-" if u is None else f"{', '.join(u.targets)} ({len(u.run_ids)} run{'s' if len(u.run_ids) != 1 else ''})"
        n_total = "-" if u is None or u.n_total is None else str(u.n_total)
        n_best = "-" if u is None or u.n_best is None else str(u.n_best)
        body.append([label, used, *cells, n_total, n_best])
    return _md(header, body)


TEST_FIELDS = ["name", "condition", "baseline", "n", "statistic", "p_two_sided", "p_greater",
               "baseline_value", "condition_value", "note"]


def tests_csv(results: list[StatTest]) -> str:
    return _csv(TEST_FIELDS, [[getattr(t, f) for f in TEST_FIELDS] for t in results])


def tests_md(results: list[StatTest]) -> str:
    header = ["test", "condition vs baseline", "n", "baseline (%)", "condition (%)", "statistic",
              "p (two-sided)", "p (one-sided, better)", "note"]
    body = [[t.name, f"{t.condition} vs {t.baseline}", str(t.n), fmt(t.baseline_value), fmt(t.condition_value),
             fmt(t.statistic, 1), fmt_p(t.p_two_sided), fmt_p(t.p_greater), t.note] for t in results]
    return _md(header, body)


ITERATION_FIELDS = ["condition", "iteration", "phase", "n", "mean", "sd", "loess"]


def iterations_csv(rows: list[IterationRow]) -> str:
    return _csv(ITERATION_FIELDS, [[getattr(r, f) for f in ITERATION_FIELDS] for r in rows])
