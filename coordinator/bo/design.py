"""Initial design: maximin Latin hypercube (algorithms.md, "Initial design").

R's ``lhs::maximinLHS`` is no better than a random LHS for 10 points in 9-D; we draw
``n_candidates`` seeded random LHS designs (``scipy.stats.qmc.LatinHypercube``) and keep the one
with the largest minimum pairwise distance. Fixed points (transfer-learning seed points) count
toward the design: the criterion is the minimum distance over the union of the fixed points and
the candidate's points, and only ``n − k`` new points are drawn.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import pdist
from scipy.stats import qmc


def min_pairwise_distance(U: np.ndarray) -> float:
    """Smallest Euclidean distance between two rows of ``U: (n, d)`` (inf for n < 2)."""
    if U.shape[0] < 2:
        return float("inf")
    return float(pdist(U).min())


def maximin_lhs(
    n: int,
    d: int,
    rng: np.random.Generator,
    *,
    n_candidates: int = 100,
    fixed: np.ndarray | None = None,
) -> np.ndarray:
    """``(n − k, d)`` new points in the unit cube, ``k = len(fixed)``.

    ``fixed: (k, d)`` points already in the design (unit cube), or ``None``. Candidates are drawn
    with ``qmc.LatinHypercube(d, seed=<int from rng>)``; ties keep the first candidate.
    """
    fixed = np.zeros((0, d)) if fixed is None else np.asarray(fixed, dtype=float).reshape(-1, d)
    m = n - fixed.shape[0]
    if m < 0:
        raise ValueError(f"{fixed.shape[0]} fixed points exceed the design size {n}")
    if m == 0:
        return np.zeros((0, d))
    best = np.zeros((m, d))
    best_dist = -1.0
    for _ in range(max(1, int(n_candidates))):
        cand = qmc.LatinHypercube(d=d, seed=int(rng.integers(0, 2**63 - 1))).random(m)
        dist = min_pairwise_distance(np.vstack([fixed, cand]))
        if dist > best_dist:
            best, best_dist = cand, dist
    return best
