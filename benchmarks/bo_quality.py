"""Quality of the BO engine on noisy 9-D problems, side by side with baselines.

Four problem families in the default 9-D space (DEFAULT_SPACE bounds; each function is defined
on the unit cube of that space and randomised per seed):

- ``bump``: one Gaussian bump over 3 relevant parameters (the other 6 are irrelevant);
- ``multimodal``: 5 bumps of heights 1.0 .. 0.6 over 5 relevant parameters (4 irrelevant) — the
  best one is narrow, the others wider;
- ``corner``: the optimum near a corner of the box (each of 6 relevant coordinates at 0.03 or
  0.97), an anisotropic bump, plus a weak slope in the other 3 — a needle: only ~1.4 % of the box
  (median over seeds) scores ``p >= 0.2``, against ~16 % for ``bump``;
- ``corner_basin``: the same corner optimum (same draws per seed) with its curvatures scaled by
  ``CORNER_BASIN_SCALE`` so that its basin is as large as ``bump``'s (median 15 % of the box at
  ``p >= 0.2``): the family then differs from ``bump`` only in *where* the optimum is. On
  ``corner`` every method's worst run stays at the floor (``p = 0.05``), so a worst-run
  comparison there measures the needle, not the method.

Observation: ``score = 100·Binomial(15, p(x))/15`` (maximised). Reported: the *true* score
``100·p(x)`` of the point each method returns. Budget: 30 search evaluations; BO then spends its 5
final evaluations on its chosen point (they do not change the point), baselines return their best
observed point (random search, Optuna TPE and GP samplers, 30 trials each).

Methods: ``bo`` (the defaults: Picheny's EQI fed the noisy-observation sd, our Matérn-3/2
product GP fitted by MAP with the weak priors of docs/bo.md, the version-5 infill search and fit
tolerance), ``bo_infill_v3`` (the default of state versions 3-4, before issue 18's cheaper
proposals),
``bo_mlrmbo`` (the same with mlrMBO's τ-for-τ² formula), ``bo_sklearn`` (the same with the
sklearn ARD Matérn kernel and its own ML fit), ``bo_ei`` (the same as ``bo`` with expected
improvement of the latent process in place of EQI: ``infill_criterion="ei"``, not the paper's
criterion); ``*_infill_v2`` and every other BO row use the
infill search before version 3 (``INFILL_V2``, the settings their documented figures came
from): ``bo_ml`` / ``bo_ml_mlrmbo`` (the paper's maximum-likelihood fit, the defaults before the
MAP change; ``bo_ml_mlrmbo`` is the full mlrMBO setting), ``*_latent_sd`` (EQI on the latent
sd), ``bo_map_noise_prior_only`` (ablation: flat θ prior), ``bo_sklearn_latent_sd``; then
``random``, ``tpe``, ``optuna_gp``. Optuna is a benchmark-only extra (``pip install optuna``); missing, its methods are
reported as skipped. Run with ``nice -n 10 python benchmarks/bo_quality.py [--quick]``;
``--cache benchmarks/results/bo_quality_baselines.json`` reuses the baselines' scores (they depend
only on the seed's problem and noise stream; Optuna's GP costs ~19 CPU s per run) and
``--seed-start 100`` runs a fresh seed range. ``benchmarks/bo_quality_table.py`` prints the
Markdown tables of docs/bo.md from the ``--json`` files.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from typing import Any
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coordinator.bo import BOConfig, BORun  # noqa: E402
from shared.space import DEFAULT_SPACE  # noqa: E402

SPACE = DEFAULT_SPACE
D = SPACE.dim
BUDGET = 30
N_FINAL = 5

Problem = Callable[[np.ndarray], float]  # unit-cube point (d,) -> success probability
# corner_basin's curvature factor: the median over seeds 0-39 of the share of the box with
# p >= 0.2 is then 0.154 (bump: 0.162; 20,000 uniform points a seed, `--basin-share` prints it)
CORNER_BASIN_SCALE = 0.42


def make_problem(family: str, seed: int) -> Problem:
    """A randomised problem of ``family``; ``p(u)`` in [0.05, 0.95]."""
    rng = np.random.default_rng(10_000 + seed)
    if family == "bump":
        rel = rng.choice(D, size=3, replace=False)
        c = rng.uniform(0.2, 0.8, size=3)
        w = 0.18

        def p(u: np.ndarray) -> float:
            return float(0.05 + 0.9 * np.exp(-0.5 * np.sum(((u[rel] - c) / w) ** 2)))

        return p
    if family == "multimodal":
        rel = rng.choice(D, size=5, replace=False)
        centres = rng.uniform(0.1, 0.9, size=(5, 5))
        heights = np.array([1.0, 0.85, 0.75, 0.7, 0.6])
        widths = np.array([0.15, 0.3, 0.3, 0.35, 0.4])

        def p(u: np.ndarray) -> float:
            z = np.sum((u[rel][None, :] - centres) ** 2, axis=1) / (2 * widths**2)
            return float(0.05 + 0.9 * np.max(heights * np.exp(-z)))

        return p
    if family in ("corner", "corner_basin"):
        rel = rng.choice(D, size=6, replace=False)
        others = np.setdiff1d(np.arange(D), rel)
        c = np.where(rng.random(6) < 0.5, 0.03, 0.97)
        a = rng.uniform(2.0, 6.0, size=6) * (CORNER_BASIN_SCALE if family == "corner_basin" else 1.0)
        slope = rng.uniform(-0.5, 0.5, size=others.size)

        def p(u: np.ndarray) -> float:
            core = np.exp(-np.sum(a * (u[rel] - c) ** 2))
            tilt = 1.0 + 0.05 * float(np.sum(slope * (u[others] - 0.5)))
            return float(np.clip(0.05 + 0.9 * core * tilt, 0.0, 1.0))

        return p
    raise ValueError(f"unknown family {family!r}")


def observe(p: Problem, x_raw: np.ndarray, rng: np.random.Generator) -> float:
    return 100.0 * rng.binomial(15, p(SPACE.to_unit(x_raw))) / 15.0


def true_score(p: Problem, params: dict[str, float]) -> float:
    return 100.0 * p(SPACE.to_unit(np.array([params[n] for n in SPACE.names])))


# -- methods: each returns the point it recommends -------------------------------------------
def run_bo(p: Problem, seed: int, **cfg: object) -> dict[str, float]:
    run = BORun(SPACE, BOConfig(n_init=10, n_infill=BUDGET - 10, n_final=N_FINAL, **cfg), seed=seed)
    noise = np.random.default_rng(seed + 777)
    while not run.done:
        for prop in run.ask():
            x = np.array([prop.params[n] for n in SPACE.names])
            run.tell(prop.iteration, observe(p, x, noise))
    return run.result.best_params


def run_random(p: Problem, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    noise = np.random.default_rng(seed + 777)
    X = SPACE.from_unit(rng.random((BUDGET, D)))
    scores = [observe(p, x, noise) for x in X]
    return dict(zip(SPACE.names, X[int(np.argmax(scores))]))


def run_optuna(p: Problem, seed: int, sampler_name: str) -> dict[str, float]:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = (
        optuna.samplers.TPESampler(seed=seed)
        if sampler_name == "tpe"
        else optuna.samplers.GPSampler(seed=seed)
    )
    noise = np.random.default_rng(seed + 777)
    study = optuna.create_study(direction="maximize", sampler=sampler)

    def objective(trial: optuna.Trial) -> float:
        x = np.array([trial.suggest_float(q.name, q.lo, q.hi) for q in SPACE.parameters])
        return observe(p, x, noise)

    study.optimize(objective, n_trials=BUDGET)
    return {k: float(v) for k, v in study.best_params.items()}


ML = {"gp_fit": "ml"}  # the paper's fit (DiceKriging's multi-start maximum likelihood)
MAP = {  # the defaults since the MAP change (see docs/bo.md)
    "gp_fit": "map",
    "gp_theta_prior_loc": 3.06,
    "gp_theta_prior_scale": 3.0,
    "gp_noise_prior_loc": -3.5,
    "gp_noise_prior_scale": 1.0,
}
# The infill search (CMA-ES of EQI) before and since BO state version 3 (see docs/bo.md):
# version 3 restarts only the leading lane, clips instead of resampling and stops at a 5 %
# log-EQI plateau.
# Versions 1-4 also had a 10-generation plateau, IPOP restarts at sigma0 and scipy's L-BFGS-B ftol
# (_PRE_V5); version 5 — issue 18's cheaper proposals — a 7-generation plateau, restarts at 0.05
# around the last mean and ftol 1e-4 (INFILL_V5). Every row but `bo` keeps the settings its
# documented figures came from.
_PRE_V5 = {"cma_tol_fun_gens": 10, "cma_restart_sigma": None, "gp_ftol": 2.220446049250313e-09}
INFILL_V2 = {"cma_restart_only_best": False, "cma_max_resampling": 5, "cma_tol_fun": 0.01, **_PRE_V5}
INFILL_V3 = {"cma_restart_only_best": True, "cma_max_resampling": 0, "cma_tol_fun": 0.05, **_PRE_V5}
INFILL_V5 = {**INFILL_V3, "cma_tol_fun_gens": 7, "cma_restart_sigma": 0.05, "gp_ftol": 1e-4}
# a 20 % log-EQI plateau instead of 5 % (issue 18's cheaper proposals: ~30-40 % fewer CMA-ES generations)
INFILL_TOL02 = {**INFILL_V3, "cma_tol_fun": 0.2}
METHODS: dict[str, Callable[[Problem, int], dict[str, float]]] = {
    # every BO setting is spelled out, so a method's figures do not move with the defaults
    "bo": lambda p, s: run_bo(p, s, eqi_variant="picheny", eqi_sd="noisy", **MAP, **INFILL_V5),
    # the default of state versions 3-4 (its figures before issue 18's cheaper infill search)
    "bo_infill_v3": lambda p, s: run_bo(p, s, eqi_variant="picheny", eqi_sd="noisy", **MAP, **INFILL_V3),
    "bo_mlrmbo": lambda p, s: run_bo(p, s, eqi_variant="mlrmbo", eqi_sd="noisy", **MAP, **INFILL_V3),
    "bo_sklearn": lambda p, s: run_bo(p, s, kernel="sklearn_ard_matern", eqi_sd="noisy", **INFILL_V3),
    # not the paper's criterion: expected improvement of the latent process below EQI's q_min
    "bo_ei": lambda p, s: run_bo(p, s, infill_criterion="ei", eqi_sd="noisy", **MAP, **INFILL_V3),
    "bo_tol02": lambda p, s: run_bo(p, s, eqi_variant="picheny", eqi_sd="noisy", **MAP, **INFILL_TOL02),
    # the rows below use the infill search before version 3 (their documented figures)
    "bo_infill_v2": lambda p, s: run_bo(p, s, eqi_variant="picheny", eqi_sd="noisy", **MAP, **INFILL_V2),
    "bo_mlrmbo_infill_v2": lambda p, s: run_bo(p, s, eqi_variant="mlrmbo", eqi_sd="noisy", **MAP, **INFILL_V2),
    "bo_ml": lambda p, s: run_bo(p, s, eqi_variant="picheny", eqi_sd="noisy", **ML, **INFILL_V2),
    "bo_ml_mlrmbo": lambda p, s: run_bo(p, s, eqi_variant="mlrmbo", eqi_sd="noisy", **ML, **INFILL_V2),
    "bo_ml_latent_sd": lambda p, s: run_bo(p, s, eqi_variant="picheny", eqi_sd="latent", **ML, **INFILL_V2),
    "bo_ml_mlrmbo_latent_sd": lambda p, s: run_bo(
        p, s, eqi_variant="mlrmbo", eqi_sd="latent", **ML, **INFILL_V2
    ),
    "bo_map_noise_prior_only": lambda p, s: run_bo(
        p, s, eqi_variant="picheny", eqi_sd="noisy", **{**MAP, "gp_theta_prior_scale": 100.0}, **INFILL_V2
    ),
    "bo_sklearn_infill_v2": lambda p, s: run_bo(p, s, kernel="sklearn_ard_matern", eqi_sd="noisy", **INFILL_V2),
    "bo_sklearn_latent_sd": lambda p, s: run_bo(
        p, s, kernel="sklearn_ard_matern", eqi_sd="latent", **INFILL_V2
    ),
    "random": run_random,
    "tpe": lambda p, s: run_optuna(p, s, "tpe"),
    "optuna_gp": lambda p, s: run_optuna(p, s, "gp"),
}
FAMILIES = ["bump", "multimodal", "corner", "corner_basin"]
CACHEABLE = ("random", "tpe", "optuna_gp")  # independent of the BO engine


def _load_cache(path: Path | None) -> dict[str, Any]:
    """``{"scores": {"method/family/seed": true score}, "cpu_s": {...}}``; empty if no file."""
    try:
        import optuna

        version = optuna.__version__
    except ImportError:
        version = None
    if path is None or not path.exists():
        return {"scores": {}, "cpu_s": {}, "optuna": version}
    doc = json.loads(path.read_text())
    if version is not None and doc.get("optuna") not in (None, version):
        raise SystemExit(f"cache {path} was made with optuna {doc['optuna']}, this is {version}; use another file")
    return {"scores": dict(doc["scores"]), "cpu_s": dict(doc.get("cpu_s", {})), "optuna": doc.get("optuna", version)}


def _save_cache(path: Path, cache: dict[str, Any]) -> None:
    """Merge into the file (another process may be filling other keys), then write it whole."""
    if path.exists():
        disk = json.loads(path.read_text())
        for part in ("scores", "cpu_s"):
            cache[part] = {**disk.get(part, {}), **cache[part]}
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(cache, indent=1, sort_keys=True))
    tmp.replace(path)


def _cached_all(cache: dict[str, Any], m: str, families: list[str], seeds: list[int]) -> bool:
    return all(f"{m}/{f}/{s}" in cache["scores"] for f in families for s in seeds)


def basin_share(family: str, seed: int, level: float = 0.2, n: int = 20_000) -> float:
    """Share of the unit cube where ``p >= level`` (``n`` uniform points, a fixed stream)."""
    prob = make_problem(family, seed)
    U = np.random.default_rng(0).random((n, D))
    return float(np.mean([prob(u) >= level for u in U]))


def print_basin_shares(families: list[str], seeds: list[int]) -> None:
    print(f"share of the box with p >= 0.2, over seeds {seeds[0]}..{seeds[-1]}: median / min / max")
    for fam in families:
        v = np.array([basin_share(fam, s) for s in seeds])
        print(f"  {fam:<13} {np.median(v):.4f} / {v.min():.4f} / {v.max():.4f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--seed-start", type=int, default=0, help="first seed (seeds run from here)")
    ap.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="JSON cache of the baselines' true scores (random, tpe, optuna_gp depend only on the "
        "seed's problem and noise stream): read if present, updated with new runs",
    )
    ap.add_argument("--quick", action="store_true", help="2 seeds, to check the script")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--families", nargs="+", default=FAMILIES, choices=FAMILIES)
    ap.add_argument("--json", type=Path, default=None, help="write every run's true score here")
    ap.add_argument(
        "--basin-share", action="store_true", help="print each family's basin share (p >= 0.2) and stop"
    )
    args = ap.parse_args()
    seeds = list(range(args.seed_start, args.seed_start + (2 if args.quick else args.seeds)))
    if args.basin_share:
        print_basin_shares(args.families, seeds)
        return
    cache = _load_cache(args.cache)
    try:
        import optuna  # noqa: F401
    except ImportError:
        skipped = [m for m in args.methods if m in ("tpe", "optuna_gp") and not _cached_all(cache, m, args.families, seeds)]
        if skipped:
            print(f"optuna not installed: skipping {skipped}")
        args.methods = [m for m in args.methods if m not in skipped]
    results: dict[str, dict[str, list[float]]] = {f: {m: [] for m in args.methods} for f in args.families}
    cpu: dict[str, float] = {m: 0.0 for m in args.methods}
    for fam in args.families:
        for s in seeds:
            prob = make_problem(fam, s)
            for m in args.methods:
                key = f"{m}/{fam}/{s}"
                if m in CACHEABLE and key in cache["scores"]:
                    results[fam][m].append(cache["scores"][key])
                    cpu[m] += cache["cpu_s"].get(key, float("nan"))
                    continue
                t0 = time.process_time()
                best = METHODS[m](prob, s)
                dt = time.process_time() - t0
                cpu[m] += dt
                results[fam][m].append(true_score(prob, best))
                if m in CACHEABLE and args.cache is not None:
                    cache["scores"][key] = results[fam][m][-1]
                    cache["cpu_s"][key] = dt
                    _save_cache(args.cache, cache)
            print(f"  {fam} seed {s}: " + ", ".join(f"{m}={results[fam][m][-1]:.1f}" for m in args.methods), flush=True)
    print(f"\nTrue score (100·p) of the returned point; {len(seeds)} seeds, budget {BUDGET} (+{N_FINAL} final for BO)")
    header = f"{'family':<11} {'method':<26} {'mean':>6} {'± se':>5} {'median':>7} {'worst':>6}"
    print(header)
    for fam in args.families + ["all"]:
        for m in args.methods:
            v = np.array(
                sum((results[f][m] for f in args.families), []) if fam == "all" else results[fam][m]
            )
            se = v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else float("nan")
            print(f"{fam:<11} {m:<26} {v.mean():>6.1f} {se:>5.1f} {np.median(v):>7.1f} {v.min():>6.1f}")
    n_runs = len(seeds) * len(args.families)
    print("\nCPU s per run: " + ", ".join(f"{m}={cpu[m] / n_runs:.1f}" for m in args.methods))
    if args.json:
        args.json.write_text(json.dumps({"seeds": seeds, "results": results, "cpu_s": cpu}, indent=1))


if __name__ == "__main__":
    main()
