"""Does the simulator's landscape have the structure meta-learning needs?

For every catalogue object, evaluate the same K random parameter sets (fixed seeds; parameter
set i always uses evaluation seed 1000 + i) and report, for each similar pair (catalogue
``pairs()``) and each dissimilar pair (``dissimilar_pairs()`` and every cross-family pair):
the Spearman rank correlation of the two objects' scores and the overlap of their top-35 %
sets (|A ∩ B| / |A|; chance level 0.35). Also: the default point's score mean ± sd per object
over several seeds, and per object the parameters whose Spearman correlation with the score
is strongest (which parameters matter for which object).

Usage (CPU heavy; run it niced, in the background):

    nice -n 10 python benchmarks/sim_landscape.py --k 100 --attempts 8 --instances 8 --procs 2 \
        --out benchmarks/results/sim_landscape

Results are appended per evaluation to ``OUT.jsonl`` (a rerun resumes) and summarised in
``OUT.md``. Reduced attempts/instances make it affordable; they are printed with the results,
with the full settings and their fingerprint. The other settings are today's default
``SimSettings()``; ``--legacy`` uses the old default ``SimSettings.legacy()`` instead (e.g.
``--legacy --report-only --out benchmarks/results/sim_landscape`` re-summarises the old run).
The summary includes a one-sided Mann-Whitney test: similar pairs' rho > cross-family pairs' rho.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from itertools import combinations
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

sys.path.insert(0, str(Path(__file__).resolve().parent))

import everyday_parts as E  # noqa: E402
from shared import catalogue as C  # noqa: E402
from shared.evaluation import EvalRequest, SimSettings  # noqa: E402
from shared.space import DEFAULT_SPACE  # noqa: E402

MESH_DIR = Path(os.environ.get("BOFARM_CACHE_DIR", Path.home() / ".cache" / "bofarm")) / "catalogue-meshes"


def param_sets(k: int, seed: int) -> list[dict[str, float]]:
    u = np.random.default_rng(seed).random((k, DEFAULT_SPACE.dim))
    x = DEFAULT_SPACE.from_unit(u)
    return [{n: float(round(v, 4)) for n, v in zip(DEFAULT_SPACE.names, row)} for row in x]


def object_and_mesh(name: str):
    """``(ObjectSpec, mesh path)`` of a catalogue object or a held-out everyday part."""
    if E.is_part(name):
        return E.spec(name, MESH_DIR / "everyday"), E.write_mesh(name, MESH_DIR / "everyday")
    return C.get(name), C.write_mesh(name, MESH_DIR)


def _job(args: tuple[str, str, dict[str, float], int, dict]) -> dict:
    from worker.sim import evaluate

    name, tag, params, seed, settings = args
    spec, mesh = object_and_mesh(name)
    out = evaluate(EvalRequest(object_name=name, params=params, seed=seed, settings=make_settings(settings)),
                   spec, mesh)
    return {"object": name, "tag": tag, "seed": seed, "status": out.status.value, "score": out.score,
            "cpu_s": out.cpu_s}


def make_settings(settings: dict) -> SimSettings:
    """``SimSettings`` from the script's settings dict: ``{"legacy": True, ...}`` starts from
    ``SimSettings.legacy()`` (the old default), otherwise from today's default."""
    kw = dict(settings)
    return SimSettings.legacy(**kw) if kw.pop("legacy", False) else SimSettings(**kw)


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.stats import spearmanr

    if np.std(a) == 0 or np.std(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)


