"""Dudewicz–van der Meulen entropy test of uniformity on [0, 1] (R uniftest's ``dudewicz.unif.test``).

Statistic (``docs/algorithms.md``, "Bounds reduction", step 2): sort ``x`` (n values), window
``m`` (``n // 2``: n/2 for even n, floor(n/2) for odd n), pad below with x(1) and above with x(n)::

    H = -(1/n) * sum_i log2( (n / (2m)) * (x(i+m) - x(i-m)) ),   indices clipped to 1..n

A zero spacing (ties) gives H = +inf. Large H means far from uniform. The p-value is the fraction
of ``nrepl`` Monte-Carlo samples of n iid U(0, 1) whose H is strictly greater than the observed H
(no +1 correction), so H = +inf gives p = 0.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from shared.errors import MetaLearningError

#: the Monte-Carlo replicates are drawn in chunks of at most this many numbers
_CHUNK_ELEMENTS = 4_000_000


def _as_sample(x: ArrayLike) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise MetaLearningError(f"the DvdM test needs a 1-D sample, got shape {a.shape}")
    if a.size < 2:
        raise MetaLearningError(f"the DvdM test needs at least 2 values, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise MetaLearningError("the DvdM test sample contains NaN or infinite values")
    return a


def _window(n: int, m: int | None) -> int:
    if m is None:
        return n // 2
    if not isinstance(m, (int, np.integer)) or m < 1:
        raise MetaLearningError(f"DvdM window m must be a positive integer, got {m!r}")
    return int(m)


def _statistic_sorted(xs: np.ndarray, m: int) -> np.ndarray:
    """``xs: (r, n)`` rows sorted ascending -> ``(r,)`` statistics H."""
    n = xs.shape[1]
    i = np.arange(n)
    spacing = xs[:, np.minimum(i + m, n - 1)] - xs[:, np.maximum(i - m, 0)]
    with np.errstate(divide="ignore"):
        logs = np.log2((n / (2.0 * m)) * spacing)  # log2(0) = -inf -> H = +inf
    return -logs.mean(axis=1)


def dudewicz_van_der_meulen(x: ArrayLike, m: int | None = None) -> float:
    """The DvdM statistic H of a sample ``x: (n,)``, n >= 2 (window ``m``, default ``n // 2``)."""
    a = _as_sample(x)
    return float(_statistic_sorted(np.sort(a)[None, :], _window(a.size, m))[0])


def dvdm_pvalue(
    x: ArrayLike,
    nrepl: int = 2000,
    *,
    rng: np.random.Generator | int,
    m: int | None = None,
) -> tuple[float, float]:
    """``(H, p)``: the DvdM statistic of ``x: (n,)`` and its Monte-Carlo p-value under U(0, 1).

    ``p`` = (number of ``nrepl`` U(0,1) samples of size n with H strictly greater) / nrepl.
    ``rng``: a ``numpy.random.Generator`` or an integer seed (required: the p-value is random).
    The replicates are vectorised (drawn as an ``(nrepl, n)`` array, in chunks for large n).
    """
    a = _as_sample(x)
    n = a.size
    mm = _window(n, m)
    if not isinstance(nrepl, (int, np.integer)) or nrepl < 1:
        raise MetaLearningError(f"nrepl must be a positive integer, got {nrepl!r}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    h = float(_statistic_sorted(np.sort(a)[None, :], mm)[0])
    greater = 0
    rows_per_chunk = max(1, _CHUNK_ELEMENTS // n)
    done = 0
    while done < nrepl:
        r = min(rows_per_chunk, nrepl - done)
        z = np.sort(gen.random((r, n)), axis=1)
        greater += int(np.count_nonzero(_statistic_sorted(z, mm) > h))
        done += r
    return h, greater / int(nrepl)


def dvdm_subset_pvalue(
    x: ArrayLike,
    pool: ArrayLike,
    nrepl: int = 2000,
    *,
    rng: np.random.Generator | int,
    m: int | None = None,
) -> tuple[float, float]:
    """``(H, p)``: is the subset ``x: (n,)`` less uniform than a random n-subset of ``pool: (N,)``?

    The reference distribution of H is that of ``nrepl`` random subsets of size n drawn without
    replacement from ``pool`` (which should contain ``x``: e.g. ``x`` = the best n iterations of
    a BO run, ``pool`` = all its N iterations). Unlike :func:`dvdm_pvalue` (reference: n iid
    U(0, 1)), this does not call a sample non-uniform merely because the optimiser sampled
    unevenly (BO infill points cluster round the incumbent): only the *selection by score*
    can make it significant. Permutation p-value with the +1 correction,
    ``p = (1 + #{H_subset >= H}) / (1 + nrepl)``, valid with ties (H = +inf on both sides).
    """
    a = _as_sample(x)
    b = _as_sample(pool)
    n, big_n = a.size, b.size
    if n > big_n:
        raise MetaLearningError(f"the subset ({n} values) cannot be larger than the pool ({big_n})")
    mm = _window(n, m)
    if not isinstance(nrepl, (int, np.integer)) or nrepl < 1:
        raise MetaLearningError(f"nrepl must be a positive integer, got {nrepl!r}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    h = float(_statistic_sorted(np.sort(a)[None, :], mm)[0])
    at_least = 0
    rows_per_chunk = max(1, _CHUNK_ELEMENTS // big_n)
    done = 0
    while done < nrepl:
        r = min(rows_per_chunk, nrepl - done)
        idx = np.argsort(gen.random((r, big_n)), axis=1)[:, :n]  # r random n-subsets
        z = np.sort(b[idx], axis=1)
        at_least += int(np.count_nonzero(_statistic_sorted(z, mm) >= h))
        done += r
    return h, (1 + at_least) / (1 + int(nrepl))
