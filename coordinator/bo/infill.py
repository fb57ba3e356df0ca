"""Maximising the infill criterion with CMA-ES (``cmaes.CMA``) in the unit cube.

As mlrMBO's ``"cmaes"`` infill optimiser (cmaesr) — first run from the best *observed* point,
IPOP restarts that double the population and keep the last mean — with algorithms.md's changes:
the unit cube with σ₀ = 0.25 (cmaesr: 0.5 in raw units), the box handled by ``cmaes.CMA``'s
``bounds`` (clipping, as cmaesr, after ``max_resampling`` resamples — none by default: resampling
cost a third of the time and did not help; a sample is never outside the cube), a generation cap,
and a few extra starts: the best points of one vectorised screen of uniform random points. Every ``CMA`` is seeded from the run's Generator.

Stopping per CMA-ES run: ``CMA.should_stop()`` (checked every 5 generations), the cap, the population's sd in every coordinate
below ``tol_x``, or the best value improving by less than ``tol_fun`` over ``tol_fun_gens``
generations (7; 10 before BO state version 5).
An IPOP restart is given only to the lane (start) that holds the best value found so far, and is
skipped when a run converged to the point where its previous run ended: restarting there would
only repeat the work ("fewer restarts when converged"). The restart keeps the last mean and starts
with step ``restart_sigma`` (0.05; ``sigma0`` before BO state version 5): a local search where
the run ended, which found higher maxima than a second wide search (docs/bo.md).

Speed (issue 18): a ``CMA``'s generation is sampled (:func:`_sample_population`), told
(:func:`_tell_population`) and checked (:func:`_should_stop`) by vectorised code working on the
library's own state, with the library's expressions on the same arrays, so every float is the one
``CMA.ask`` / ``tell`` / ``should_stop`` would give (tests/bo/test_same_floats.py); a ``CMA``
without those internals (another ``cmaes``) is driven through its public methods.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import math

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
    tol_fun_gens: int = 7  # the generations over which the best value must improve by tol_fun (10 before v5)
    restart_sigma: float | None = 0.05  # sigma of an IPOP restart's run; None: sigma0 (the rule before v5)


@dataclass
class CMAResult:
    x: np.ndarray  # (d,) best point, unit cube
    value: float  # criterion value there
    n_evals: int
    n_generations: int


def _can_sample_population(es: CMA) -> bool:
    """Does this ``cmaes.CMA`` have the internals :func:`_sample_population` reads?"""
    return all(hasattr(es, a) for a in ("_eigen_decomposition", "_rng", "_mean", "_sigma", "_bounds", "_n_dim"))


_TELL_INTERNALS = (
    "_eigen_decomposition", "_mean", "_sigma", "_n_dim", "_popsize", "_mu", "_mu_eff", "_cc", "_c1",
    "_cmu", "_c_sigma", "_d_sigma", "_cm", "_chi_n", "_weights", "_p_sigma", "_pc", "_C", "_B", "_D",
    "_g", "_lr_adapt", "_funhist_term", "_funhist_values", "_tolfun", "_tolx", "_tolxup", "_tolconditioncov",
)
_CMA_EPS = 1e-8  # cmaes._cma._EPS
_CMA_SIGMA_MAX = 1e32  # cmaes._cma._SIGMA_MAX
_CMA_MEAN_MAX = 1e32  # cmaes._cma._MEAN_MAX
_add_reduce = np.add.reduce  # np.sum(a, axis) without its Python wrapper


def _norm_axis0(M: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(M, axis=0)`` of a real 2-D array, the same operations (numpy's
    ``ord=None`` vector-norm path: ``sqrt(add.reduce(x·x, axis))``)."""
    return np.sqrt(_add_reduce(M * M, axis=0))


def _std_axis0(X: np.ndarray) -> np.ndarray:
    """``X.std(axis=0)`` of a float64 ``(k, d)`` array, the same operations as numpy's ``_var``
    / ``_std`` (mean by ``add.reduce`` / k, squared deviations, ``add.reduce`` / k, ``sqrt``)
    without their Python-level bookkeeping."""
    k = X.shape[0]
    m = _add_reduce(X, axis=0, keepdims=True)
    np.true_divide(m, k, out=m)
    x = np.subtract(X, m)
    np.square(x, out=x)
    r = _add_reduce(x, axis=0)
    np.true_divide(r, k, out=r)
    return np.sqrt(r, out=r)


