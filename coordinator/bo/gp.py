"""Gaussian-process surrogates with a scikit-learn-style interface.

Two estimators, selected by :attr:`coordinator.bo.config.BOConfig.kernel` (never a silent
substitute for one another):

- :class:`MaternProductGP` (``kernel="matern32"``, default): our own exact GP, as DiceKriging's
  ``km`` configured by mlrMBO for a noisy objective (algorithms.md, "Surrogate"):
  tensor-product Matérn 3/2 ``k(x,x') = σ² Π_j (1 + √3|h_j|/θ_j) exp(−√3|h_j|/θ_j)``, constant
  mean by generalised least squares, homoscedastic nugget τ² via ``α = σ²/(σ²+τ²)`` with the total
  variance ``v = σ²+τ²`` concentrated out of the likelihood, ``θ_j ∈ [1e-10, 2·range_j]``,
  ``α ∈ [0, 1−1e-8]``; ~20 random starts evaluated in one batch, the best refined by L-BFGS-B with
  the analytic gradient. With ``prior=GPPrior(...)`` the same search maximises likelihood × weak
  log-normal priors on θ and on τ²/σ² (MAP; the engine's default, ``BOConfig.gp_fit="map"`` —
  a deliberate deviation from DiceKriging, see docs/bo.md).
- :class:`SklearnARDGP` (``kernel="sklearn_ard_matern"``): scikit-learn's
  ``GaussianProcessRegressor`` with ``ConstantKernel · Matern(ARD, nu=1.5) + WhiteKernel`` — a
  Matérn of one scaled distance, not a product over dimensions.

Both: ``fit(X, y)`` with ``X: (n, d)`` points (the BO engine passes the unit cube) and
``y: (n,)`` values to *minimise* (the engine passes ``y = −score``); ``predict(X) -> (mean, sd)``
in the units of ``y``, where ``sd`` is the predictive sd of a *noisy observation*,
``s²(x) = σ² + τ² − c(x)ᵀC⁻¹c(x)`` (simple-kriging form, as mlr's ``regr.km`` predicts);
``nugget_`` is τ² in the units of ``y²``; ``condition(X, y)`` returns a copy that keeps the fitted
hyperparameters and conditions on other data (kriging believer).

Outputs are standardised internally (``(y − mean)/sd``) before the likelihood is maximised; the
GP with a GLS constant mean and concentrated variance is affine-equivariant, so this is
equivalent to DiceKriging's unscaled fit and only helps the numerics. Every prediction and
``nugget_`` is returned in the original units.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import LinAlgError, get_lapack_funcs, solve_triangular
from scipy.optimize import minimize

SQRT3 = math.sqrt(3.0)
THETA_MIN = 1e-10
ALPHA_MAX = 1.0 - 1e-8
_JITTER = 1e-10  # added to the diagonal of the correlation matrix for a stable Cholesky


def _as_generator(random_state: np.random.Generator | int | None) -> np.random.Generator:
    if isinstance(random_state, np.random.Generator):
        return random_state
    if random_state is None:
        raise ValueError("random_state is required (an int seed or a numpy Generator)")
    return np.random.default_rng(random_state)


def _standardise(y: np.ndarray) -> tuple[np.ndarray, float, float]:
    mean = float(np.mean(y))
    sd = float(np.std(y))
    if not sd > 0.0:
        sd = 1.0
    return (y - mean) / sd, mean, sd


def matern32_product_corr(A: np.ndarray) -> np.ndarray:
    """Correlation from scaled distances ``A = √3|h|/θ`` of shape ``(..., d)`` -> ``(...)``.

    ``Π_j (1 + a_j) exp(−a_j)`` computed as ``exp(−Σ a_j) · Π_j (1 + a_j)``. The reference
    form; the engine computes the same floats from the dimension-major layout with
    :func:`matern32_product_corr_dmajor`.
    """
    return np.exp(-A.sum(axis=-1)) * np.prod(1.0 + A, axis=-1)


def _sum_axis0_as_last(A: np.ndarray) -> np.ndarray:
    """``A: (d, ...)`` -> ``(...)``: bit for bit ``np.sum(B, axis=-1)`` for ``B = moveaxis(A, 0, -1)``
    stored C-contiguous, without the slow short inner loop.

    numpy sums a contiguous reduction axis of length ``d`` by its pairwise kernel
    (``pairwise_sum`` in numpy's ``loops_utils.h.src``): below 8 terms left to right; up to 128 in
    8 running partial sums combined as ``((r0+r1)+(r2+r3))+((r4+r5)+(r6+r7))``, then the rest
    left to right; above that two halves split at a multiple of 8. Here each term is a whole
    slab ``A[j]``, so every output element is added in that very order (the leading ``0 +`` of
    the reduction's identity only changes a ``−0.0`` sum, which non-negative distances never
    give). Checked against ``np.sum`` in ``tests/bo/test_gp.py``.
    """
    d = A.shape[0]
    if d < 8:
        res = A[0].copy()
        for j in range(1, d):
            res += A[j]
        return res
    if d <= 128:
        stop = d - d % 8
        if stop == 8:
            r4 = A[0:8:2] + A[1:8:2]  # r0+r1, r2+r3, r4+r5, r6+r7 with r_j = A[j]
        else:
            r = A[0:8].copy()
            for j in range(8, stop, 8):
                r += A[j : j + 8]
            r4 = r[0::2] + r[1::2]  # r0+r1, r2+r3, r4+r5, r6+r7
        res = (r4[0] + r4[1]) + (r4[2] + r4[3])
        for j in range(stop, d):
            res += A[j]
        return res
    n2 = d // 2
    n2 -= n2 % 8
    return _sum_axis0_as_last(A[:n2]) + _sum_axis0_as_last(A[n2:])


def matern32_product_corr_dmajor(AT: np.ndarray) -> np.ndarray:
    """:func:`matern32_product_corr` of ``moveaxis(AT, 0, -1)``, bit for bit, from ``AT: (d, ...)``
    (C-contiguous, dimension first): the sums and products over the ``d`` dimensions become
    ``d`` element-wise operations on whole slabs instead of a reduction over a short inner axis
    (the product is a left-to-right chain either way; the sum follows numpy's pairwise order,
    :func:`_sum_axis0_as_last`). 3-4x faster at n = 30, d = 9.
    """
    return _corr_dmajor(AT, overwrite=False)


def _corr_dmajor(AT: np.ndarray, overwrite: bool) -> np.ndarray:
    """:func:`matern32_product_corr_dmajor`; ``overwrite=True`` uses ``AT`` as scratch space."""
    E = _sum_axis0_as_last(AT)
    np.negative(E, out=E)
    np.exp(E, out=E)
    B = np.add(AT, 1.0, out=AT if overwrite else None)  # the values of 1.0 + AT
    return np.multiply(E, np.multiply.reduce(B, axis=0), out=E)


_POTRF, _POTRS = get_lapack_funcs(("potrf", "potrs"), (np.empty((1, 1)),))


def _scipy_lbfgsb_loop_known() -> bool:
    """Is this scipy's ``_minimize_lbfgsb`` the loop :func:`_lbfgsb` reproduces (scipy 1.15–1.17:
    the C ``setulb`` with ``ln_task``)? Otherwise the engine calls ``scipy.optimize.minimize``."""
    try:
        import scipy
        from scipy.optimize import _lbfgsb as lbfgsb_ext  # noqa: F401

        major, minor = (int(v) for v in scipy.__version__.split(".")[:2])
        return (major, minor) in {(1, 15), (1, 16), (1, 17)} and "ln_task" in (lbfgsb_ext.setulb.__doc__ or "")
    except Exception:  # pragma: no cover - any doubt: use minimize
        return False


_LBFGSB_FAST = _scipy_lbfgsb_loop_known()
_SCIPY_FTOL = 2.2204460492503131e-09  # scipy's default L-BFGS-B ftol


def _lbfgsb(
    fg: Callable[[np.ndarray], tuple[float, np.ndarray]],
    x0: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    maxiter: int,
    ftol: float = _SCIPY_FTOL,
) -> tuple[np.ndarray, float]:
    """``minimize(fg, x0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
    options={"maxiter": maxiter, "ftol": ftol})`` -> ``(res.x, res.fun)``, the same iterates.

    Why: at n = 30 the likelihood costs ~0.1 ms, and ``minimize``'s wrappers (``MemoizeJac``,
    ``ScalarFunction``, bounds standardisation, the result object) cost about half as much again
    per evaluation. This is scipy 1.15–1.17's own ``_minimize_lbfgsb`` loop around its ``setulb``
    (default ``maxcor`` 10, ``ftol`` 2.2e-9, ``gtol`` 1e-5, ``maxls`` 20, ``maxfun`` 15000; finite
    bounds on every variable) with the same evaluation points: ``x0`` clipped into the box and
    evaluated once, then wherever ``setulb`` asks, the previous values reused when it asks at
    the same point. Checked against ``minimize`` in ``tests/bo/test_gp.py``; any other scipy
    uses ``minimize`` itself.
    """
    if not _LBFGSB_FAST:
        options: dict[str, Any] = {"maxiter": maxiter}
        if ftol != _SCIPY_FTOL:
            options["ftol"] = ftol
        res = minimize(fg, x0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)), options=options)
        return res.x, res.fun
    from scipy.optimize import _lbfgsb as lbfgsb_ext

    m, maxls, maxfun = 10, 20, 15000
    factr = ftol / np.finfo(float).eps
    pgtol = 1e-5
    x = np.clip(np.asarray(x0, dtype=float).ravel(), lo, hi)
    n = x.shape[0]
    sf_x = x.astype(np.float64)
    sf_f, sf_g = fg(np.copy(sf_x))
    sf_g = np.atleast_1d(sf_g)
    nfev = 1
    nbd = np.full(n, 2, np.int32)  # both bounds finite
    low_bnd = np.array(lo, dtype=np.float64)
    upper_bnd = np.array(hi, dtype=np.float64)
    x = np.array(x, dtype=np.float64)
    f: Any = np.array(0.0, dtype=np.float64)
    g = np.zeros((n,), dtype=np.float64)
    wa = np.zeros(2 * m * n + 5 * n + 11 * m * m + 8 * m, np.float64)
    iwa = np.zeros(3 * n, dtype=np.int32)
    task = np.zeros(2, dtype=np.int32)
    ln_task = np.zeros(2, dtype=np.int32)
    lsave = np.zeros(4, dtype=np.int32)
    isave = np.zeros(44, dtype=np.int32)
    dsave = np.zeros(29, dtype=np.float64)
    n_iterations = 0
    while True:
        g = g.astype(np.float64)
        lbfgsb_ext.setulb(m, x, low_bnd, upper_bnd, nbd, f, g, factr, pgtol, wa, iwa, task, lsave, isave, dsave, maxls, ln_task)
        if task[0] == 3:
            if not (x == sf_x).all():  # np.array_equal for two (n,) float arrays
                sf_x = x.astype(np.float64)
                sf_f, sf_g = fg(np.copy(sf_x))
                sf_g = np.atleast_1d(sf_g)
                nfev += 1
            f, g = sf_f, sf_g
        elif task[0] == 1:
            n_iterations += 1
            if n_iterations >= maxiter:
                task[0], task[1] = 5, 504
            elif nfev > maxfun:
                task[0], task[1] = 5, 502
        else:
            break
    return x, f


def _cholesky_lower(K: np.ndarray) -> np.ndarray:
    """``scipy.linalg.cholesky(K, lower=True, check_finite=False)`` for a float64 matrix: the
    same LAPACK call (``potrf``, ``clean=True``) without the wrapper's checks (~20 µs a call)."""
    L, info = _POTRF(K, lower=True, overwrite_a=False, clean=True)
    if info > 0:
        raise LinAlgError(f"{info}-th leading minor of the array is not positive definite")
    if info < 0:  # pragma: no cover - a float64 square matrix is always a legal argument
        raise ValueError(f"LAPACK reported an illegal value in {-info}-th argument of POTRF")
    return L


