"""The report's figures (PNG), drawn with matplotlib's Agg canvas (no pyplot, no global state).

- :func:`iterations_figure` — per-iteration performance over all target runs, one panel per
  condition: every evaluation as a point, mean ± sd band over runs, LOESS smoothing, the
  initial-design / infill / final boundaries marked (the paper's Fig. 5), and a last panel
  comparing the conditions' LOESS curves;
- :func:`final_boxplot` — final performance per condition, one dot per run (Fig. 6);
- :func:`paired_means_figure` — per-object mean final performance under each condition,
  baseline and meta-learning joined per object (Fig. 7).

Each function returns the path written, or raises :class:`shared.errors.ReportError` saying why
the figure cannot be drawn (no data). All scores are success rates in %.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from coordinator.report.data import BASELINE, CampaignData
from coordinator.report.lowess import lowess
from coordinator.report.stats import LOESS_SPAN, iteration_table, target_evaluations
from shared.errors import ReportError

DPI = 110
_PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"]
_MARKERS = ["o", "s", "^", "D", "v", "P", "X", "*", "<", ">"]

CONDITION_LABELS = {
    "none": "none: default bounds (no meta-learning)",
    "bounds": "bounds: reduced bounds of the similar object",
    "seed": "seed: similar object's best parameters in the initial design",
    "bounds+seed": "bounds+seed",
    "box": "box: bounding box of the k most similar",
    "extend": "extend: reduced bounds with extension",
    "transfer": "transfer: trust-weighted ensemble of the similar objects' runs",
}


def condition_color(data: CampaignData, cond: str) -> str:
    return _PALETTE[data.conditions.index(cond) % len(_PALETTE)] if cond in data.conditions else "#333333"


def label(cond: str) -> str:
    return CONDITION_LABELS.get(cond, cond)


def _n(k: int, word: str) -> str:
    return f"{k} {word}" + ("" if k == 1 else "s")


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)  # the Agg canvas, explicitly: no pyplot, no global backend switch
    fig.savefig(path, dpi=DPI)
    return path


def iterations_figure(data: CampaignData, path: Path, seed: int = 0) -> Path:
    """Fig. 5: score of every evaluation of every target run against its iteration number."""
    evs = target_evaluations(data)
    if not evs:
        raise ReportError("no scored evaluation of a target run: nothing to draw per iteration")
    rng = np.random.default_rng(seed)  # jitter of the points only
    table = iteration_table(data)
    conds = [c for c in data.conditions if any(e.condition == c for e in evs)]
    n_panels = len(conds) + (1 if len(conds) > 1 else 0)
    fig = Figure(figsize=(5.2 * n_panels, 4.8), layout="constrained")
    axes = fig.subplots(1, n_panels, sharey=True, squeeze=False)[0]
    b1 = data.n_init + 0.5
    b2 = data.n_init + data.n_infill + 0.5
    xmax = max(e.iteration for e in evs) + 1
    curves = {}
    for ax, cond in zip(axes, conds):
        ce = [e for e in evs if e.condition == cond]
        x = np.array([e.iteration + 1 for e in ce], dtype=float)
        y = np.array([e.score for e in ce])
        col = condition_color(data, cond)
        ax.scatter(x + rng.uniform(-0.25, 0.25, x.size), y, s=10, alpha=0.35, color=col, linewidths=0)
        rows = [r for r in table if r.condition == cond]
        its = np.array([r.iteration for r in rows], dtype=float)
        mean = np.array([r.mean for r in rows])
        sd = np.array([r.sd for r in rows])
        ax.fill_between(its, mean - sd, mean + sd, color=col, alpha=0.18)
        ax.plot(its, mean, color=col, lw=1.0, alpha=0.8)
        grid = np.linspace(its.min(), its.max(), 200)
        smooth = lowess(x, y, frac=LOESS_SPAN, xout=grid) if x.size >= 2 else np.full_like(grid, y.mean())
        curves[cond] = (grid, smooth)
        ax.plot(grid, smooth, color="black", lw=2.2)
        n_runs = len({e.run_id for e in ce})
        n_obj = len({e.object_name for e in ce})
        ax.set_title(f"{label(cond)}\n{_n(n_runs, 'run')}, {_n(n_obj, 'object')}", fontsize=10)
    if len(conds) > 1:
        ax = axes[-1]
        for cond in conds:
            g, s = curves[cond]
            ax.plot(g, s, lw=2.5, color=condition_color(data, cond))
        ax.set_title("comparison of the conditions\n(LOESS curves)", fontsize=10)
    for ax in axes:
        ax.axvline(b1, color="#555555", ls="--", lw=1.2)
        ax.axvline(b2, color="#555555", ls=":", lw=1.2)
        ymin, ymax = -4, 112
        ax.set_ylim(ymin, ymax)
        ax.set_xlim(0.3, xmax + 0.7)
        for x0, x1, txt in ((0.5, b1, "initial\ndesign"), (b1, b2, "infill (EQI)"), (b2, xmax + 0.5, "final")):
            if x1 > x0:
                ax.text((x0 + x1) / 2, 106, txt, ha="center", va="center", fontsize=8, color="#333333")
        ax.set_xlabel("iteration (evaluation number in the run)")
        ax.grid(alpha=0.3)
    handles = [Line2D([], [], ls="", marker="o", ms=4, color="#777777", alpha=0.6, label="one evaluation (one run)"),
               Patch(color="#777777", alpha=0.25, label="mean ± sd over runs, per iteration"),
               Line2D([], [], color="black", lw=2.2, label=f"LOESS smoothing (span {LOESS_SPAN})")]
    if len(conds) > 1:
        handles += [Line2D([], [], color=condition_color(data, c), lw=2.5, label=f"LOESS of {c} (last panel)")
                    for c in conds]
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8.5, frameon=False)
    axes[0].set_ylabel("grasp success of the evaluation (%)")
    fig.suptitle(f"Per-iteration performance over all runs, by condition — campaign {data.name}  "
                 f"(dashed: initial design → infill; dotted: → final evaluations)", fontsize=11)
    return _save(fig, path)


def final_boxplot(data: CampaignData, path: Path, seed: int = 0) -> Path:
    """Fig. 6: boxplot of the final performance of every complete target run, per condition."""
    runs = data.target_runs(complete_only=True)
    conds = [c for c in data.conditions if any(r.condition == c for r in runs)]
    if not conds:
        raise ReportError("no target run has final evaluations: no final-performance boxplot")
    rng = np.random.default_rng(seed)
    fig = Figure(figsize=(max(5.5, 2.4 * len(conds) + 3.2), 5.0), layout="constrained")
    ax = fig.subplots()
    vals = [[r.final_mean for r in runs if r.condition == c] for c in conds]
    bp = ax.boxplot(vals, positions=range(len(conds)), widths=0.5, showfliers=False, patch_artist=True,
                    medianprops={"color": "black", "lw": 2})
    for patch, c in zip(bp["boxes"], conds):
        patch.set_facecolor(condition_color(data, c))
        patch.set_alpha(0.35)
    labelled: set[str] = set()
    for j, obj in enumerate(data.targets):
        for i, c in enumerate(conds):
            ys = [r.final_mean for r in runs if r.condition == c and r.object_name == obj]
            if ys:
                ax.scatter(i + rng.uniform(-0.18, 0.18, len(ys)), ys, s=28, marker=_MARKERS[j % len(_MARKERS)],
                           color=_PALETTE[(j + 2) % len(_PALETTE)], edgecolors="black", linewidths=0.4,
                           zorder=3, label=None if obj in labelled else obj)
                labelled.add(obj)
    means = [float(np.mean(v)) for v in vals]
    ax.scatter(range(len(conds)), means, marker="D", s=60, color="white", edgecolors="black", zorder=4,
               label="mean over runs")
    ax.set_xticks(range(len(conds)))
    ax.set_xticklabels([f"{c}\n(n = {_n(len(v), 'run')})" for c, v in zip(conds, vals)])
    ax.set_xlabel("condition")
    ax.set_ylabel("final performance of a run (%)\n(mean success of its final evaluations)")
    lo = min(min(v) for v in vals)
    ax.set_ylim(max(-3, lo - 10), 103)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(title="one dot per run; object", fontsize=8, title_fontsize=8, loc="center left",
              bbox_to_anchor=(1.01, 0.5))
    ax.set_title(f"Final performance per condition — campaign {data.name}", fontsize=11)
    return _save(fig, path)


def paired_means_figure(data: CampaignData, path: Path) -> Path:
    """Fig. 7: per target object, the mean (± sd) final performance under each condition,
    the baseline and each meta-learning condition joined by a line."""
    runs = data.target_runs(complete_only=True)
    conds = [c for c in data.conditions if any(r.condition == c for r in runs)]
    objs = [o for o in data.targets if any(r.object_name == o for r in runs)]
    if not objs:
        raise ReportError("no target run has final evaluations: no per-object comparison")
    fig = Figure(figsize=(max(6.0, 1.25 * len(objs) + 3.5), 5.0), layout="constrained")
    ax = fig.subplots()
    width = 0.5
    offs = {c: (i - (len(conds) - 1) / 2) * width / max(1, len(conds) - 1) if len(conds) > 1 else 0.0
            for i, c in enumerate(conds)}
    stats: dict[tuple[str, str], tuple[float, float]] = {}
    for o in objs:
        for c in conds:
            v = [r.final_mean for r in runs if r.object_name == o and r.condition == c]
            if v:
                stats[o, c] = (float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else 0.0)
    for i, o in enumerate(objs):
        if BASELINE in conds and (o, BASELINE) in stats:
            for c in conds:
                if c != BASELINE and (o, c) in stats:
                    ax.plot([i + offs[BASELINE], i + offs[c]], [stats[o, BASELINE][0], stats[o, c][0]],
                            color="#888888", lw=1.2, zorder=1)
                    d = stats[o, c][0] - stats[o, BASELINE][0]
                    ax.text(i + offs[c], min(101, stats[o, c][0] + stats[o, c][1] + 2), f"{d:+.1f}",
                            ha="center", fontsize=8, color="green" if d > 0 else ("red" if d < 0 else "#555555"))
    for j, c in enumerate(conds):
        xs = [i + offs[c] for i, o in enumerate(objs) if (o, c) in stats]
        ms = [stats[o, c][0] for o in objs if (o, c) in stats]
        sds = [stats[o, c][1] for o in objs if (o, c) in stats]
        ax.errorbar(xs, ms, yerr=sds, fmt=_MARKERS[j % len(_MARKERS)], ms=8, capsize=3,
                    color=condition_color(data, c), label=label(c), zorder=3)
    ax.set_xticks(range(len(objs)))
    ax.set_xticklabels(objs, rotation=20 if len(objs) > 4 else 0, ha="right" if len(objs) > 4 else "center")
    ax.set_xlabel("target object")
    ax.set_ylabel("mean final performance over runs (%)\n(error bar: ± sd over runs)")
    lo = min(m - s for m, s in stats.values())
    ax.set_ylim(max(-3, lo - 8), 106)
    ax.grid(axis="y", alpha=0.3)
    ax.set_xlim(-0.6, len(objs) - 0.4)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=min(3, len(conds)), fontsize=8.5,
               frameon=False)
    what = "without vs with meta-learning" if BASELINE in conds and len(conds) > 1 else "per condition"
    ax.set_title(f"Per-object mean final performance, {what}\n(number: gain over the baseline, points of %)"
                 f" — campaign {data.name}", fontsize=10.5)
    return _save(fig, path)