def _tell_constants(es: CMA) -> tuple[object, ...]:
    """What ``CMA.tell`` recomputes every generation from constants: ``np.sum(weights)`` (the
    same float) and the mask ``weights >= 0``."""
    return np.sum(es._weights), es._weights >= 0


def _can_tell_population(es: CMA) -> bool:
    """Does this ``cmaes.CMA`` have the internals :func:`_tell_population` updates (and no
    learning-rate adaptation, which it does not do)?"""
    return all(hasattr(es, a) for a in _TELL_INTERNALS) and not es._lr_adapt


def _tell_population(es: CMA, X: np.ndarray, losses: np.ndarray, consts: tuple[object, ...] | None = None) -> None:
    """``es.tell(list(zip(X, losses)))``, float for float, for a ``(k, d)`` population and its
    ``(k,)`` losses (finite; lower is better).

    Why: ``CMA.tell`` checks every solution with its own ``np.all(np.abs(x) < 1e32)`` and sorts a
    list of tuples; with the rest of its per-call overhead that was ~0.3 ms a generation, the
    largest part of a proposal after the batched sampling (docs/bo.md). Here the checks are one
    vectorised test, the sort is a stable ``argsort`` of the same losses (the same order as
    ``list.sort``'s stable sort on them), and every update of ``cmaes`` 0.13's ``tell`` (mean,
    step size, evolution paths, covariance, the function-value history that ``should_stop``
    reads) is the same expression on the same arrays, so the CMA-ES state after it is bit for
    bit the library's (tested against ``CMA.tell`` in ``tests/bo/test_design_infill.py``).
    ``consts`` is :func:`_tell_constants` of ``es`` (computed here when omitted).
    """
    if not (X.max() < _CMA_MEAN_MAX and X.min() > -_CMA_MEAN_MAX):  # all |x| < 1e32, no NaN
        es.tell([(x, float(v)) for x, v in zip(X, losses)])  # the library raises its own error
        return
    sum_w, w_nonneg = consts if consts is not None else _tell_constants(es)
    es._g += 1
    order = np.argsort(losses, kind="stable")
    funhist_idx = 2 * (es._g % es._funhist_term)
    es._funhist_values[funhist_idx] = losses[order[0]]
    es._funhist_values[funhist_idx + 1] = losses[order[-1]]

    B, D = _eigen_decomposition(es)
    es._B, es._D = None, None

    x_k = X[order]  # ~ N(m, σ^2 C)
    y_k = (x_k - es._mean) / es._sigma  # ~ N(0, C)

    # Selection and recombination
    mu = es._mu
    y_w = _add_reduce(y_k[:mu].T * es._weights[:mu], axis=1)  # eq.41 (np.sum is this reduce)
    es._mean += es._cm * es._sigma * y_w

    # Step-size control
    C_2 = B.dot(np.diag(1 / D)).dot(B.T)  # C^(-1/2) = B D^(-1) B^T
    c_sigma = es._c_sigma
    es._p_sigma = (1 - c_sigma) * es._p_sigma + math.sqrt(c_sigma * (2 - c_sigma) * es._mu_eff) * C_2.dot(y_w)

    p_sigma = es._p_sigma
    norm_p_sigma = np.sqrt(p_sigma.dot(p_sigma))  # what np.linalg.norm does for a 1-D float array
    es._sigma *= np.exp((c_sigma / es._d_sigma) * (norm_p_sigma / es._chi_n - 1))
    es._sigma = min(es._sigma, _CMA_SIGMA_MAX)

    # Covariance matrix adaption
    n_dim = es._n_dim
    h_sigma_cond_left = norm_p_sigma / math.sqrt(1 - (1 - c_sigma) ** (2 * (es._g + 1)))
    h_sigma_cond_right = (1.4 + 2 / (n_dim + 1)) * es._chi_n
    h_sigma = 1.0 if h_sigma_cond_left < h_sigma_cond_right else 0.0  # (p.28)

    cc = es._cc
    es._pc = (1 - cc) * es._pc + h_sigma * math.sqrt(cc * (2 - cc) * es._mu_eff) * y_w  # (eq.45)

    weights = es._weights
    w_io = weights * np.where(  # (eq.46)
        w_nonneg,
        1,
        n_dim / (_norm_axis0(C_2.dot(y_k.T)) ** 2 + _CMA_EPS),
    )

    delta_h_sigma = (1 - h_sigma) * cc * (2 - cc)  # (p.28)

    # (eq.47)
    pc = es._pc
    rank_one = pc[:, None] * pc[None, :]  # np.outer's own expression
    # the einsum "...i,...j->...ij" of the library sums nothing: each entry is one product
    rank_mu = _add_reduce(w_io.reshape(-1, 1, 1) * (y_k[:, :, None] * y_k[:, None, :]), axis=0)
    es._C = (
        (1 + es._c1 * delta_h_sigma - es._c1 - es._cmu * sum_w) * es._C
        + es._c1 * rank_one
        + es._cmu * rank_mu
    )


