"""Why does meta-learning by bounds reduction help (or not) in our simulator?

Reads a finished campaign with known objects (condition ``none``) and target objects under
``none`` and ``bounds`` (e.g. ``examples/paper.yaml``) from its DuckDB memory and measures, per
(target, source) pair, without any simulation:

1. **containment**: what fraction of the target's good points (its best search iterations and
   its runs' final points, from its own ``none`` runs) lie inside the source's reduced box, per
   parameter (which cut excludes them); the "oracle" box (the same reducer on the target's own
   ``none`` runs) and the IoU per parameter of source box vs oracle box; box volume fractions;
2. **reducer input reliability**: the source's bounds from each of its runs alone, their IoU;
   the same reducer on the source's iterations with the scores *shuffled* (how many parameters
   it cuts when the scores carry no information: what the cuts owe to where BO sampled); the
   target's *own* 2-run boxes (every pair of its ``none`` runs: N = 60 like a 2-run source) and
   how much of its good region they keep;
3. **landscape transfer**: the initial-design (maximin LHS) scores of the target inside the
   source box vs in the default box (the ``bounds`` vs ``none`` runs: same 15 attempts), and,
   from ``benchmarks/results/sim_landscape.jsonl`` (100 uniform random sets on every object,
   reduced settings), the target's mean score on the sets inside vs outside the source box, and
   the pair's Spearman ρ;
4. the gain per pair next to these measures (Spearman over the pairs).

With ``--extra DB:CAMPAIGN`` (a campaign giving some sources more known runs, e.g.
``benchmarks/meta_sources6.yaml``) it also reduces those sources' bounds from all their runs and
from every pair of them, and measures containment of the target's good region (from the main
DB) again, plus the target runs of that campaign.

    python benchmarks/meta_analysis.py --db /tmp/meta2/paper_run1.duckdb --campaign paper-8bfb1f \
        [--extra /tmp/meta2/exp/sources6.duckdb:meta-sources6-059ffe] [--out FILE.md]

Prints Markdown tables (and writes them to ``--out``). Library code used: the product's reducer
(``coordinator.meta.bounds.reduce_bounds``) with the product's seeds
(``coordinator.meta.conditions.reduction_seed``), so the source boxes recomputed here equal the
stored ones (checked) — for memories written since the seed derives from the runs' seeds
(2026-12-21); the reducer of earlier memories was seeded from the run ids.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from itertools import combinations
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coordinator.meta.bounds import BoundsReduction, RunConsensus, consensus_bounds, reduce_bounds  # noqa: E402
from coordinator.meta.conditions import reduction_seed  # noqa: E402
from shared.space import DEFAULT_SPACE  # noqa: E402

NAMES = DEFAULT_SPACE.names
LO, HI = DEFAULT_SPACE.lower, DEFAULT_SPACE.upper
TOP_K = 21  # the target's good region: its best 21 search iterations (= the source's n at N = 60)
LANDSCAPE = Path(__file__).resolve().parent / "results" / "sim_landscape.jsonl"
LANDSCAPE_PARAM_SEED = 2026  # benchmarks/sim_landscape.py --param-seed default


# ---------------------------------------------------------------- data
class Campaign:
    """Search iterations and final results of one campaign, read once from its DB."""

    def __init__(self, db: str, campaign: str) -> None:
        self.campaign_id = campaign
        self.db = db
        con = duckdb.connect(db, read_only=True)
        try:
            cfg = con.execute("SELECT config FROM campaigns WHERE campaign_id = ?", [campaign]).fetchone()
            if cfg is None:
                raise SystemExit(f"campaign {campaign!r} is not in {db}")
            conf = json.loads(cfg[0])
            self.config = conf.get("campaign", conf)  # stored as {"campaign": ..., "format", "text"}
            runs = con.execute(
                "SELECT run_id, object_name, condition, bounds, similar_object, seed FROM runs "
                "WHERE campaign_id = ? AND status = 'done' ORDER BY run_id", [campaign]).fetchall()
            self.runs = {r[0]: {"object": r[1], "condition": r[2],
                                "bounds": json.loads(r[3]) if r[3] else None, "source": r[4], "seed": r[5]}
                         for r in runs}
            cols = ", ".join(NAMES)
            it = con.execute(
                f"SELECT run_id, iteration, phase, score, {cols} FROM search_iterations "
                "WHERE campaign_id = ? ORDER BY run_id, iteration, attempt_id", [campaign]).fetchall()
            self.iters: dict[str, dict[str, Any]] = {}
            for r in it:
                d = self.iters.setdefault(r[0], {"phase": [], "score": [], "x": []})
                d["phase"].append(r[2])
                d["score"].append(float(r[3]))
                d["x"].append([float(v) for v in r[4:]])
            for d in self.iters.values():
                d["score"] = np.array(d["score"])
                d["x"] = np.array(d["x"])
            fin = con.execute(
                f"SELECT run_id, final_mean, {cols} FROM final_scores WHERE campaign_id = ?", [campaign]).fetchall()
            self.final = {r[0]: (float(r[1]), np.array([float(v) for v in r[2:]])) for r in fin}
            stored = con.execute(
                "SELECT object_name, bounds, source_runs FROM reduced_bounds WHERE method = 'paper' "
                "ORDER BY bounds_id").fetchall()
            self.stored_bounds = {r[0]: (json.loads(r[1]), sorted(r[2])) for r in stored}
        finally:
            con.close()

    def reduction_seed(self, runs: Sequence[str]) -> int:
        """The product's reducer seed for these runs (from their objects and seeds)."""
        from types import SimpleNamespace

        return reduction_seed([SimpleNamespace(object_name=self.runs[r]["object"], seed=self.runs[r]["seed"]) for r in runs])

    def run_ids(self, obj: str, condition: str) -> list[str]:
        return [r for r, v in self.runs.items() if v["object"] == obj and v["condition"] == condition]

    def xy(self, runs: Sequence[str], phase: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        xs, ys = [], []
        for r in runs:
            d = self.iters.get(r)
            if d is None:
                continue
            m = np.ones(len(d["score"]), bool) if phase is None else np.array([p == phase for p in d["phase"]])
            xs.append(d["x"][m])
            ys.append(d["score"][m])
        return np.concatenate(xs), np.concatenate(ys)


# ---------------------------------------------------------------- box helpers
def reduce(c: Campaign, runs: Sequence[str], *, scores: np.ndarray | None = None,
           rng: int | np.random.Generator | None = None, reference: str = "uniform") -> BoundsReduction:
    """The paper's reducer on ``runs`` (default bounds), seeded as the product seeds it;
    ``reference="sample"``: the permutation-calibrated uniformity test (option of the reducer)."""
    x, y = c.xy(runs)
    if scores is None:  # the product's input order: by content (score, then p1..p9), not by run id
        order = np.lexsort(tuple(x[:, k] for k in reversed(range(x.shape[1]))) + (y,))
        x, y = x[order], y[order]
    return reduce_bounds(DEFAULT_SPACE.to_unit(x), y if scores is None else scores, DEFAULT_SPACE,
                         rng=c.reduction_seed(runs) if rng is None else rng, source_runs=runs,
                         uniformity_reference=reference)


def consensus(c: Campaign, runs: Sequence[str]) -> np.ndarray:
    """(9, 2) run-consensus box: the hull of the per-run reductions (one generator seeded with
    ``reduction_seed(runs)``, runs ordered by their data), as ``reduce_bounds_per_run_for_object`` does."""
    def data_key(r: str) -> list[tuple[float, ...]]:
        x, y = c.xy([r])
        return sorted((float(s), *map(float, row)) for s, row in zip(y, x))

    gen = np.random.default_rng(c.reduction_seed(runs))
    return box_of(consensus_bounds([reduce(c, [r], rng=gen) for r in sorted(runs, key=data_key)]))


def box_of(red: BoundsReduction | RunConsensus) -> np.ndarray:
    """(9, 2) box in raw units."""
    return np.array([red.space[n].lo for n in NAMES] + [red.space[n].hi for n in NAMES]).reshape(2, -1).T


def inside(x: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(M, 9) bool: coordinate inside the box's interval (1e-9 of the width tolerance)."""
    tol = 1e-9 * (HI - LO)
    return (x >= box[:, 0] - tol) & (x <= box[:, 1] + tol)


def unit_box(box: np.ndarray) -> np.ndarray:
    return (box - LO[:, None]) / (HI - LO)[:, None]


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-parameter IoU of two (9, 2) boxes."""
    ua, ub = unit_box(a), unit_box(b)
    inter = np.clip(np.minimum(ua[:, 1], ub[:, 1]) - np.maximum(ua[:, 0], ub[:, 0]), 0, None)
    union = (ua[:, 1] - ua[:, 0]) + (ub[:, 1] - ub[:, 0]) - inter
    return inter / union


def volume(box: np.ndarray) -> float:
    u = unit_box(box)
    return float(np.prod(u[:, 1] - u[:, 0]))


def good_points(c: Campaign, obj: str, k: int = TOP_K) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The target's good region from its own ``none`` runs: its k best search iterations (raw,
    (k, 9)), their scores, and each run's final point ((runs, 9))."""
    runs = c.run_ids(obj, "none")
    x, y = c.xy(runs)
    order = np.argsort(-y, kind="stable")[:k]
    fin = np.array([c.final[r][1] for r in runs if r in c.final])
    return x[order], y[order], fin


def fmt(v: float, d: int = 2) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{d}f}"


def pct(v: float) -> str:
    return f"{100 * v:.0f} %"


def md_table(head: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(v) for v in r) + " |" for r in rows]
    return "\n".join(out)