def profile(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Parameter-effect profile ``(d,)``: Spearman ρ of each column of ``X (k, d)`` with the
    scores ``y (k,)`` (NaN scores left out; 0 where a column or the scores are constant)."""
    ok = ~np.isnan(y)
    r = [spearman(X[ok, j], y[ok]) for j in range(X.shape[1])]
    return np.nan_to_num(np.array(r, float))


def profile_r(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two effect profiles (NaN when either is flat)."""
    if np.std(a) == 0 or np.std(b) == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def top_set(scores: np.ndarray, frac: float, rng_seed: int = 0) -> set[int]:
    """Indices of the best ``frac`` of scores; ties broken by a fixed random order."""
    k = max(1, int(round(frac * len(scores))))
    tieb = np.random.default_rng(rng_seed).random(len(scores))
    order = np.lexsort((tieb, -scores))
    return set(int(i) for i in order[:k])


def main() -> None:  # noqa: C901
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--k", type=int, default=100)
    ap.add_argument("--attempts", type=int, default=8)
    ap.add_argument("--instances", type=int, default=8)
    ap.add_argument("--default-seeds", type=int, default=6)
    ap.add_argument("--procs", type=int, default=2)
    ap.add_argument("--param-seed", type=int, default=2026)
    ap.add_argument("--objects", nargs="*", default=None, help="default: every built-in catalogue object")
    ap.add_argument("--out", default="benchmarks/results/sim_landscape")
    ap.add_argument("--report-only", action="store_true", help="summarise what OUT.jsonl holds, run nothing")
    ap.add_argument("--legacy", action="store_true",
                    help="the old default settings (SimSettings.legacy()) instead of today's SimSettings()")
    ap.add_argument("--sim-version", type=int, default=None, help="simulator version (default: today's)")
    ap.add_argument("--heldout", action="store_true",
                    help="also the held-out everyday parts (benchmarks/everyday_parts.py), reported as their own group")
    ap.add_argument("--retest", action="store_true",
                    help="evaluate every set again with other seeds (3000 + i): per-object retest Spearman rho")
    args = ap.parse_args()

    settings: dict = {"attempts": args.attempts, "n_instances": args.instances}
    if args.legacy:
        settings["legacy"] = True
    if args.sim_version is not None:
        settings["sim_version"] = args.sim_version
    objects = (args.objects or C.names()) + (E.names() if args.heldout else [])
    sets = param_sets(args.k, args.param_seed)
    default = {p.name: (p.lo + p.hi) / 2 for p in DEFAULT_SPACE.parameters}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    jl = out.with_suffix(".jsonl")
    done: dict[tuple[str, str], dict] = {}
    if jl.exists():
        for line in jl.read_text().splitlines():
            r = json.loads(line)
            done[(r["object"], r["tag"])] = r
    # interleaved (set i on every object, then set i+1): a partial run still compares every
    # pair on the same sets
    jobs = []
    for s in range(args.default_seeds):
        for name in objects:
            if (name, f"d{s}") not in done:
                jobs.append((name, f"d{s}", default, 5000 + s, settings))
    for i, p in enumerate(sets):
        for name in objects:
            if (name, f"r{i}") not in done:
                jobs.append((name, f"r{i}", p, 1000 + i, settings))
        for name in objects if args.retest else []:  # the retest of set i right after it
            if (name, f"t{i}") not in done:
                jobs.append((name, f"t{i}", p, 3000 + i, settings))
    print(f"{len(jobs)} evaluations to run ({len(done)} already done), settings {settings}", flush=True)
    for name in objects:  # decompose every mesh once, before the pool forks
        from worker.sim.assets import prepare_assets

        st = make_settings(settings)
        prepare_assets(object_and_mesh(name)[1], st.max_convex_pieces, hull_vertex_budget=st.hull_vertex_budget)
    t0 = time.time()
    if args.report_only:
        report(done, objects, args, settings)
        return
    with open(jl, "a") as f, ProcessPoolExecutor(max_workers=args.procs) as pool:
        for n, r in enumerate(pool.map(_job, jobs, chunksize=2)):
            done[(r["object"], r["tag"])] = r
            f.write(json.dumps(r) + "\n")
            f.flush()
            if n % 50 == 0:
                print(f"{n}/{len(jobs)} {time.time() - t0:.0f}s", flush=True)
    report(done, objects, args, settings)


def report(done: dict[tuple[str, str], dict], objects: list[str], args: argparse.Namespace, settings: dict) -> None:
    k = args.k
    S = {}
    # only the sets every object has finished (a partial run still compares like with like)
    k = min(sum(1 for i in range(args.k) if (n, f"r{i}") in done) for n in objects)
    while k > 0 and not all((n, f"r{k - 1}") in done for n in objects):
        k -= 1
    for name in objects:
        v = [done.get((name, f"r{i}"), {}).get("score") for i in range(k)]
        S[name] = np.array([x if x is not None else np.nan for x in v], float)
    fam = {n: None if E.is_part(n) else C.get(n).family for n in objects}
    catalogue_objects = [n for n in objects if not E.is_part(n)]
    sets = param_sets(args.k, args.param_seed)[:k]
    X = np.array([[p[n] for n in DEFAULT_SPACE.names] for p in sets])
    prof = {n: profile(X, S[n]) for n in objects}
    lines = [
        "# Simulator landscape: do similar objects share good parameter regions?",
        "",
        f"`python benchmarks/sim_landscape.py --k {args.k} --attempts {args.attempts} --instances {args.instances}` "
        f"— {k} random parameter sets (of {args.k} asked)  (uniform in the default box, seed {args.param_seed}); set i uses "
        f"evaluation seed 1000+i on every object. Reduced settings for cost: {settings}; in full "
        f"{make_settings(settings).model_dump()} (fingerprint {make_settings(settings).fingerprint()}).",
        "",
        "## Similar pairs",
        "",
        "| target | known | Spearman ρ | top-35 % overlap | effect-profile r | mean score (target / known) | zero scores (target / known) |",
        "|---|---|---|---|---|---|---|",
    ]
    sim_rho, sim_ov, sim_pr = [], [], []
    for a, b in C.pairs():
        if a not in S or b not in S:
            continue
        ok = ~np.isnan(S[a]) & ~np.isnan(S[b])
        rho = spearman(S[a][ok], S[b][ok])
        ov = len(top_set(S[a][ok], 0.35) & top_set(S[b][ok], 0.35)) / max(1, len(top_set(S[a][ok], 0.35)))
        sim_rho.append(rho)
        sim_ov.append(ov)
        pr = profile_r(prof[a], prof[b])
        sim_pr.append(pr)
        lines.append(f"| {a} | {b} | {rho:.2f} | {ov:.2f} | {pr:+.2f} | {np.nanmean(S[a]):.1f} / {np.nanmean(S[b]):.1f} | "
                     f"{np.nanmean(S[a] == 0):.0%} / {np.nanmean(S[b] == 0):.0%} |")
    lines += ["", "## Dissimilar pairs (fixed list)", "", "| target | other | Spearman ρ | top-35 % overlap | effect-profile r |",
              "|---|---|---|---|---|"]
    dis_rho, dis_ov, dis_pr = [], [], []
    for a, b in C.dissimilar_pairs():
        if a not in S or b not in S:
            continue
        ok = ~np.isnan(S[a]) & ~np.isnan(S[b])
        rho = spearman(S[a][ok], S[b][ok])
        ov = len(top_set(S[a][ok], 0.35) & top_set(S[b][ok], 0.35)) / max(1, len(top_set(S[a][ok], 0.35)))
        dis_rho.append(rho)
        dis_ov.append(ov)
        pr = profile_r(prof[a], prof[b])
        dis_pr.append(pr)
        lines.append(f"| {a} | {b} | {rho:.2f} | {ov:.2f} | {pr:+.2f} |")
    cross_rho, cross_ov, cross_pr = [], [], []
    for a, b in combinations(catalogue_objects, 2):
        if fam[a] is not None and fam[a] == fam[b]:
            continue
        ok = ~np.isnan(S[a]) & ~np.isnan(S[b])
        r = spearman(S[a][ok], S[b][ok])
        if not math.isnan(r):
            cross_rho.append(r)
            cross_ov.append(len(top_set(S[a][ok], 0.35) & top_set(S[b][ok], 0.35)) / max(1, len(top_set(S[a][ok], 0.35))))
            cross_pr.append(profile_r(prof[a], prof[b]))

    from scipy.stats import mannwhitneyu

    sim_ok, cross_ok = [v for v in sim_rho if not math.isnan(v)], [v for v in cross_rho if not math.isnan(v)]
    mw_p = float(mannwhitneyu(sim_ok, cross_ok, alternative="greater").pvalue) if sim_ok and cross_ok else float("nan")

    def ms(x: list[float]) -> str:
        x = [v for v in x if not math.isnan(v)]
        return f"{np.mean(x):.2f} ± {np.std(x):.2f} (n={len(x)})" if x else "n/a"

    lines += [
        "",
        "## Summary",
        "",
        "| group | Spearman ρ (mean ± sd) | top-35 % overlap (mean ± sd; chance 0.35) | effect-profile r (mean ± sd) |",
        "|---|---|---|---|",
        f"| similar pairs | {ms(sim_rho)} | {ms(sim_ov)} | {ms(sim_pr)} |",
        f"| dissimilar pairs (fixed list) | {ms(dis_rho)} | {ms(dis_ov)} | {ms(dis_pr)} |",
        f"| every cross-family pair | {ms(cross_rho)} | {ms(cross_ov)} | {ms(cross_pr)} |",
        "",
        f"Similar pairs' Spearman ρ > every cross-family pair's: one-sided Mann–Whitney p = {mw_p:.4f}.",
        "",
        "Effect-profile r: the Pearson correlation of two objects' parameter-effect profiles (the 9 Spearman "
        "ρ between each parameter's value and the score over the random sets): do the same parameters "
        "matter, in the same direction? It is less sensitive than the score ρ to objects that score 0 on most sets.",
        "",
        "## Per object: default point and which parameters matter",
        "",
        "Default point = centre of the default box, "
        f"{args.default_seeds} seeds. 'Matters': the parameters with the largest |Spearman ρ| between the "
        "parameter value and the score over the random sets (sign = direction).",
        "",
        "| object | family | default score mean ± sd | random-set mean / max | strongest parameters |",
        "|---|---|---|---|---|",
    ]
    for name in objects:
        d = [done.get((name, f"d{s}"), {}).get("score") for s in range(args.default_seeds)]
        d = [x for x in d if x is not None]
        y = S[name]
        ok = ~np.isnan(y)
        imp = []
        for j, pn in enumerate(DEFAULT_SPACE.names):
            r = spearman(X[ok, j], y[ok])
            if not math.isnan(r):
                imp.append((abs(r), pn, r))
        imp.sort(reverse=True)
        top = ", ".join(f"{pn} {r:+.2f}" for _, pn, r in imp[:3])
        dm = f"{np.mean(d):.1f} ± {np.std(d):.1f}" if d else "n/a"
        lines.append(f"| {name} | {fam[name] or '—'} | {dm} | {np.nanmean(y):.1f} / {np.nanmax(y):.0f} | {top} |")
    lines += regime_table(done, objects, S, args)
    cpu = [r["cpu_s"] for r in done.values() if r.get("cpu_s")]
    lines += ["", f"{len(cpu)} evaluations, median CPU {np.median(cpu):.2f} s each (reduced settings)."]
    text = "\n".join(lines) + "\n"
    Path(args.out).with_suffix(".md").write_text(text)
    print(text)


def regime_table(done: dict, objects: list[str], S: dict[str, np.ndarray], args: argparse.Namespace) -> list[str]:
    """Per object: is the simulator in the regime of a competent picker whose parameters fine-tune
    it (issue 16's targets: random-set mean >= 40, zero sets <= 10 %, best >= 85, default >= 40,
    best decile - worst decile >= 40 points, retest rho >= 0.7)?"""
    rows = ["", "## Regime per object (random sets, default point, retest)", "",
            "Targets: random-set mean ≥ 40 % (median over objects ≥ 50 %), sets scoring 0 ≤ 10 %, best set ≥ 85 %, "
            "default point ≥ 40 %, best decile − worst decile ≥ 40 points, retest Spearman ρ (same sets, seeds "
            "3000 + i) ≥ 0.7. ✓ marks a target met.", "",
            "| object | group | random mean | median | zero sets | best | default | decile gap | retest ρ |",
            "|---|---|---|---|---|---|---|---|---|"]
    means = []
    per_group: dict[str, list[dict[str, float]]] = {}
    for name in objects:
        y = S[name]
        y = y[~np.isnan(y)]
        if len(y) == 0:
            continue
        d = [done[(name, f"d{s}")]["score"] for s in range(args.default_seeds)
             if (name, f"d{s}") in done and done[(name, f"d{s}")].get("score") is not None]
        srt = np.sort(y)
        dec = max(1, len(y) // 10)
        gap = float(srt[-dec:].mean() - srt[:dec].mean())
        rt = [(done[(name, f"r{i}")]["score"], done[(name, f"t{i}")]["score"]) for i in range(len(S[name]))
              if (name, f"t{i}") in done and done[(name, f"t{i}")].get("score") is not None
              and done.get((name, f"r{i}"), {}).get("score") is not None]
        rho = spearman(np.array([a for a, _ in rt]), np.array([b for _, b in rt])) if len(rt) >= 10 else float("nan")
        mean = float(y.mean())
        means.append(mean)

        def mark(ok: bool) -> str:
            return " ✓" if ok else ""

        dm = float(np.mean(d)) if d else float("nan")
        grp = _group(name)
        per_group.setdefault(grp, []).append({"mean": mean, "zero": float(np.mean(y == 0)), "best": float(y.max()),
                                              "default": dm, "gap": gap, "rho": rho})
        rows.append(f"| {name} | {grp if E.is_part(name) else (C.get(name).family or 'catalogue')} | "
                    f"{mean:.1f}{mark(mean >= 40)} | {np.median(y):.1f} | {np.mean(y == 0):.0%}{mark(np.mean(y == 0) <= 0.10)} | "
                    f"{y.max():.0f}{mark(y.max() >= 85)} | {dm:.1f}{mark(dm >= 40)} | {gap:.0f}{mark(gap >= 40)} | "
                    + (f"{rho:.2f}{mark(rho >= 0.7)}" if not math.isnan(rho) else "n/a") + " |")
    rows += ["", f"Median over objects of the random-set mean: {np.median(means):.1f} % (target ≥ 50 %).", "",
             "Per group: objects meeting each target (of the group's objects), and the median random-set mean.", "",
             "| group | objects | median random mean | mean ≥ 40 | zero ≤ 10 % | best ≥ 85 | default ≥ 40 | "
             "gap ≥ 40 | retest ρ ≥ 0.7 |", "|---|---|---|---|---|---|---|---|---|"]
    for grp, ms in per_group.items():
        def n(key: str, ok) -> str:
            return f"{sum(1 for m in ms if ok(m[key]))}"
        rows.append(f"| {grp} | {len(ms)} | {np.median([m['mean'] for m in ms]):.1f} | {n('mean', lambda v: v >= 40)} | "
                    f"{n('zero', lambda v: v <= 0.10)} | {n('best', lambda v: v >= 85)} | {n('default', lambda v: v >= 40)} | "
                    f"{n('gap', lambda v: v >= 40)} | {n('rho', lambda v: v >= 0.7)} |")
    return rows


def _group(name: str) -> str:
    """``catalogue``, or the held-out group of an everyday part."""
    return f"held-out ({E.group(name)})" if E.is_part(name) else "catalogue"


if __name__ == "__main__":
    main()