try:  # numpy's own LAPACK gufunc behind np.linalg.eigh (its Python wrapper costs ~5 µs a call)
    from numpy.linalg import _umath_linalg

    _EIGH_LO = _umath_linalg.eigh_lo
except (ImportError, AttributeError):  # pragma: no cover - another numpy: use np.linalg.eigh
    _EIGH_LO = None


def _raise_nonconvergence(err: object, flag: object) -> None:
    raise np.linalg.LinAlgError("Eigenvalues did not converge")


def _eigh(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.linalg.eigh(C)`` of a float64 matrix: the same gufunc call, errors raised alike."""
    if _EIGH_LO is None:  # pragma: no cover
        return np.linalg.eigh(C)
    with np.errstate(call=_raise_nonconvergence, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _EIGH_LO(C, signature="d->dd")


def _eigen_decomposition(es: CMA) -> tuple[np.ndarray, np.ndarray]:
    """``es._eigen_decomposition()`` of ``cmaes`` 0.13 (the same operations; caches ``B``, ``D``
    on ``es`` and symmetrises ``C`` as it does), calling :func:`_eigh`."""
    if es._B is not None and es._D is not None:
        return es._B, es._D
    es._C = (es._C + es._C.T) / 2
    D2, B = _eigh(es._C)
    D = np.sqrt(np.where(D2 < 0, _CMA_EPS, D2))
    es._C = np.dot(np.dot(B, np.diag(D**2)), B.T)
    es._B, es._D = B, D
    return B, D


def _should_stop(es: CMA) -> bool:
    """``es.should_stop()`` of ``cmaes`` 0.13: the same tests on the same floats, in the same order
    (function-value range, tolx, divergence, no-effect coordinate and axis, condition number),
    with :func:`_eigen_decomposition` and without the wrappers of ``np.all`` / ``np.max``."""
    B, D = _eigen_decomposition(es)
    dC = es._C.diagonal()
    if es._g > es._funhist_term and es._funhist_values.max() - es._funhist_values.min() < es._tolfun:
        return True
    if (es._sigma * dC < es._tolx).all() and (es._sigma * es._pc < es._tolx).all():
        return True
    if es._sigma * D.max() > es._tolxup:
        return True
    mean = es._mean
    if (mean == mean + (0.2 * es._sigma * np.sqrt(dC))).any():
        return True
    i = es._g % es._n_dim
    if (mean == mean + (0.1 * es._sigma * D[i] * B[:, i])).all():
        return True
    return bool(D.max() / D.min() > es._tolconditioncov)


def _sample_population(es: CMA, own_eigen: bool = False) -> np.ndarray:
    """One generation's samples, bit for bit what ``es.ask()`` returns called
    ``es.population_size`` times with no resampling (``n_max_resampling = 0``).

    Why: ``CMA.ask()`` draws one sample per call and rebuilds ``B·diag(D)`` each time, ~40 µs a
    sample, which was a third of a proposal's time (docs/bo.md). Here the matrix is built once,
    the normal draws come from the same ``RandomState`` in one call (the same stream: the
    legacy generator fills arrays value by value), each sample's ``B·diag(D)·z`` is the same
    BLAS matrix-vector product (one ``matmul`` over the stack of draws: a gemv per sample), and
    the shift, scale and clip to the box are the same element-wise operations, so a run's
    proposals do not change (tested against ``CMA.ask`` in ``tests/bo/test_design_infill.py``).
    Reads ``cmaes`` internals (checked by :func:`_can_sample_population`; without them the lane
    falls back to ``ask``). ``own_eigen``: decompose ``C`` with :func:`_eigen_decomposition`
    (the library's steps, without ``np.linalg.eigh``'s wrapper) instead of the library's method.
    """
    B, D = _eigen_decomposition(es) if own_eigen else es._eigen_decomposition()
    BD = B.dot(np.diag(D))
    n, k = es._n_dim, es.population_size
    Z = es._rng.randn(k, n)
    # each row BD·Z[i] as its own matrix-vector product: matmul over a stack of column vectors
    # calls the same BLAS gemv as ``BD.dot(Z[i])`` row by row (a plain ``Z @ BD.T`` is a gemm,
    # whose sums are ordered differently)
    Y = np.matmul(BD, Z[:, :, None])[:, :, 0]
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
        self._new_run(mean, None, settings.sigma0, rng)

    def _new_run(self, mean: np.ndarray, popsize: int | None, sigma: float, rng: np.random.Generator) -> None:
        d = mean.shape[0]
        self.es = CMA(
            mean=mean,
            sigma=sigma,
            bounds=np.tile([0.0, 1.0], (d, 1)),
            seed=int(rng.integers(0, 2**31 - 1)),
            population_size=popsize,
            n_max_resampling=self.settings.max_resampling,
        )
        self.gens = 0
        self.history: list[float] = []
        # checked once per CMA object (24 hasattr calls cost more than a generation's update)
        self.batch_ask = self.settings.max_resampling == 0 and _can_sample_population(self.es)
        self.batch_tell = _can_tell_population(self.es)
        self.tell_consts = _tell_constants(self.es) if self.batch_tell else None

    def ask(self) -> np.ndarray:
        if self.batch_ask:
            return _sample_population(self.es, own_eigen=self.batch_tell)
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
        losses = np.where(np.isfinite(vals), -vals, 1e300)
        if self.batch_tell:
            _tell_population(self.es, X, losses, self.tell_consts)
        else:
            self.es.tell([(x, float(v)) for x, v in zip(X, losses)])
        self.gens += 1
        best = float(vals.max())
        self.history.append(best if not self.history else max(best, self.history[-1]))
        converged = bool((_std_axis0(X) < st.tol_x).all()) or (
            len(self.history) > st.tol_fun_gens and self.history[-1] - self.history[-1 - st.tol_fun_gens] < st.tol_fun
        )
        stop = converged or self.gens >= cap or (
            self.gens % 5 == 0 and (_should_stop(self.es) if self.batch_tell else self.es.should_stop())
        )
        if not stop:
            return True
        end = np.clip(self.es.mean, 0.0, 1.0)
        same = any(float(np.max(np.abs(end - e))) < 1e-2 for e in ends)
        ends.append(end)
        slack = 0.0 if st.restart_only_best else st.tol_fun
        leading = self.history[-1] >= global_best - slack
        if self.restarts_left == 0 or same or not leading:
            return False
        # IPOP: double the population, keep the last mean (as cmaesr); since state version 5 the
        # restart searches locally around that mean (restart_sigma, default 0.05 < sigma0 = 0.25)
        self.restarts_left -= 1
        sigma = st.sigma0 if st.restart_sigma is None else st.restart_sigma
        self._new_run(end, 2 * self.es.population_size, sigma, rng)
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
        allX = np.concatenate(pops) if len(pops) > 1 else pops[0]  # np.vstack of (k, d) arrays
        allv = np.asarray(f(allX), dtype=float)
        n_evals += allX.shape[0]
        n_gens += len(lanes)
        i = int(allv.argmax())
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