def _cho_solve_lower(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``scipy.linalg.cho_solve((L, True), B, check_finite=False)``: the same ``potrs`` call."""
    X, info = _POTRS(L, B, lower=True, overwrite_b=False)
    if info != 0:  # pragma: no cover - only for an illegal argument
        raise ValueError(f"illegal value in {-info}th argument of internal potrs")
    return X


@dataclass(frozen=True)
class GPPrior:
    """Weak priors that turn the likelihood fit into a MAP fit (:class:`MaternProductGP`).

    ``log θ_j ~ Normal(theta_loc, theta_scale²)`` for every length-scale (θ in the units of
    ``X``: the unit cube in the engine) and ``log(τ²/σ²) ~ Normal(noise_loc, noise_scale²)`` on
    the noise-to-signal variance ratio, i.e. on ``log((1−α)/α)``. Both are log-normal, so the
    fit never reaches the "all noise" (α → 0) or "no noise" (α → 1) edges by the data alone
    unless the data insist. The minimised objective becomes ``NLL + neg_log(p)``; constants
    dropped.
    """

    theta_loc: float
    theta_scale: float
    noise_loc: float
    noise_scale: float

    def __post_init__(self) -> None:
        if not (self.theta_scale > 0 and self.noise_scale > 0):
            raise ValueError(f"prior scales must be > 0, got {self.theta_scale}, {self.noise_scale}")
        if not (math.isfinite(self.theta_loc) and math.isfinite(self.noise_loc)):
            raise ValueError("prior locations must be finite")

    def neg_log(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``P: (S, d+1)`` rows ``[log θ_1..log θ_d, α]`` -> (``(S,)`` −log prior, ``(S, d+1)`` gradient)."""
        if not (isinstance(P, np.ndarray) and P.ndim == 2 and P.dtype == np.float64):
            P = np.atleast_2d(np.asarray(P, dtype=float))
        d = P.shape[1] - 1
        zt = (P[:, :d] - self.theta_loc) / self.theta_scale
        a = np.minimum(np.maximum(P[:, d], 1e-12), 1.0 - 1e-12)  # np.clip's values
        zl = (np.log1p(-a) - np.log(a) - self.noise_loc) / self.noise_scale
        val = 0.5 * np.add.reduce(zt * zt, axis=1) + 0.5 * zl * zl  # np.sum is this reduce
        grad = np.empty_like(P)
        grad[:, :d] = zt / self.theta_scale
        # d log((1−α)/α)/dα = −1/(α(1−α))
        grad[:, d] = -zl / self.noise_scale / (a * (1.0 - a))
        return val, grad


class MaternProductGP:
    """Exact GP, tensor-product Matérn 3/2 with an estimated nugget (DiceKriging-like).

    Parameters
    ----------
    n_starts:
        Random starts of the likelihood (evaluated in one batch); the best is refined.
    n_refine:
        How many of the best starts are refined by L-BFGS-B (1 = "keep the best, refine").
    random_state:
        ``numpy.random.Generator`` (consumed) or an int seed. Required: no hidden global RNG.
    prior:
        Optional :class:`GPPrior`: maximise the posterior (MAP) instead of the likelihood.
    theta_upper:
        Upper bound of θ_j as a multiple of the design's range in dimension j (DiceKriging: 2).
    ftol:
        Relative tolerance of the L-BFGS-B refinement: it stops when an iteration lowers the
        objective by less than ``ftol·max(|f|, 1)`` (scipy's ``ftol``; its default 2.2e-9 here
        unless given; the engine passes ``BOConfig.gp_ftol``).
    extra_starts:
        Optional ``(k, d+1)`` rows ``[θ_1..θ_d, α]`` added to the random starts (e.g. the previous
        fit's hyperparameters); rows outside the bounds of the current design are ignored.

    Fitted attributes: ``theta_ (d,)`` length-scales in the units of ``X``, ``alpha_``,
    ``sigma2_`` and ``nugget_`` (σ² and τ² in the units of ``y²``), ``beta_`` (GLS mean, units of
    ``y``), ``nll_`` (concentrated negative log-likelihood of the standardised data).
    """

    def __init__(
        self,
        *,
        n_starts: int = 20,
        n_refine: int = 1,
        random_state: np.random.Generator | int | None = None,
        extra_starts: np.ndarray | None = None,
        max_iter: int = 200,
        prior: GPPrior | None = None,
        theta_upper: float = 2.0,
        ftol: float = _SCIPY_FTOL,
    ) -> None:
        if not theta_upper > 0.0:
            raise ValueError(f"theta_upper must be > 0, got {theta_upper}")
        if not 0.0 < ftol < 1.0:
            raise ValueError(f"ftol must be in (0, 1), got {ftol}")
        self.ftol = ftol
        self.prior = prior
        self.theta_upper = theta_upper
        self.n_starts = n_starts
        self.n_refine = n_refine
        self.random_state = random_state
        self.extra_starts = extra_starts
        self.max_iter = max_iter

    # -- likelihood ---------------------------------------------------------------------------
    def _nll_grad(
        self, p: np.ndarray, D: np.ndarray, y: np.ndarray, DT: np.ndarray | None = None
    ) -> tuple[float, np.ndarray]:
        """Concentrated NLL and its analytic gradient in ``p = [log θ_1..log θ_d, α]``.

        ``D: (n, n, d)`` absolute coordinate differences, ``y: (n,)`` standardised; ``DT`` the
        same differences dimension-major, ``(d, n, n)`` C-contiguous (computed when omitted).
        With ``K = αR + (1−α)I``, ``v̂ = rᵀK⁻¹r/n`` and ``r = y − β̂``:
        ``NLL = ½(n log v̂ + log|K|)``; ``∂NLL/∂p = ½ Σ (K⁻¹ − aaᵀ/v̂) ⊙ ∂K/∂p`` with ``a = K⁻¹r``
        (the GLS β̂ term vanishes at its optimum), ``∂K/∂log θ_j = α R ⊙ A_j²/(1+A_j)``,
        ``∂K/∂α = R − I``.
        """
        n, _, d = D.shape
        if DT is None:
            DT = np.ascontiguousarray(np.moveaxis(D, -1, 0))
        theta = np.exp(p[:d])
        alpha = p[d]
        c = SQRT3 / theta
        R = _corr_dmajor(DT * c[:, None, None], overwrite=True)
        K = alpha * R
        K.ravel()[:: n + 1] = 1.0 + _JITTER
        try:
            L = _cholesky_lower(K)
        except LinAlgError:
            return 1e25, np.zeros_like(p)
        Kinv = _cho_solve_lower(L, np.eye(n))
        Ki1 = Kinv.sum(axis=1)
        beta = float(Ki1 @ y) / float(Ki1.sum())
        r = y - beta
        a = Kinv @ r
        v = float(r @ a) / n
        if not v > 0.0:
            return 1e25, np.zeros_like(p)
        logdet = 2.0 * float(np.log(L.diagonal()).sum())
        nll = 0.5 * (n * math.log(v) + logdet)
        W = Kinv - np.outer(a, a) / v
        WR = W * R
        A = D * c
        grad = np.empty(d + 1)
        grad[:d] = 0.5 * alpha * np.einsum("ij,ijk->k", WR, A * A / (1.0 + A))
        grad[d] = 0.5 * (float(WR.sum()) - float(W.trace()))
        return nll, grad

    def _objective(
        self, p: np.ndarray, D: np.ndarray, y: np.ndarray, DT: np.ndarray | None = None
    ) -> tuple[float, np.ndarray]:
        """What L-BFGS-B minimises: the NLL (ML) or NLL − log prior (MAP), with its gradient."""
        f, g = self._nll_grad(p, D, y, DT)
        if self.prior is None or f >= 1e25:
            return f, g
        pv, pg = self.prior.neg_log(p[None, :])
        return f + float(pv[0]), g + pg[0]

    def _batch_objective(
        self, P: np.ndarray, D: np.ndarray, y: np.ndarray, DT: np.ndarray | None = None
    ) -> np.ndarray:
        vals = self._batch_nll(P, D, y, DT)
        if self.prior is not None:
            vals = vals + self.prior.neg_log(P)[0]
        return vals

    @staticmethod
    def _batch_nll(P: np.ndarray, D: np.ndarray, y: np.ndarray, DT: np.ndarray | None = None) -> np.ndarray:
        """NLL of many parameter rows ``P: (S, d+1)`` at once (no gradient) -> ``(S,)``."""
        n, _, d = D.shape
        if DT is None:
            DT = np.ascontiguousarray(np.moveaxis(D, -1, 0))
        theta = np.exp(P[:, :d])
        alpha = P[:, d]
        C = (SQRT3 / theta).T  # (d, S)
        R = _corr_dmajor(DT[:, None, :, :] * C[:, :, None, None], overwrite=True)  # (S, n, n)
        K = alpha[:, None, None] * R
        idx = np.arange(n)
        K[:, idx, idx] = 1.0 + _JITTER
        out = np.full(P.shape[0], np.inf)
        try:
            L = np.linalg.cholesky(K)
            ok = np.ones(P.shape[0], dtype=bool)
        except np.linalg.LinAlgError:
            L = np.zeros_like(K)
            ok = np.zeros(P.shape[0], dtype=bool)
            for s in range(P.shape[0]):
                try:
                    L[s] = np.linalg.cholesky(K[s])
                    ok[s] = True
                except np.linalg.LinAlgError:
                    pass
        rhs = np.stack([np.ones(n), y], axis=1)  # (n, 2)
        Z = np.linalg.solve(L[ok], np.broadcast_to(rhs, (int(ok.sum()), n, 2)))  # L⁻¹[1, y]
        z1, zy = Z[:, :, 0], Z[:, :, 1]
        beta = np.sum(z1 * zy, axis=1) / np.sum(z1 * z1, axis=1)
        zr = zy - beta[:, None] * z1
        v = np.sum(zr * zr, axis=1) / n
        logdet = 2.0 * np.sum(np.log(np.diagonal(L[ok], axis1=1, axis2=2)), axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            vals = 0.5 * (n * np.log(v) + logdet)
        out[ok] = np.where(np.isfinite(vals), vals, np.inf)
        return out

    # -- estimator API ------------------------------------------------------------------------
    def fit(self, X: np.ndarray, y: np.ndarray) -> MaternProductGP:
        """Maximum-likelihood (or, with ``prior``, MAP) fit. ``X: (n, d)``, ``y: (n,)`` finite; returns ``self``."""
        X = np.asarray(X, dtype=float)
        y = np.asarray(y, dtype=float).reshape(-1)
        if X.ndim != 2 or X.shape[0] != y.shape[0] or X.shape[0] < 2:
            raise ValueError(f"need X (n, d) and y (n,) with n >= 2; got {X.shape} and {y.shape}")
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(y))):
            raise ValueError("X and y must be finite")
        rng = _as_generator(self.random_state)
        n, d = X.shape
        ys, self.y_mean_, self.y_sd_ = _standardise(y)
        D = np.abs(X[:, None, :] - X[None, :, :])
        DT = np.ascontiguousarray(np.moveaxis(D, -1, 0))  # (d, n, n): see matern32_product_corr_dmajor
        ranges = X.max(axis=0) - X.min(axis=0)
        ranges = np.where(ranges > 0, ranges, 1.0)
        upper_theta = self.theta_upper * ranges
        lo = np.concatenate([np.full(d, math.log(THETA_MIN)), [0.0]])
        hi = np.concatenate([np.log(upper_theta), [ALPHA_MAX]])
        # random starts: θ_j uniform in [0.2, 2]·range_j, α uniform in [0.3, 0.99]. Not near
        # θ's lower bound: in a product kernel one tiny θ_j decorrelates every pair of points
        # ("all noise"), a flat likelihood plateau L-BFGS-B does not leave; it can still go
        # there from a smooth start when the data want it.
        S = max(1, int(self.n_starts))
        starts = np.empty((S, d + 1))
        starts[:, :d] = np.log(ranges * rng.uniform(0.2, 2.0, size=(S, d)))
        starts[:, d] = rng.uniform(0.3, 0.99, size=S)
        if self.extra_starts is not None:
            ex = np.asarray(self.extra_starts, dtype=float).reshape(-1, d + 1)
            ex = np.concatenate([np.log(np.maximum(ex[:, :d], THETA_MIN)), ex[:, d:]], axis=1)
            inside = np.all((ex >= lo) & (ex <= hi), axis=1)
            starts = np.concatenate([ex[inside], starts], axis=0)
        if not np.ptp(ys) > 0.0:
            # every observation equal (e.g. all 0 % on a hard object): the likelihood has no
            # finite optimum (the concentrated variance is 0). The data carry no signal, so keep
            # a prior-like posterior: constant mean, θ = the design's ranges, half nugget, unit
            # variance. EQI then favours points far from the design, i.e. it explores.
            return self._fit_flat(X, ys, ranges)
        vals = self._batch_objective(starts, D, ys, DT)
        order = np.argsort(vals, kind="stable")
        best_p, best_f = starts[order[0]], float(vals[order[0]])
        for k in order[: max(1, int(self.n_refine))]:
            if not np.isfinite(vals[k]):
                continue
            res_x, res_fun = _lbfgsb(
                lambda q: self._objective(q, D, ys, DT), starts[k], lo, hi, self.max_iter, self.ftol
            )
            if np.isfinite(res_fun) and res_fun < best_f:
                best_p, best_f = np.clip(res_x, lo, hi), float(res_fun)
        if not np.isfinite(best_f):
            raise FloatingPointError("GP likelihood is not finite at any start (degenerate design)")
        self.X_train_ = X
        self.theta_ = np.exp(best_p[:d])
        self.alpha_ = float(best_p[d])
        self.nll_ = best_f
        self.degenerate_ = False
        self._set_posterior(X, ys, beta=None, v=None)
        return self

    def _fit_flat(self, X: np.ndarray, ys: np.ndarray, ranges: np.ndarray) -> MaternProductGP:
        """Posterior for a constant objective (see :meth:`fit`); ``degenerate_`` is set."""
        self.theta_ = np.asarray(ranges, dtype=float).copy()
        self.alpha_ = 0.5
        self.nll_ = float("nan")
        self.degenerate_ = True
        self._set_posterior(X, ys, beta=0.0, v=1.0)
        return self

    def _set_posterior(self, X: np.ndarray, ys: np.ndarray, beta: float | None, v: float | None) -> None:
        """Cholesky, GLS mean and concentrated variance for fixed θ, α (standardised ``ys``)."""
        n = X.shape[0]
        AT = np.abs(X.T[:, :, None] - X.T[:, None, :]) * (SQRT3 / self.theta_)[:, None, None]
        K = self.alpha_ * _corr_dmajor(AT, overwrite=True)
        K.ravel()[:: n + 1] = 1.0 + _JITTER
        L = _cholesky_lower(K)
        if beta is None:
            Ki1 = _cho_solve_lower(L, np.ones(n))
            beta = float(Ki1 @ ys) / float(Ki1.sum())
        a = _cho_solve_lower(L, ys - beta)
        if v is None:
            v = float((ys - beta) @ a) / n
        self.X_train_ = X
        self.ys_train_ = ys
        self.L_ = L
        self.LinvT_ = solve_triangular(L, np.eye(n), lower=True, check_finite=False).T
        self.c_ = SQRT3 / self.theta_
        self.Xc_ = X * self.c_
        self.XcT_ = np.ascontiguousarray(self.Xc_.T)  # (d, n) for cross_corr
        self.a_ = a
        self.beta_s_ = beta
        self.v_s_ = v
        scale2 = self.y_sd_**2
        self.beta_ = self.y_mean_ + self.y_sd_ * beta
        self.sigma2_ = scale2 * v * self.alpha_
        self.nugget_ = scale2 * v * (1.0 - self.alpha_)

    def cross_corr(self, Xs: np.ndarray) -> np.ndarray:
        """``Xs: (m, d)`` -> ``(m, n)`` correlations with the training points."""
        XsT = Xs.T * self.c_[:, None]  # (d, m); the products of (Xs * c_).T
        AT = np.subtract(XsT[:, :, None], self.XcT_[:, None, :])
        return _corr_dmajor(np.abs(AT, out=AT), overwrite=True)

    def predict(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``Xs: (m, d)`` -> ``(mean (m,), sd (m,))`` of a noisy observation, units of ``y``.

        ``mean = β + c(x)ᵀC⁻¹(y − β)``, ``sd² = σ² + τ² − c(x)ᵀC⁻¹c(x)`` (rounding below 0 -> 0).
        """
        if not (isinstance(Xs, np.ndarray) and Xs.ndim == 2 and Xs.dtype == np.float64):
            Xs = np.atleast_2d(np.asarray(Xs, dtype=float))
        rho = self.cross_corr(Xs)  # (m, n)
        mean_s = self.beta_s_ + self.alpha_ * (rho @ self.a_)
        V = rho @ self.LinvT_  # rows: L⁻¹ρ(x)
        var_s = self.v_s_ * (1.0 - self.alpha_**2 * np.einsum("ij,ij->i", V, V))
        return self.y_mean_ + self.y_sd_ * mean_s, self.y_sd_ * np.sqrt(np.maximum(var_s, 0.0))

    def condition(self, X: np.ndarray, y: np.ndarray) -> MaternProductGP:
        """A copy with the same θ, α, σ², τ², β and output scaling, conditioned on ``(X, y)``."""
        new = MaternProductGP(
            n_starts=self.n_starts, n_refine=self.n_refine, random_state=0,
            prior=self.prior, theta_upper=self.theta_upper, ftol=self.ftol,
        )
        new.theta_, new.alpha_, new.nll_ = self.theta_, self.alpha_, self.nll_
        new.y_mean_, new.y_sd_ = self.y_mean_, self.y_sd_
        ys = (np.asarray(y, dtype=float) - self.y_mean_) / self.y_sd_
        new._set_posterior(np.asarray(X, dtype=float), ys, beta=self.beta_s_, v=self.v_s_)
        return new

    def hyperparameters(self) -> np.ndarray:
        """``(d+1,)``: ``[θ_1..θ_d, α]`` (usable as ``extra_starts`` of a later fit)."""
        return np.concatenate([self.theta_, [self.alpha_]])


class SklearnARDGP:
    """scikit-learn ``GaussianProcessRegressor`` with ``C·Matern(ARD, ν=1.5) + WhiteKernel``.

    ``n_restarts`` extra random restarts of sklearn's L-BFGS-B (its ``n_restarts_optimizer``);
    ``random_state`` a Generator (one int is drawn from it) or an int. ``normalize_y=True``.
    Fitted: ``model_`` (the sklearn regressor), ``nugget_`` (τ², units of ``y²``).
    """

    def __init__(self, *, n_restarts: int = 3, random_state: np.random.Generator | int | None = None) -> None:
        self.n_restarts = n_restarts
        self.random_state = random_state

    def fit(self, X: np.ndarray, y: np.ndarray) -> SklearnARDGP:
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

        X = np.asarray(X, dtype=float)
        y = np.asarray(y, dtype=float).reshape(-1)
        rng = _as_generator(self.random_state)
        seed = int(rng.integers(0, 2**31 - 1))
        d = X.shape[1]
        ranges = X.max(axis=0) - X.min(axis=0)
        upper = float(2.0 * max(ranges.max(), 1e-6))
        kernel = ConstantKernel(1.0, (1e-3, 1e3)) * Matern(
            length_scale=np.full(d, 0.5 * upper), length_scale_bounds=(1e-3, upper), nu=1.5
        ) + WhiteKernel(1e-2, (1e-8, 1.0))
        model = GaussianProcessRegressor(
            kernel=kernel, normalize_y=True, n_restarts_optimizer=int(self.n_restarts), random_state=seed
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            model.fit(X, y)
        self.model_ = model
        self._set_nugget()
        return self

    def _set_nugget(self) -> None:
        scale = float(np.atleast_1d(self.model_._y_train_std)[0])
        self.nugget_ = float(self.model_.kernel_.k2.noise_level) * scale**2

    def predict(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``Xs: (m, d)`` -> ``(mean, sd)``; sd includes the white noise (noisy observation)."""
        mean, sd = self.model_.predict(np.atleast_2d(Xs), return_std=True)
        return np.asarray(mean, dtype=float).reshape(-1), np.asarray(sd, dtype=float).reshape(-1)

    def condition(self, X: np.ndarray, y: np.ndarray) -> SklearnARDGP:
        """Same fitted kernel (optimizer off), conditioned on ``(X, y)``."""
        from sklearn.gaussian_process import GaussianProcessRegressor

        new = SklearnARDGP(n_restarts=self.n_restarts, random_state=0)
        model = GaussianProcessRegressor(kernel=self.model_.kernel_, normalize_y=True, optimizer=None)
        model.fit(np.asarray(X, dtype=float), np.asarray(y, dtype=float))
        new.model_ = model
        new._set_nugget()
        return new
