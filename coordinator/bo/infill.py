"""Maximising the infill criterion with CMA-ES (``cmaes.CMA``) in the unit cube.

As mlrMBO's ``"cmaes"`` infill optimiser (cmaesr) — first run from the best *observed* point,
IPOP restarts that double the population and keep the last mean — with algorithms.md's changes:
the unit cube with σ₀ = 0.25 (cmaesr: 0.5 in raw units), the box handled by ``cmaes.CMA``'s
``bounds`` (clipping, as cmaesr, after ``max_resampling`` resamples — none by default: resampling
cost a third of the time and did not help; a sample is never outside the cube), a generation cap,
and a few extra starts: the best points of one vectorised screen of uniform random points. Every ``CMA`` is seeded from the run's Generator.

Stopping per CMA-ES run: ``CMA.should_stop()`` (checked every 5 generations), the cap, the population's sd in every coordinate
below ``tol_x``, or the best value improving by less than ``tol_fun`` over 10 generations.
An IPOP restart is given only to the lane (start) that holds the best value found so far, and is
skipped when a run converged to the point where its previous run ended: restarting there would
only repeat the work ("fewer restarts when converged").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from cmaes import CMA


@dataclass(frozen=True)
class CMASettings:
    sigma0: float = 0.25
    ipop_restarts: int = 1
    random_starts: int = 1
    max_generations: int | None = None  # None: 100·d
    tol_fun: float = 5e-2  # on log EQI: 5 % of EQI
    tol_x: float = 1e-2
    max_resampling: int = 0  # cmaes resamples this often, then clips; 0 = clip at once
    screen_size: int = 500
    snap_bounds: float = 0.0  # > 0: greedy face search from the best point (see _snap_to_faces)
    restart_only_best: bool = True  # False: every lane within tol_fun of the best value


@dataclass
class CMAResult:
    x: np.ndarray  # (d,) best point, unit cube
    value: float  # criterion value there
    n_evals: int
    n_generations: int


def _can_sample_population(es: CMA) -> bool:
    """Does this ``cmaes.CMA`` have the internals :func:`_sample_population` reads?"""
    return all(hasattr(es, a) for a in ("_eigen_decomposition", "_rng", "_mean", "_sigma", "_bounds", "_n_dim"))


def _sample_population(es: CMA) -> np.ndarray:
    """One generation's samples, bit for bit what ``es.ask()`` returns called
    ``es.population_size`` times with no resampling (``n_max_resampling = 0``).

    Why: ``CMA.ask()`` draws one sample per call and rebuilds ``B·diag(D)`` each time, ~40 µs a
    sample, which was a third of a proposal's time (docs/bo.md). Here the matrix is built once,
    the normal draws come from the same ``RandomState`` in one call (the same stream: the
    legacy generator fills arrays value by value), each sample's ``B·diag(D)·z`` is the same
    matrix-vector product, and the shift, scale and clip to the box are the same element-wise
    operations, so a run's proposals do not change (tested against ``CMA.ask`` in
    ``tests/bo/test_design_infill.py``). Reads ``cmaes`` internals (checked by
    :func:`_can_sample_population`; without them the lane falls back to ``ask``).
    """
    B, D = es._eigen_decomposition()
    BD = B.dot(np.diag(D))
    n, k = es._n_dim, es.population_size
    Z = es._rng.randn(k, n)
    Y = np.empty((k, n))
    for i in range(k):
        Y[i] = BD.dot(Z[i])
    X = es._mean + es._sigma * Y
    if es._bounds is not None:
        lo, hi = es._bounds[:, 0], es._bounds[:, 1]
        X = np.where(X < lo, lo, X)
        X = np.where(X > hi, hi, X)
    return X


class _Lane:
    """One start's chain of CMA-ES runs (the first, then its IPOP restarts)."""

    def __init__(self, mean: np.ndarray, settings: CMASettings, rng: np.random.Generator) -> None:
        self.settings = settings
        self.restarts_left = settings.ipop_restarts
        self._new_run(mean, None, rng)

    def _new_run(self, mean: np.ndarray, popsize: int | None, rng: np.random.Generator) -> None:
        d = mean.shape[0]
        self.es = CMA(
            mean=mean,
            sigma=self.settings.sigma0,
            bounds=np.tile([0.0, 1.0], (d, 1)),
            seed=int(rng.integers(0, 2**31 - 1)),
            population_size=popsize,
            n_max_resampling=self.settings.max_resampling,
        )
        self.gens = 0
        self.history: list[float] = []

    def ask(self) -> np.ndarray:
        if self.settings.max_resampling == 0 and _can_sample_population(self.es):
            return _sample_population(self.es)
        return np.array([self.es.ask() for _ in range(self.es.population_size)])

    def tell(
        self,
        X: np.ndarray,
        vals: np.ndarray,
        cap: int,
        rng: np.random.Generator,
        global_best: float,
        ends: list[np.ndarray],
    ) -> bool:
        """Update with the generation's values; returns False when this lane has finished.

        A stopped run gets its IPOP restart only while the lane holds the best value found by any
        lane (within ``tol_fun``, or exactly with ``restart_only_best``: restarting a lane stuck
        in a worse basin, or a second lane level with the first, rarely pays) and unless it ended within
        0.01 (unit cube, max-norm) of where an earlier run of any lane ended (``ends``, shared).
        """
        st = self.settings
        # cmaes minimises; -inf (EQI = 0) becomes a large finite loss, ranked last
        self.es.tell([(x, float(-v) if np.isfinite(v) else 1e300) for x, v in zip(X, vals)])
        self.gens += 1
        best = float(np.max(vals))
        self.history.append(best if not self.history else max(best, self.history[-1]))
        converged = bool(np.all(X.std(axis=0) < st.tol_x)) or (
            len(self.history) > 10 and self.history[-1] - self.history[-11] < st.tol_fun
        )
        stop = converged or self.gens >= cap or (self.gens % 5 == 0 and self.es.should_stop())
        if not stop:
            return True
        end = np.clip(self.es.mean, 0.0, 1.0)
        same = any(float(np.max(np.abs(end - e))) < 1e-2 for e in ends)
        ends.append(end)
        slack = 0.0 if st.restart_only_best else st.tol_fun
        leading = self.history[-1] >= global_best - slack
        if self.restarts_left == 0 or same or not leading:
            return False
        # IPOP: double the population, keep the last mean (as cmaesr)
        self.restarts_left -= 1
        self._new_run(end, 2 * self.es.population_size, rng)
        return True


