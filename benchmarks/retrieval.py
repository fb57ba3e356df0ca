"""Retrieval quality of the similarity descriptors on the catalogue pairs (issue #5 item 10).

For every descriptor (PointNet, the geometric fallback, and their scale-aware combinations at
several weights) it measures whether the nearest object to a query is its catalogue sibling:

A  catalogue      queries: the 14 paired objects; candidates: the 17 other built-in objects.
B  +foreign       as A, plus the pybullet_data objects as distractors (when installed).
C  scale decoys   queries: the 7 targets; candidates: the 17 other built-ins plus every known
                  object scaled ×0.5 and ×2 (same shape, a size the gripper must treat apart).
D  rotated        queries: the 14 paired objects under 2 seeded random rotations each;
                  candidates: the 17 other built-ins in their catalogue poses.

Columns: top-1 hits (strict: a tie counts as a miss — a scale decoy has exactly the same
scale-invariant feature as the object it copies), and the median margin d(sibling) / d(nearest non-sibling) (lower is
better; < 1 means a hit). It also prints the sampling noise of the raw PointNet feature: the
median distance between two feature estimates of one mesh (different seeds) divided by the
distance to its sibling, for 1 sampling and for the benchmark's number of samplings.

Run: ``nice -n 10 python benchmarks/retrieval.py [--samplings 8] [--seed 0] [--json out.json]``
(about a minute on 2 busy cores; PointNet on CPU). Every descriptor is evaluated on the same
sampled clouds; the script checks that its composed features equal ``SimilarityModel.feature``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coordinator.meta.similarity import SimilarityModel, pca_extents, resolve_checkpoint, sample_clouds  # noqa: E402
from shared import catalogue as cat  # noqa: E402


def _parts(model_pn: SimilarityModel | None, model_pn_raw: SimilarityModel | None, model_geo: SimilarityModel, mesh: trimesh.Trimesh,
           samplings: int, seed: int) -> dict[str, np.ndarray]:
    clouds = sample_clouds(mesh, 1024, samplings, seed)
    out = {
        "geo": model_geo.shape_feature(clouds),
        "logext": np.log(np.mean([pca_extents(c) for c in clouds], axis=0)),
    }
    if model_pn is not None:
        out["pn"] = model_pn.shape_feature(clouds)  # PCA-aligned
    if model_pn_raw is not None:
        out["pn_raw"] = model_pn_raw.shape_feature(clouds)  # mesh frame, +Z up
    return out


def _compose(parts: dict[str, np.ndarray], descriptor: str, w: float) -> np.ndarray:
    if descriptor.endswith("[align=none]"):
        return _compose({**parts, "pn": parts["pn_raw"]}, descriptor.split(" ")[0], w)
    if descriptor == "pointnet":
        return parts["pn"]
    if descriptor == "pointnet+scale":
        return np.concatenate([parts["pn"] / np.linalg.norm(parts["pn"]), w * parts["logext"]])
    if descriptor == "geometric-fallback":
        return parts["geo"]
    if descriptor == "geometric-fallback+scale":
        return np.concatenate([parts["geo"], w * parts["logext"]])
    if descriptor == "log-extents only":
        return parts["logext"]
    raise ValueError(descriptor)


def _evaluate(queries: dict[str, tuple[str, np.ndarray]], candidates: dict[str, np.ndarray],
              exclude: dict[str, set[str]]) -> tuple[int, int, float, list[str]]:
    """queries: qname -> (sibling name, feature). Returns (hits, n, median margin, misses)."""
    hits, margins, misses = 0, [], []
    for q, (sib, fq) in queries.items():
        d = {n: float(np.linalg.norm(f - fq)) for n, f in candidates.items() if n not in exclude[q]}
        others = [v for n, v in d.items() if n != sib]
        if d[sib] < min(others):  # strict: a tie with a decoy (identical shape) is a miss
            hits += 1
        else:
            misses.append(f"{q}->{min(d, key=lambda n: (d[n], n) if n != sib else (np.inf, n))}")
        margins.append(d[sib] / min(others))
    return hits, len(queries), float(np.median(margins)), misses


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samplings", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--weights", default="0.05,0.1,0.15,0.2,0.3,0.5,1.0,2.0")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON here")
    args = ap.parse_args()
    weights = [float(w) for w in args.weights.split(",")]
    t0 = time.perf_counter()

    ckpt, _ = resolve_checkpoint(None)
    pn = SimilarityModel("pointnet", n_samplings=args.samplings, seed=args.seed, align="pca") if ckpt else None
    pn_raw = SimilarityModel("pointnet", n_samplings=args.samplings, seed=args.seed, align="none") if ckpt else None
    geo = SimilarityModel("geometric-fallback", n_samplings=args.samplings, seed=args.seed)
    if pn is None:
        print("note: no PointNet checkpoint found; only the geometric descriptors are measured")

    builtin = cat.names()
    pairs = cat.pairs()
    sibling = {t: k for t, k in pairs} | {k: t for t, k in pairs}
    known = [k for _, k in pairs]
    meshes: dict[str, trimesh.Trimesh] = {n: cat.load_mesh(n) for n in builtin}
    foreign = list(cat.foreign_objects())
    for n in foreign:
        meshes[n] = cat.load_mesh(n)
    decoys = []
    for k in known:
        for s in (0.5, 2.0):
            m = cat.load_mesh(k)
            m.apply_scale(s)
            meshes[f"{k}@x{s:g}"] = m
            decoys.append(f"{k}@x{s:g}")
    rng = np.random.default_rng(args.seed)
    rotated: dict[str, str] = {}
    for q in sibling:
        for r in range(2):
            m = cat.load_mesh(q)
            rot = np.eye(4)
            rot[:3, :3] = Rotation.random(random_state=rng).as_matrix()
            m.apply_transform(rot)
            meshes[f"{q}@rot{r}"] = m
            rotated[f"{q}@rot{r}"] = q

    parts = {n: _parts(pn, pn_raw, geo, m, args.samplings, args.seed) for n, m in meshes.items()}
    t_feat = time.perf_counter() - t0

    # The composed features are exactly what SimilarityModel.feature returns.
    for desc, model_w, align in (("geometric-fallback+scale", 0.5, "pca"), ("pointnet+scale", 0.5, "pca"),
                                 ("pointnet+scale", 0.3, "none")):
        if desc.startswith("pointnet") and pn is None:
            continue
        m = SimilarityModel(desc, n_samplings=args.samplings, seed=args.seed, scale_weight=model_w, align=align)
        label = desc if align == "pca" else f"{desc} [align=none]"
        np.testing.assert_allclose(m.feature(meshes["ring_large"]), _compose(parts["ring_large"], label, model_w),
                                   rtol=1e-9, atol=1e-9)

    rows = []
    descs = [("log-extents only", 1.0), ("geometric-fallback", 0.0)]
    descs += [("geometric-fallback+scale", w) for w in weights]
    if pn is not None:
        descs += [("pointnet [align=none]", 0.0)] + [("pointnet+scale [align=none]", w) for w in weights]
        descs += [("pointnet", 0.0)] + [("pointnet+scale", w) for w in weights]
    for desc, w in descs:
        F = {n: _compose(p, desc, w) for n, p in parts.items()}
        base = {n: F[n] for n in builtin}
        q_a = {q: (sibling[q], F[q]) for q in sibling}
        ex_a = {q: {q} for q in sibling}
        a = _evaluate(q_a, base, ex_a)
        b = _evaluate(q_a, base | {n: F[n] for n in foreign}, ex_a) if foreign else None
        q_c = {t: (k, F[t]) for t, k in pairs}
        c = _evaluate(q_c, base | {n: F[n] for n in decoys}, {t: {t} for t, _ in pairs})
        q_d = {r: (sibling[o], F[r]) for r, o in rotated.items()}
        d = _evaluate(q_d, base, {r: {o} for r, o in rotated.items()})
        rows.append({"descriptor": desc, "scale_weight": w if "+scale" in desc else None,
                     "A": a, "B": b, "C": c, "D": d})

    print(f"\nRetrieval of the catalogue sibling (samplings={args.samplings}, seed={args.seed}, "
          f"{len(meshes)} meshes, features in {t_feat:.1f} s)")
    hdr = f"{'descriptor':34s} {'w':>5s} | {'A catalogue':>15s} | {'B +foreign':>15s} | {'C scale decoys':>15s} | {'D rotated':>15s}"
    print(hdr)
    print("-" * len(hdr))

    def cell(x: tuple[int, int, float, list[str]] | None) -> str:
        return "      n/a      " if x is None else f"{x[0]:2d}/{x[1]:<2d} m={x[2]:.2f}"

    for r in rows:
        w = "" if r["scale_weight"] is None else f"{r['scale_weight']:g}"
        print(f"{r['descriptor']:34s} {w:>5s} | {cell(r['A']):>15s} | {cell(r['B']):>15s} | {cell(r['C']):>15s} | {cell(r['D']):>15s}")
    print("hits/queries, m = median of d(sibling)/d(nearest non-sibling): lower is better, < 1 is a hit")

    # The choice rule: most hits over A, C, D (B when available), then the smallest worst margin.
    def score(r: dict) -> tuple[int, float]:
        tasks = [r[t] for t in "ABCD" if r[t] is not None]
        return (sum(t[0] for t in tasks), -max(t[2] for t in tasks))

    print("\nBest per family by that rule (most hits, then smallest worst median margin):")
    best = {}
    for fam in ("geometric-fallback", "pointnet [align=none]", "pointnet"):
        cands = [r for r in rows if r["descriptor"].replace("+scale", "") == fam]
        if cands:
            b = max(cands, key=score)
            best[fam] = b
            miss = sorted({m for t in "ABCD" if b[t] is not None for m in b[t][3]})
            print(f"  {b['descriptor']:34s} w={b['scale_weight']}  hits={score(b)[0]}  misses: {', '.join(miss) or 'none'}")

    noise = None
    if pn is not None:
        ratios = {}
        for s in (1, args.samplings):
            m0 = SimilarityModel("pointnet", n_samplings=s, seed=args.seed, align="none")
            m1 = SimilarityModel("pointnet", n_samplings=s, seed=args.seed + 1, align="none")
            rs = []
            for t, k in pairs:
                ft0, ft1, fk = m0.feature(meshes[t]), m1.feature(meshes[t]), m0.feature(meshes[k])
                rs.append(np.linalg.norm(ft0 - ft1) / np.linalg.norm(ft0 - fk))
            ratios[s] = float(np.median(rs))
        noise = ratios
        print("\nPointNet (align=none) sampling noise: median over targets of d(seed 0, seed 1) / d(target, sibling): "
              + ", ".join(f"{s} sampling{'s' if s > 1 else ''}: {v:.2f}" for s, v in ratios.items()))
    print(f"total {time.perf_counter() - t0:.1f} s")
    if args.json:
        args.json.write_text(json.dumps({"samplings": args.samplings, "seed": args.seed, "rows": rows,
                                         "pointnet_noise_ratio": noise}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