def spearman(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    r = stats.spearmanr(a, b)
    return float(r.statistic), float(r.pvalue)


# ---------------------------------------------------------------- landscape
def landscape_scores() -> dict[str, np.ndarray] | None:
    """object -> (100,) scores of the random sets r0..r99 of sim_landscape.jsonl (NaN if failed)."""
    if not LANDSCAPE.exists():
        return None
    by: dict[str, dict[int, float]] = {}
    for line in LANDSCAPE.read_text().splitlines():
        r = json.loads(line)
        if not r["tag"].startswith("r"):
            continue
        s = r["score"] if r["status"] == "ok" and r["score"] is not None else math.nan
        by.setdefault(r["object"], {})[int(r["tag"][1:])] = s
    k = max(len(v) for v in by.values())
    return {o: np.array([v.get(i, math.nan) for i in range(k)]) for o, v in by.items()}


def landscape_sets(k: int) -> np.ndarray:
    """(k, 9) the random sets of benchmarks/sim_landscape.py (same generator, same rounding)."""
    u = np.random.default_rng(LANDSCAPE_PARAM_SEED).random((k, DEFAULT_SPACE.dim))
    return np.round(DEFAULT_SPACE.from_unit(u), 4)


def cut_effect(box: np.ndarray, obj: str, land: dict[str, np.ndarray] | None, others: Sequence[str] = ()) -> float:
    """Summed over the parameters ``box`` cuts: ``obj``'s mean random-set score (landscape) with
    that parameter inside the cut interval minus outside it (points); NaN without landscape data."""
    if land is None or obj not in land:
        return math.nan
    xs = landscape_sets(len(land[obj]))
    ok = np.isfinite(land[obj])
    for o in others:
        ok &= np.isfinite(land[o]) if o in land else ok
    tot = 0.0
    for j in range(len(NAMES)):
        if np.allclose(unit_box(box)[j], [0, 1]):
            continue
        m = inside(xs[:, [j]], box[[j]])[:, 0] & ok
        if m.sum() and (ok & ~m).sum():
            tot += float(np.nanmean(land[obj][m]) - np.nanmean(land[obj][ok & ~m]))
    return tot


# ---------------------------------------------------------------- analysis
def pairs_of(c: Campaign) -> list[tuple[str, str]]:
    src = c.config.get("source", {})
    out = []
    for t in c.config["objects"]:
        s = src.get(t)
        if s is None:  # chosen by similarity: read it from the runs
            s = next((v["source"] for v in c.runs.values() if v["object"] == t and v["source"]), None)
        if s is not None:
            out.append((t, s))
    return out


def analyse(c: Campaign, extras: Sequence[Campaign], n_perm: int) -> str:  # noqa: C901
    out: list[str] = []
    pairs = pairs_of(c)
    land = landscape_scores()
    res: dict[str, dict[str, Any]] = {}

    # ---- 0. boxes, check against the stored ones
    check = []
    for t, s in pairs:
        srun = c.run_ids(s, "none")
        red_s = reduce(c, srun)
        red_o = reduce(c, c.run_ids(t, "none"))
        bs, bo = box_of(red_s), box_of(red_o)
        st = c.stored_bounds.get(s)
        same = st is not None and st[1] == sorted(srun) and all(
            np.allclose(st[0][n], bs[i]) for i, n in enumerate(NAMES))
        used = [v["bounds"] for r, v in c.runs.items() if v["object"] == t and v["condition"] == "bounds"]
        same_used = bool(used) and all(np.allclose(u[n], bs[i]) for u in used for i, n in enumerate(NAMES))
        check.append((s, "yes" if same else "NO", "yes" if same_used else "NO"))
        g, gy, fin = good_points(c, t)
        res[t] = {"source": s, "red_s": red_s, "red_o": red_o, "bs": bs, "bo": bo, "g": g, "gy": gy, "fin": fin,
                  "srun": srun}

    # ---- A. overview
    rows = []
    for t, s in pairs:
        r = res[t]
        none = [c.final[x][0] for x in c.run_ids(t, "none")]
        bnd = [c.final[x][0] for x in c.run_ids(t, "bounds")]
        sfin = [c.final[x][0] for x in r["srun"]]
        _, sy = c.xy(r["srun"])
        top_s = np.sort(sy)[::-1][: r["red_s"].n_best]
        r["gain"] = float(np.mean(bnd) - np.mean(none))
        r["src_final"] = float(np.mean(sfin))
        rows.append((t, s, f"{np.mean(none):.1f}", f"{np.mean(bnd):.1f}", f"{r['gain']:+.1f}",
                     " / ".join(f"{v:.1f}" for v in sfin), f"{r['red_s'].n_total} / {r['red_s'].n_best}",
                     f"{top_s.min():.1f} – {np.median(top_s):.1f}",
                     f"{r['gy'].min():.1f} – {np.median(r['gy']):.1f}",
                     len(r["red_s"].changed), pct(volume(r["bs"])), len(r["red_o"].changed), pct(volume(r["bo"]))))
    out += ["## A. Pairs: gain, source quality, boxes", "",
            md_table(["target", "source", "none (%)", "bounds (%)", "gain", "source runs' finals (%)",
                      "source N / n", "source kept scores min – median (%)",
                      f"target's top-{TOP_K} (none runs) min – median (%)", "params cut (source box)",
                      "source box volume", "params cut (oracle box)", "oracle box volume"], rows), "",
            "Oracle box: the same reducer (α = 0.15) on the target's own 6 `none` runs (N = 180). "
            "Volume: fraction of the default box.", ""]

    # ---- B. containment
    rows = []
    for t, s in pairs:
        r = res[t]
        ins_g, ins_f = inside(r["g"], r["bs"]), inside(r["fin"], r["bs"])
        ins_go = inside(r["g"], r["bo"])
        r["contain_top"] = float(ins_g.all(1).mean())
        r["contain_fin"] = float(ins_f.all(1).mean())
        # which cut excludes the target's good points: fraction outside, per parameter
        outside = 1 - ins_g.mean(0)
        worst = [f"{NAMES[j]} {pct(outside[j])}" for j in np.argsort(-outside) if outside[j] > 0.1][:4]
        rows.append((t, s, pct(r["contain_top"]), f"{int(ins_f.all(1).sum())} of {len(r['fin'])}",
                     pct(float(ins_go.all(1).mean())), ", ".join(worst) or "—",
                     fmt(float(np.mean(iou(r["bs"], r["bo"])))), fmt(float(np.min(iou(r["bs"], r["bo"]))))))
    out += ["## B. Does the source's box contain the target's good region?", "",
            md_table(["target", "source", f"target's top-{TOP_K} inside source box (all 9)",
                      "target's none-run final points inside", f"top-{TOP_K} inside oracle box",
                      f"parameters excluding the top-{TOP_K} (fraction outside)", "IoU source vs oracle (mean of 9)",
                      "IoU min"], rows), ""]
    # per-parameter detail
    out += ["Per parameter (unit scale of the default box; `·` = not cut): source box | oracle box | "
            f"IoU | fraction of the target's top-{TOP_K} inside the source interval", ""]
    head = ["target"] + list(NAMES)
    rows = []
    for t, s in pairs:
        r = res[t]
        us, uo, io = unit_box(r["bs"]), unit_box(r["bo"]), iou(r["bs"], r["bo"])
        ins = inside(r["g"], r["bs"]).mean(0)
        cells = []
        for j in range(len(NAMES)):
            a = "·" if np.allclose(us[j], [0, 1]) else f"{us[j, 0]:.2f}–{us[j, 1]:.2f}"
            b = "·" if np.allclose(uo[j], [0, 1]) else f"{uo[j, 0]:.2f}–{uo[j, 1]:.2f}"
            cells.append(f"{a} \\| {b} \\| {io[j]:.2f} \\| {pct(ins[j])}")
        rows.append([t] + cells)
    out += [md_table(head, rows), ""]

    # ---- C0. noise of one evaluation: the final repeats of one point vs the search scores
    rows = []
    con = duckdb.connect(c.db, read_only=True)
    try:
        reps = con.execute("SELECT object_name, run_id, list(score ORDER BY iteration) FROM episodic "
                           "WHERE campaign_id = ? AND phase = 'final' AND status = 'ok' GROUP BY ALL",
                           [c.campaign_id]).fetchall()
    finally:
        con.close()
    by_obj: dict[str, list[list[float]]] = {}
    for o, _, sc in reps:
        by_obj.setdefault(o, []).append([float(v) for v in sc])
    noise_rows = []
    for t, s in pairs:
        for o, role in ((s, "source"), (t, "target")):
            groups = [g for g in by_obj.get(o, []) if len(g) >= 2]
            if not groups:
                continue
            w = float(np.sqrt(np.mean([np.var(g, ddof=1) for g in groups])))
            _, ys = c.xy(c.run_ids(o, "none"))
            tot = float(np.std(ys, ddof=1))
            rel = max(0.0, 1 - w**2 / tot**2)
            if role == "source":
                res[t]["src_rel"] = rel
            noise_rows.append((o, role, len(groups), f"{w:.1f}", f"{tot:.1f}", f"{rel:.2f}",
                               f"{np.mean([np.mean(g) for g in groups]):.1f}"))
    out += ["## C0. How noisy is one evaluation (15 attempts)?", "",
            md_table(["object", "role", "runs", "sd of the 5 final repeats of one point (pooled, points)",
                      "sd of the search scores (none runs)", "share of the search-score variance that is not repeat noise",
                      "mean final (%)"], noise_rows), "",
            "The reducer ranks iterations by one noisy evaluation each; the last column but one is roughly the "
            "reliability of that ranking (1 − within-point variance / total variance; the within-point sd is "
            "measured at the runs' chosen points, where the success rate is highest, so it is a rough figure).", ""]

    # ---- C. reliability of the reducer's input
    rows = []
    for t, s in pairs:
        r = res[t]
        ra, rb = r["srun"][:2]
        ba, bb = box_of(reduce(c, [ra])), box_of(reduce(c, [rb]))
        x, y = c.xy(r["srun"])
        top = np.argsort(-y, kind="stable")[: r["red_s"].n_best]
        nrun = [int(np.sum(top < len(c.iters[ra]["score"]))), int(np.sum(top >= len(c.iters[ra]["score"])))]
        # each run's best search point, unit distance between them
        bests = [c.iters[q]["x"][int(np.argmax(c.iters[q]["score"]))] for q in (ra, rb)]
        dist = float(np.linalg.norm(DEFAULT_SPACE.to_unit(np.array(bests))[0] - DEFAULT_SPACE.to_unit(np.array(bests))[1]))
        # shuffled-score null
        gen = np.random.default_rng(7)
        cuts = []
        for i in range(n_perm):
            cuts.append(len(reduce(c, r["srun"], scores=gen.permutation(y), rng=1000 + i).changed))
        r["null_cuts"] = float(np.mean(cuts))
        r["ab_iou"] = float(np.mean(iou(ba, bb)))
        rows.append((s, f"{r['src_final']:.1f}", f"{nrun[0]} / {nrun[1]}", fmt(dist),
                     len(r["red_s"].changed), f"{np.mean(cuts):.1f} ({np.min(cuts)}–{np.max(cuts)})",
                     fmt(r["ab_iou"]), pct(float(inside(r["g"], ba).all(1).mean())),
                     pct(float(inside(r["g"], bb).all(1).mean()))))
    out += ["## C. How reliable is the reducer's input (the source's 2 runs)?", "",
            md_table(["source", "mean final (%)", "kept points from run 1 / run 2",
                      "distance between the runs' best points (unit box, max 3)", "params cut (both runs)",
                      f"params cut with shuffled scores (mean over {n_perm}, range)",
                      "IoU run-1 box vs run-2 box (mean of 9)", f"target top-{TOP_K} inside run-1 box",
                      "inside run-2 box"], rows), "",
            "Shuffled scores: the same iterations, scores permuted at random — any cut then reflects only "
            "where BO put its points (infill clusters round each run's incumbent), not which points were good. "
            "Under iid uniform points the expected number of cuts is 9 × 0.15 = 1.35.", ""]

    # target's own 2-run boxes (self-transfer at N = 60)
    rows = []
    for t, s in pairs:
        r = res[t]
        runs = c.run_ids(t, "none")
        cont, cont_fin, ncut, vols, ious = [], [], [], [], []
        for a, b in combinations(runs, 2):
            red = reduce(c, [a, b])
            bx = box_of(red)
            cont.append(float(inside(r["g"], bx).all(1).mean()))
            cont_fin.append(float(inside(r["fin"], bx).all(1).mean()))
            ncut.append(len(red.changed))
            vols.append(volume(bx))
            ious.append(float(np.mean(iou(bx, r["bo"]))))
        r["self_contain"] = float(np.mean(cont))
        rows.append((t, len(cont), f"{np.mean(ncut):.1f}", pct(float(np.median(vols))),
                     f"{pct(float(np.mean(cont)))} ({pct(min(cont))}–{pct(max(cont))})",
                     pct(float(np.mean(cont_fin))), fmt(float(np.mean(ious))),
                     pct(r["contain_top"])))
    out += ["Self-transfer at the source's data size: the reducer on every pair of the target's own `none` "
            "runs (N = 60, n = 21, like a 2-run source), i.e. a *perfectly similar* source with the source's "
            "amount of data:", "",
            md_table(["target", "run pairs", "params cut (mean)", "box volume (median)",
                      f"target's top-{TOP_K} inside (mean, range)", "final points inside (mean)",
                      "IoU with the 6-run oracle box", f"for comparison: top-{TOP_K} inside the real source box"],
                     rows), ""]

    # ---- D. landscape
    rows, bests, cut_rows = [], [], []
    for t, s in pairs:
        r = res[t]
        xn, yn = c.xy(c.run_ids(t, "none"), "initial")
        xb, yb = c.xy(c.run_ids(t, "bounds"), "initial")
        r["init_lift"] = float(yb.mean() - yn.mean())
        inn = inside(xn, r["bs"]).all(1)

        def best_after(cond: str, k: int) -> float:
            return float(np.mean([np.max(c.iters[q]["score"][:k]) for q in c.run_ids(t, cond)]))

        bests.append((t, s, f"{best_after('none', 10):.1f} / {best_after('bounds', 10):.1f}",
                      f"{best_after('none', 30):.1f} / {best_after('bounds', 30):.1f}",
                      f"{np.mean([c.final[q][0] for q in c.run_ids(t, 'none')]):.1f} / "
                      f"{np.mean([c.final[q][0] for q in c.run_ids(t, 'bounds')]):.1f}",
                      f"{r['init_lift']:+.1f}", f"{r['gain']:+.1f}"))
        cells = [t, s, f"{yn.mean():.1f}", f"{yb.mean():.1f}", f"{r['init_lift']:+.1f}",
                 f"{np.mean(yn == 0):.0%} / {np.mean(yb == 0):.0%}",
                 f"{yn[inn].mean():.1f} (n={inn.sum()})" if inn.any() else "— (n=0)"]
        if land is not None and t in land and s in land:
            k = len(land[t])
            xs = landscape_sets(k)
            ok = np.isfinite(land[t]) & np.isfinite(land[s])
            ins_l = inside(xs, r["bs"]).all(1) & ok
            rho = spearman(land[t][ok], land[s][ok])[0]
            r["rho"] = rho
            prof = [np.array([spearman(xs[ok, j], land[o][ok])[0] for j in range(len(NAMES))]) for o in (t, s)]
            r["effect_r"] = float(np.corrcoef(prof[0], prof[1])[0, 1])
            r["land_lift"] = float(np.nanmean(land[t][ins_l]) - np.nanmean(land[t][ok & ~ins_l])) if ins_l.sum() >= 3 else math.nan
            # per cut parameter: target's mean score on sets inside vs outside that interval
            per, eff = [], []
            for j in range(len(NAMES)):
                if np.allclose(unit_box(r["bs"])[j], [0, 1]):
                    continue
                m = inside(xs[:, [j]], r["bs"][[j]])[:, 0] & ok
                if m.sum() and (ok & ~m).sum():
                    eff.append(float(np.nanmean(land[t][m]) - np.nanmean(land[t][ok & ~m])))
                    per.append(f"{NAMES[j]} {eff[-1]:+.0f}")
            r["cut_effect"] = float(np.sum(eff))
            per.append(f"**sum {r['cut_effect']:+.0f}**")
            # the same cuts on the source's own landscape: are they right for the source itself?
            eff_s = []
            for j in range(len(NAMES)):
                if np.allclose(unit_box(r["bs"])[j], [0, 1]):
                    continue
                m = inside(xs[:, [j]], r["bs"][[j]])[:, 0] & ok
                if m.sum() and (ok & ~m).sum():
                    eff_s.append(float(np.nanmean(land[s][m]) - np.nanmean(land[s][ok & ~m])))
            r["cut_effect_src"] = float(np.sum(eff_s))
            # and the oracle's cuts on the target (what a perfectly informed reducer would cut)
            eff_o = []
            for j in range(len(NAMES)):
                if np.allclose(unit_box(r["bo"])[j], [0, 1]):
                    continue
                m = inside(xs[:, [j]], r["bo"][[j]])[:, 0] & ok
                if m.sum() and (ok & ~m).sum():
                    eff_o.append(float(np.nanmean(land[t][m]) - np.nanmean(land[t][ok & ~m])))
            r["cut_effect_oracle"] = float(np.sum(eff_o))
            cut_rows.append((t, s, f"{r['cut_effect_src']:+.0f}", f"{r['cut_effect']:+.0f}",
                             f"{r['cut_effect_oracle']:+.0f}", f"{r['gain']:+.1f}"))
            cells += [fmt(rho), f"{r['effect_r']:+.2f}", f"{np.nanmean(land[t][ins_l]):.1f} / {np.nanmean(land[t][ok & ~ins_l]):.1f} (n={ins_l.sum()})"
                      if ins_l.any() else "—", ", ".join(per)]
        rows.append(cells)
    head = ["target", "source", "initial design, none (%)", "initial design, bounds (%)", "lift",
            "zero-score evaluations none / bounds", "none-run initial points inside the source box: mean (%)"]
    if land is not None:
        head += ["landscape ρ (100 random sets)", "effect-profile r", "target's random-set score inside / outside source box (%)",
                 "per cut parameter: target's random-set score inside − outside that interval (points)"]
    out += ["## D. Is the source's box good for the target (landscape transfer)?", "",
            md_table(head, rows), "",
            "Initial design: the 10 maximin-LHS points of each run (6 runs → 60 per condition), drawn in the "
            "default box (`none`) or in the source's box (`bounds`), same 15 attempts — a direct, "
            "optimiser-free measure of how good the source box is for the target. Landscape columns: "
            "benchmarks/results/sim_landscape.jsonl (6 attempts, heaps of 6; docs/simulator_landscape.md).", "",
            "The source's cuts on both landscapes (benchmarks/results/sim_landscape.jsonl: 100 uniform random sets, "
            "same sets and seeds on every object): for each parameter the box cuts, the object's mean random-set "
            "score with that parameter inside the cut interval minus outside it, summed over the cut parameters "
            "(points). Positive: the cuts move towards what scores well on that object.", "",
            md_table(["target", "source", "source's cuts, on the source", "source's cuts, on the target",
                      "oracle's cuts (target's own 6 runs), on the target", "final gain"], cut_rows), "",
            "Best search score so far (mean over the 6 runs), `none` / `bounds`: the box raises the start; "
            "does the advantage last?", "",
            md_table(["target", "source", "after 10 (initial design)", "after 30 (end of search)",
                      "final (best predicted point, 5 evaluations)", "initial-design mean lift", "final gain"], bests), ""]

    # ---- E. what predicts the gain
    keys = [("contain_top", f"top-{TOP_K} inside source box"), ("init_lift", "initial-design lift"),
            ("src_final", "source's mean final"), ("src_rel", "source's score reliability (C0)"),
            ("ab_iou", "source run-1/run-2 IoU"),
            ("self_contain", "self-transfer containment")]
    if land is not None:
        keys += [("rho", "landscape ρ"), ("effect_r", "effect-profile r"),
                 ("cut_effect", "landscape: summed effect of the source's cuts on the target (D)")]
    gains = [res[t]["gain"] for t, _ in pairs]
    rows = []
    for key, label in keys:
        v = [res[t].get(key, math.nan) for t, _ in pairs]
        if any(math.isnan(x) for x in v):
            continue
        rho, p = spearman(v, gains)
        rows.append((label, fmt(rho), fmt(p, 3)))
    out += ["## E. What goes with the gain (Spearman over the 7 pairs; n = 7, indicative only)", "",
            md_table(["measure", "ρ with gain", "p"], rows), ""]

    # ---- G. the option: uniformity test against the sampled points
    rows, crows = [], []
    for t, s in pairs:
        r = res[t]
        red = reduce(c, r["srun"], reference="sample")
        bx = box_of(red)
        x, y = c.xy(r["srun"])
        gen = np.random.default_rng(7)
        cuts = [len(reduce(c, r["srun"], scores=gen.permutation(y), rng=1000 + i, reference="sample").changed)
                for i in range(n_perm)]
        own = [len(reduce(c, [a, b], reference="sample").changed) for a, b in combinations(c.run_ids(t, "none"), 2)]
        own_cont = [float(inside(r["g"], box_of(reduce(c, [a, b], reference="sample"))).all(1).mean())
                    for a, b in combinations(c.run_ids(t, "none"), 2)]
        oracle = reduce(c, c.run_ids(t, "none"), reference="sample")
        r["sample_contain"] = float(inside(r["g"], bx).all(1).mean())
        cb = consensus(c, r["srun"])
        ncut_c = int(np.sum(~np.all(np.isclose(unit_box(cb), [0, 1]), axis=1)))
        r["cons_box"] = cb
        crows.append((t, s, f"{len(r['red_s'].changed)} → {ncut_c}", f"{pct(volume(r['bs']))} → {pct(volume(cb))}",
                      f"{pct(r['contain_top'])} → {pct(float(inside(r['g'], cb).all(1).mean()))}",
                      f"{int(inside(r['fin'], r['bs']).all(1).sum())} → {int(inside(r['fin'], cb).all(1).sum())} of {len(r['fin'])}"))
        rows.append((t, s, f"{len(r['red_s'].changed)} → {len(red.changed)}", ", ".join(red.changed) or "—",
                     f"{pct(volume(r['bs']))} → {pct(volume(bx))}",
                     f"{pct(r['contain_top'])} → {pct(r['sample_contain'])}",
                     f"{int(inside(r['fin'], bx).all(1).sum())} of {len(r['fin'])}",
                     f"{r['null_cuts']:.1f} → {np.mean(cuts):.1f}",
                     f"{np.mean(own):.1f}, {pct(float(np.mean(own_cont)))}",
                     f"{len(oracle.changed)}, {pct(float(inside(r['g'], box_of(oracle)).all(1).mean()))}"))
    out += ["## G. Option `uniformity_reference=\"sample\"`: DvdM against random subsets of the source's own points", "",
            md_table(["target", "source", "params cut (paper → sample)", "cut with sample reference",
                      "box volume", f"target's top-{TOP_K} inside", "target's final points inside",
                      f"cuts with shuffled scores (mean of {n_perm})",
                      "target's own 2-run boxes: cuts, top-21 inside (mean of 15)",
                      "oracle (6 runs): cuts, top-21 inside"], rows), "",
            "`coordinator.meta.bounds.reduce_bounds(..., uniformity_reference=\"sample\")`: a parameter is cut only "
            "when the best n points are less uniform than n points drawn at random from all N iterations of the "
            "source (permutation p-value), so BO's uneven sampling is not mistaken for a good region.", ""]
    out += ["## H. Option run consensus: the hull of the per-run reduced boxes", "",
            md_table(["target", "source", "params cut (pooled → consensus)", "box volume", f"target's top-{TOP_K} inside",
                      "target's none-run final points inside"], crows), "",
            "`coordinator.meta.bounds.reduce_bounds_per_run_for_object` / `consensus_bounds`: each source run "
            "reduced alone (N = 30, n = 10), box = per-parameter hull, so a parameter is cut only as far as both runs "
            "support it.", ""]

    # ---- F. extra campaigns: more known runs / other boxes for the targets
    for extra in extras:
        out += [f"## F. Extra campaign `{extra.campaign_id}`", ""]
        rows = []
        for t, s in pairs:
            runs6 = extra.run_ids(s, "none")
            if len(runs6) < 2:
                continue
            r = res[t]
            red6 = reduce(extra, runs6)
            b6 = box_of(red6)
            pair_cont, pair_cut = [], []
            for a, b in combinations(runs6, 2):
                red = reduce(extra, [a, b])
                pair_cont.append(float(inside(r["g"], box_of(red)).all(1).mean()))
                pair_cut.append(len(red.changed))
            c6 = consensus(extra, runs6)
            ce = f"{cut_effect(b6, s, land, [t]):+.0f} / {cut_effect(b6, t, land, [s]):+.0f}"
            fins = [extra.final[x][0] for x in runs6 if x in extra.final]
            outside = 1 - inside(r["g"], b6).mean(0)
            worst = [f"{NAMES[j]} {pct(outside[j])}" for j in np.argsort(-outside) if outside[j] > 0.1][:3]
            rows.append((t, s, len(runs6), " / ".join(f"{v:.0f}" for v in fins) + f" (mean {np.mean(fins):.1f})",
                         f"{red6.n_total} / {red6.n_best}", len(red6.changed), pct(volume(b6)),
                         pct(float(inside(r["g"], b6).all(1).mean())), f"{int(inside(r['fin'], b6).all(1).sum())} of {len(r['fin'])}",
                         ", ".join(worst) or "—", fmt(float(np.mean(iou(b6, r["bo"])))),
                         f"{np.mean(pair_cut):.1f}", f"{pct(float(np.mean(pair_cont)))} ({pct(min(pair_cont))}–{pct(max(pair_cont))})",
                         f"{pct(volume(c6))}, {pct(float(inside(r['g'], c6).all(1).mean()))}",
                         pct(r["contain_top"]), ce,
                         f"{r.get('cut_effect_src', math.nan):+.0f} / {r.get('cut_effect', math.nan):+.0f}"))
        if rows:
            out += ["Sources with more known runs: their boxes and the target's good region (from the main campaign):", "",
                    md_table(["target", "source", "source runs", "their finals (%)", "N / n", "params cut",
                              "box volume", f"target's top-{TOP_K} inside", "target's final points inside",
                              "excluding parameters", "IoU with oracle box", "params cut, 2-run subsets (mean)",
                              f"top-{TOP_K} inside, 2-run subsets (mean, range)",
                              "consensus of all runs: volume, top-21 inside", "main campaign's 2-run box: top-21 inside",
                              "landscape effect of the cuts on source / target (as in D)",
                              "same for the main campaign's 2-run box"],
                             rows), ""]
        rows = []
        for t, s in pairs:
            for cond in ("none", "bounds", "box", "extend", "seed", "bounds+seed"):
                ids = extra.run_ids(t, cond)
                if not ids:
                    continue
                r = res[t]
                tb = [extra.final[x][0] for x in ids if x in extra.final]
                _, yi = extra.xy(ids, "initial")
                used = extra.runs[ids[0]]["bounds"]
                bx = np.array([used[n] for n in NAMES]) if used else np.stack([LO, HI], 1)
                base_n = [c.final[x][0] for x in c.run_ids(t, "none")]
                base_b = [c.final[x][0] for x in c.run_ids(t, "bounds")]
                _, yin = c.xy(c.run_ids(t, "none"), "initial")
                _, yib = c.xy(c.run_ids(t, "bounds"), "initial")
                rows.append((t, cond, s, len(tb), " / ".join(f"{v:.1f}" for v in tb), f"{np.mean(tb):.1f}",
                             f"{np.mean(base_n):.1f} / {np.mean(base_b):.1f}",
                             f"{yi.mean():.1f}", f"{yin.mean():.1f} / {yib.mean():.1f}",
                             pct(volume(bx)), pct(float(inside(r["g"], bx).all(1).mean()))))
        if rows:
            out += ["Target runs of this campaign (next to the main campaign's 6 + 6 runs):", "",
                    md_table(["target", "condition", "source", "runs", "finals (%)", "mean (%)",
                              "main campaign none / bounds mean (%)", "initial design mean (%)",
                              "main campaign initial design none / bounds (%)", "box volume",
                              f"target's top-{TOP_K} (main none runs) inside"], rows), ""]

    out = ["# Meta-learning analysis: why bounds transfer helps or not", "",
           md_table(["source", "recomputed box = stored reduced_bounds row", "= the bounds the target's runs used"],
                    check), ""] + out
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--db", required=True)
    ap.add_argument("--campaign", required=True)
    ap.add_argument("--extra", action="append", default=[], metavar="DB:CAMPAIGN",
                    help="another campaign on the same catalogue (e.g. benchmarks/meta_sources6.yaml), repeatable")
    ap.add_argument("--permutations", type=int, default=20)
    ap.add_argument("--out")
    a = ap.parse_args()
    c = Campaign(a.db, a.campaign)
    extras = [Campaign(*e.rsplit(":", 1)) for e in a.extra]
    text = analyse(c, extras, a.permutations)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
