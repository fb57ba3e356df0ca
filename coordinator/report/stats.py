"""The report's numbers: the results table (paper's Table III) and the tests (scipy.stats).

A run's *final performance* is the mean of its OK final evaluations (%, see
:class:`coordinator.report.data.RunInfo`); every statistic here is over complete runs.

Tests (each meta-learning condition against the baseline ``none``):

- paired **Wilcoxon signed-rank** over target objects on the per-object means, and on the
  per-object worst runs (``scipy.stats.wilcoxon``, exact distribution when there are fewer than
  50 pairs and no ties/zero differences, else the normal approximation); two-sided p and the
  one-sided p for "meta-learning is better";
- the overall test on all runs pooled over objects: **Mann-Whitney U** (= Wilcoxon rank-sum)
  between the baseline's runs and the condition's runs (``scipy.stats.mannwhitneyu``), two-sided
  and one-sided. The runs of the two conditions are independent (different seeds), so a
  rank-sum test, not a signed-rank test, is the right one.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats as sps

from coordinator.report.data import BASELINE, CampaignData, Evaluation, RunInfo
from coordinator.report.lowess import lowess

ALL = "all targets"


@dataclass(frozen=True)
class ResultRow:
    """One row of the results table: final performance (%) over the complete runs of one
    object (or of all targets, ``object_name == ALL``) under one condition."""

    object_name: str
    role: str  # target | known | all
    condition: str
    similar: str  # source object(s) the runs used, "" for none
    n_runs: int  # complete runs
    n_incomplete: int
    mean: float
    sd: float  # sample sd (ddof 1); nan with one run
    median: float
    worst: float
    best: float
    q1: float
    q3: float

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def _summary(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    nan = float("nan")
    if a.size == 0:
        return dict(mean=nan, sd=nan, median=nan, worst=nan, best=nan, q1=nan, q3=nan)
    return dict(mean=float(a.mean()), sd=float(a.std(ddof=1)) if a.size > 1 else nan,
                median=float(np.median(a)), worst=float(a.min()), best=float(a.max()),
                q1=float(np.percentile(a, 25)), q3=float(np.percentile(a, 75)))


def _row(obj: str, role: str, cond: str, runs: list[RunInfo]) -> ResultRow:
    done = [r for r in runs if r.complete]
    sims = sorted({r.similar_object for r in runs if r.similar_object})
    similar = ", ".join(sims) if len(sims) <= 2 else f"{len(sims)} source objects"
    return ResultRow(object_name=obj, role=role, condition=cond, similar=similar, n_runs=len(done),
                     n_incomplete=len(runs) - len(done),
                     **_summary([r.final_mean for r in done if r.final_mean is not None]))


def results_table(data: CampaignData) -> list[ResultRow]:
    """Rows per target object x condition, then all targets per condition, then known objects."""
    rows = []
    for obj in data.targets:
        for cond in data.conditions:
            runs = [r for r in data.runs if r.role == "target" and r.object_name == obj and r.condition == cond]
            if runs:
                rows.append(_row(obj, "target", cond, runs))
    for cond in data.conditions:
        runs = [r for r in data.runs if r.role == "target" and r.condition == cond]
        rows.append(_row(ALL, "all", cond, runs))
    for obj in data.known:
        for cond in sorted({r.condition for r in data.runs if r.object_name == obj and r.role == "known"}):
            rows.append(_row(obj, "known", cond, [r for r in data.runs if r.object_name == obj
                                                  and r.role == "known" and r.condition == cond]))
    return rows


@dataclass(frozen=True)
class IterationRow:
    """Scores (%) of one iteration over all target runs of one condition (Fig. 5's band/curve).

    ``iteration`` is 1-based (the evaluation number in the run); ``loess`` the LOWESS curve
    (span :data:`LOESS_SPAN`, fitted to every evaluation of the condition) at that iteration."""

    condition: str
    iteration: int
    phase: str
    n: int
    mean: float
    sd: float
    loess: float

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


LOESS_SPAN = 0.75


def target_evaluations(data: CampaignData) -> list[Evaluation]:
    """Scored evaluations of target runs under the campaign's conditions."""
    target = {r.run_id for r in data.runs if r.role == "target"}
    return [e for e in data.evaluations if e.run_id in target and e.condition in data.conditions]


def iteration_table(data: CampaignData) -> list[IterationRow]:
    """Per condition and iteration: count, mean, sd (ddof 1, 0 with one run) and LOWESS value."""
    rows = []
    evs = target_evaluations(data)
    for cond in data.conditions:
        ce = [e for e in evs if e.condition == cond]
        if not ce:
            continue
        x = np.array([e.iteration + 1 for e in ce], dtype=float)
        y = np.array([e.score for e in ce])
        its = np.unique(x)
        sm = lowess(x, y, frac=LOESS_SPAN, xout=its) if x.size >= 2 else np.full(its.shape, y.mean())
        for i, s in zip(its, sm):
            yi = y[x == i]
            phase = next(e.phase for e in ce if e.iteration + 1 == i)
            rows.append(IterationRow(cond, int(i), phase, int(yi.size), float(yi.mean()),
                                     float(yi.std(ddof=1)) if yi.size > 1 else 0.0, float(s)))
    return rows


@dataclass(frozen=True)
class StatTest:
    """One statistical test of a meta-learning condition against the baseline."""

    name: str  # e.g. "paired Wilcoxon signed-rank, per-object means"
    condition: str
    baseline: str
    n: int  # pairs (objects) or total runs
    statistic: float
    p_two_sided: float
    p_greater: float  # one-sided: the condition is better than the baseline
    baseline_value: float  # mean over objects / over runs
    condition_value: float
    note: str = ""

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def _wilcoxon(name: str, cond: str, base: list[float], other: list[float]) -> StatTest:
    n = len(base)
    bm = float(np.mean(base)) if n else float("nan")
    om = float(np.mean(other)) if n else float("nan")
    nan = float("nan")
    d = np.asarray(other) - np.asarray(base)
    if n == 0:
        return StatTest(name, cond, BASELINE, 0, nan, nan, nan, bm, om, "no object has complete runs in both conditions")
    if not np.any(d != 0):
        return StatTest(name, cond, BASELINE, n, nan, nan, nan, bm, om, "all paired differences are zero")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # small-sample / ties warnings: the note says which method
        two = sps.wilcoxon(other, base, alternative="two-sided")
        one = sps.wilcoxon(other, base, alternative="greater")
    exact = False
    if n < 50 and np.all(d != 0):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            exact = float(sps.wilcoxon(other, base, method="exact").pvalue) == float(two.pvalue)
    note = f"{'exact' if exact else 'normal approximation'}; {int((d > 0).sum())} of {n} objects better"
    return StatTest(name, cond, BASELINE, n, float(two.statistic), float(two.pvalue), float(one.pvalue), bm, om, note)


def significance_tests(data: CampaignData) -> list[StatTest]:
    """The paper's tests for every meta-learning condition against ``none`` (see module doc)."""
    out: list[StatTest] = []
    if BASELINE not in data.conditions:
        return out
    done = data.target_runs(complete_only=True)

    def per_obj(cond: str, how: str) -> dict[str, float]:
        vals: dict[str, list[float]] = {}
        for r in done:
            if r.condition == cond and r.final_mean is not None:
                vals.setdefault(r.object_name, []).append(r.final_mean)
        return {k: (float(np.mean(v)) if how == "mean" else float(np.min(v))) for k, v in vals.items()}

    for cond in data.conditions:
        if cond == BASELINE:
            continue
        for how, label in (("mean", "per-object means"), ("worst", "per-object worst runs")):
            b, o = per_obj(BASELINE, how), per_obj(cond, how)
            objs = [t for t in data.targets if t in b and t in o]
            out.append(_wilcoxon(f"paired Wilcoxon signed-rank, {label}", cond,
                                 [b[t] for t in objs], [o[t] for t in objs]))
        base_runs = [r.final_mean for r in done if r.condition == BASELINE and r.final_mean is not None]
        cond_runs = [r.final_mean for r in done if r.condition == cond and r.final_mean is not None]
        name = "Mann-Whitney U (Wilcoxon rank-sum), all runs"
        n = len(base_runs) + len(cond_runs)
        nan = float("nan")
        if not base_runs or not cond_runs:
            out.append(StatTest(name, cond, BASELINE, n, nan, nan, nan, nan, nan, "a condition has no complete run"))
            continue
        two = sps.mannwhitneyu(cond_runs, base_runs, alternative="two-sided")
        one = sps.mannwhitneyu(cond_runs, base_runs, alternative="greater")
        out.append(StatTest(name, cond, BASELINE, n, float(two.statistic), float(two.pvalue), float(one.pvalue),
                              float(np.mean(base_runs)), float(np.mean(cond_runs)),
                              f"{len(base_runs)} vs {len(cond_runs)} runs; U of the condition's runs"))
    return out


def fmt(v: float, nd: int = 1) -> str:
    """A number for a table; '-' for nan/None."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.{nd}f}"


def fmt_p(p: float) -> str:
    if p is None or math.isnan(p):
        return "-"
    return f"{p:.3g}" if p >= 1e-4 else f"{p:.1e}"