def maximise(
    f: Callable[[np.ndarray], np.ndarray],
    x_start: np.ndarray,
    rng: np.random.Generator,
    settings: CMASettings = CMASettings(),
    screen: np.ndarray | None = None,
) -> CMAResult:
    """Maximise ``f`` over ``[0, 1]^d``.

    ``f: (m, d) -> (m,)`` is vectorised; the CMA-ES runs of all starts advance in lockstep so
    that one call of ``f`` scores every start's population. ``-inf`` is allowed (ranked last).
    ``x_start: (d,)`` the first start (the best observed point). The other starts are the best
    of ``screen_size`` uniform random points (``random_starts`` of them, distinct), i.e. random
    starts made useful by one vectorised screening. ``rng`` is consumed: the screen and one int
    seed per ``CMA``.
    """
    x_start = np.asarray(x_start, dtype=float).reshape(-1)
    d = x_start.shape[0]
    cap = settings.max_generations or 100 * d
    # x_start is where the first run starts, not a candidate: where the criterion is flat (a GP
    # whose ML fit is pure noise gives the same EQI everywhere) the incumbent would win every tie
    # and be re-proposed forever; the best *sampled* point is returned instead.
    best_x, best_v = x_start.copy(), -np.inf
    n_evals, n_gens = 0, 0
    starts = [x_start]
    if settings.random_starts > 0:
        R = rng.random((max(settings.screen_size, settings.random_starts), d))
        rv = np.asarray(f(R), dtype=float)
        n_evals += R.shape[0]
        order = np.argsort(-rv, kind="stable")
        if rv[order[0]] > best_v:
            best_v, best_x = float(rv[order[0]]), R[order[0]].copy()
        starts += [R[i] for i in order[: settings.random_starts]]
    lanes = [_Lane(np.clip(s, 0.0, 1.0), settings, rng) for s in starts]
    ends: list[np.ndarray] = []
    while lanes:
        pops = [lane.ask() for lane in lanes]
        allX = np.vstack(pops)
        allv = np.asarray(f(allX), dtype=float)
        n_evals += allX.shape[0]
        n_gens += len(lanes)
        i = int(np.argmax(allv))
        if allv[i] > best_v:
            best_v, best_x = float(allv[i]), allX[i].copy()
        keep = []
        k = 0
        for lane, X in zip(lanes, pops):
            vals = allv[k : k + X.shape[0]]
            k += X.shape[0]
            if lane.tell(X, vals, cap, rng, best_v, ends):
                keep.append(lane)
        lanes = keep
    if settings.snap_bounds > 0.0 and np.isfinite(best_v):
        best_x, best_v, k = _snap_to_faces(f, best_x, best_v, settings.snap_bounds)
        n_evals += k
    return CMAResult(x=best_x, value=best_v, n_evals=n_evals, n_generations=n_gens)


def _snap_to_faces(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, v: float, width: float
) -> tuple[np.ndarray, float, int]:
    """Greedy search over the box's faces near ``x``: returns ``(x, f(x), evaluations)``.

    Each round tries, in one vectorised call, every coordinate of ``x`` within ``width`` of a
    bound (and not on it) moved onto that bound, plus all of them at once; the best move is
    kept if it improves ``f`` strictly, else the search stops. Why: ``cmaes.CMA`` handles the box
    by resampling and only then clipping, so its samples almost never lie *on* a face, while a
    GP criterion's maximum often does (the predictive sd grows towards the box's faces and
    corners; gradient-based optimisers such as L-BFGS-B end there on active bounds).
    """
    x = x.copy()
    n_evals = 0
    for _ in range(x.shape[0]):
        dist = np.minimum(x, 1.0 - x)
        idx = np.flatnonzero((dist > 0.0) & (dist < width))
        if idx.size == 0:
            break
        target = np.where(x[idx] < 0.5, 0.0, 1.0)
        C = np.repeat(x[None, :], idx.size + (1 if idx.size > 1 else 0), axis=0)
        C[np.arange(idx.size), idx] = target
        if idx.size > 1:
            C[-1, idx] = target
        vals = np.asarray(f(C), dtype=float)
        n_evals += C.shape[0]
        i = int(np.argmax(vals))
        if not vals[i] > v:
            break
        x, v = C[i].copy(), float(vals[i])
    return x, v, n_evals
