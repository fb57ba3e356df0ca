"""Synthetic sibling problems whose shared and unshared structure is known (for transfer tests).

A :class:`Landscape` is a success probability on the unit cube of a search space: the maximum of
a few Gaussian peaks over a subset of *relevant* coordinates, above a floor; an evaluation is
``100·Binomial(attempts, p)/attempts`` (the farm's score: success % of noisy grasp attempts).

:func:`sibling_family` draws, from one seed, a **target** and three kinds of **source**:

- ``matched``: the target's landscape with its optimum moved by a little (sd ``jitter`` per
  relevant coordinate), its height and width changed — a sibling object whose good region transfers;
- ``decoy``: the same two peaks with their heights swapped — its optimum is the target's
  *secondary* peak (height 0.45 on the target), so its runs point somewhere that looks
  good on the target at first and is not its best: misleading;
- ``unrelated``: one peak at an independent random place over other relevant coordinates.

Every random choice comes from ``numpy.random.default_rng(seed)``; the same seed gives the same
family.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Landscape", "Peak", "SiblingFamily", "sibling_family"]


@dataclass(frozen=True)
class Peak:
    """``height · exp(−½ Σ_j ((u_j − centre_j)/width)²)`` over the coordinates ``dims``."""

    centre: tuple[float, ...]
    dims: tuple[int, ...]
    width: float
    height: float


@dataclass(frozen=True)
class Landscape:
    """Success probability ``p(u) = floor + (1 − floor)·max_k peak_k(u)`` on ``[0, 1]^d``."""

    d: int
    peaks: tuple[Peak, ...]
    floor: float = 0.02

    def p(self, U: np.ndarray) -> np.ndarray:
        """``U: (n, d)`` or ``(d,)`` unit-cube points -> ``(n,)`` (or a float) success probabilities."""
        U = np.asarray(U, dtype=float)
        one = U.ndim == 1
        U = np.atleast_2d(U)
        best = np.zeros(U.shape[0])
        for pk in self.peaks:
            z = (U[:, list(pk.dims)] - np.array(pk.centre)) / pk.width
            best = np.maximum(best, pk.height * np.exp(-0.5 * np.sum(z * z, axis=1)))
        out = self.floor + (1.0 - self.floor) * best
        return float(out[0]) if one else out

    def score(self, u: np.ndarray, rng: np.random.Generator, attempts: int = 15) -> float:
        """One noisy evaluation: ``100·Binomial(attempts, p(u))/attempts``."""
        return 100.0 * float(rng.binomial(attempts, self.p(u))) / attempts

    @property
    def best_u(self) -> np.ndarray:
        """The highest peak's centre (other coordinates 0.5): the optimum up to the floor."""
        pk = max(self.peaks, key=lambda q: q.height)
        u = np.full(self.d, 0.5)
        u[list(pk.dims)] = pk.centre
        return u


@dataclass(frozen=True)
class SiblingFamily:
    target: Landscape
    matched: Landscape
    decoy: Landscape
    unrelated: Landscape

    def source(self, kind: str) -> Landscape:
        if kind not in ("matched", "decoy", "unrelated"):
            raise ValueError(f"unknown source kind {kind!r}; use matched, decoy or unrelated")
        return getattr(self, kind)


def sibling_family(
    seed: int, d: int = 9, n_relevant: int = 3, width: float = 0.2, jitter: float = 0.04
) -> SiblingFamily:
    """A target and its matched / decoy / unrelated sources (see the module docstring).

    The target: main peak (height 0.95, ``width``) at a random centre in ``[0.15, 0.85]`` over
    ``n_relevant`` random coordinates, a secondary peak (0.45, width·1.2) at least 0.5 away
    (Euclidean, over those coordinates).
    """
    rng = np.random.default_rng(seed)
    dims = tuple(int(i) for i in np.sort(rng.choice(d, n_relevant, replace=False)))
    c_main = rng.uniform(0.15, 0.85, n_relevant)
    while True:
        c_dec = rng.uniform(0.15, 0.85, n_relevant)
        if np.linalg.norm(c_dec - c_main) >= 0.5:
            break
    t = lambda c: tuple(float(v) for v in c)  # noqa: E731
    target = Landscape(d, (Peak(t(c_main), dims, width, 0.95), Peak(t(c_dec), dims, width * 1.2, 0.45)))
    c_m = np.clip(c_main + rng.normal(0.0, jitter, n_relevant), 0.0, 1.0)
    matched = Landscape(d, (Peak(t(c_m), dims, width * 1.15, 0.85), Peak(t(c_dec), dims, width * 1.2, 0.45)))
    c_d = np.clip(c_dec + rng.normal(0.0, jitter, n_relevant), 0.0, 1.0)
    decoy = Landscape(d, (Peak(t(c_main), dims, width, 0.3), Peak(t(c_d), dims, width * 1.2, 0.9)))
    dims_u = tuple(int(i) for i in np.sort(rng.choice(d, n_relevant, replace=False)))
    c_u = rng.uniform(0.15, 0.85, n_relevant)
    unrelated = Landscape(d, (Peak(t(c_u), dims_u, width, 0.9),))
    return SiblingFamily(target=target, matched=matched, decoy=decoy, unrelated=unrelated)
