"""Each speed-up of the proposal path computes the floats of the code it replaced, bit for bit.

The references are the library calls (``np.sum``, ``np.prod``, ``scipy.linalg.cholesky`` /
``cho_solve``, ``scipy.optimize.minimize``, ``cmaes.CMA.tell``, ``X.std``) or, for EQI, the
implementation of main at 04a8332 copied here. ``tests/bo/test_proposal_identity.py`` checks the
whole engine against proposals recorded from main; these tests pin each piece, so a change in
numpy, scipy or cmaes that breaks one shows where.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from cmaes import CMA
from scipy.linalg import LinAlgError, cho_solve, cholesky
from scipy.optimize import minimize
from scipy.special import erfcx, ndtr, ndtri

from coordinator.bo import gp as G
from coordinator.bo import infill as I
from coordinator.bo.eqi import LogEQI, log_eqi


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


# -- GP --------------------------------------------------------------------------------------
@pytest.mark.parametrize("d", list(range(1, 21)) + [33, 140])
def test_dimension_major_sum_and_corr_equal_numpy_reductions(d: int) -> None:
    rng = np.random.default_rng(d)
    for shape in [(7, 5), (30, 30), (1, 30), (4, 3, 6)]:
        A = rng.random(shape + (d,)) * rng.choice([1e-3, 1.0, 1e3], size=shape + (d,))
        AT = np.ascontiguousarray(np.moveaxis(A, -1, 0))
        assert _same(G._sum_axis0_as_last(AT), A.sum(axis=-1))
        assert _same(G.matern32_product_corr_dmajor(AT), G.matern32_product_corr(A))
        assert _same(G._corr_dmajor(AT.copy(), overwrite=True), G.matern32_product_corr(A))


def test_direct_lapack_calls_equal_scipy_linalg() -> None:
    rng = np.random.default_rng(0)
    for n in (2, 9, 30, 61):
        M = rng.standard_normal((n, n))
        K = M @ M.T + n * np.eye(n)
        L = G._cholesky_lower(K)
        assert _same(L, cholesky(K, lower=True, check_finite=False))
        for B in (np.eye(n), np.ones(n), rng.standard_normal(n)):
            assert _same(G._cho_solve_lower(L, B), cho_solve((L, True), B, check_finite=False))
    bad = np.array([[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(LinAlgError):
        G._cholesky_lower(bad)
    with pytest.raises(LinAlgError):
        cholesky(bad, lower=True, check_finite=False)


@pytest.mark.parametrize("seed", range(6))
def test_lbfgsb_loop_equals_scipy_minimize(seed: int) -> None:
    """The GP fit's L-BFGS-B driver gives minimize's x and fun on the MAP and ML objectives."""
    rng = np.random.default_rng(seed)
    n, d = (30, 9) if seed % 2 == 0 else (12, 3)
    X = rng.random((n, d))
    y = np.sin(4 * X[:, 0]) + X[:, 1] + 0.3 * rng.standard_normal(n)
    ys = (y - y.mean()) / y.std()
    prior = G.GPPrior(3.06, 3.0, -3.5, 1.0) if seed < 4 else None
    gp = G.MaternProductGP(random_state=0, prior=prior)
    D = np.abs(X[:, None, :] - X[None, :, :])
    DT = np.ascontiguousarray(np.moveaxis(D, -1, 0))
    lo = np.concatenate([np.full(d, math.log(G.THETA_MIN)), [0.0]])
    hi = np.concatenate([np.log(2.0 * np.ptp(X, axis=0)), [G.ALPHA_MAX]])
    x0 = np.concatenate([np.log(rng.uniform(0.2, 2.5, d)), [rng.uniform(0.3, 1.2)]])  # may start outside
    ref = minimize(gp._objective, x0, args=(D, ys, DT), jac=True, method="L-BFGS-B",
                   bounds=list(zip(lo, hi)), options={"maxiter": 200 if seed != 5 else 3})
    x, f = G._lbfgsb(lambda q: gp._objective(q, D, ys, DT), x0, lo, hi, 200 if seed != 5 else 3)
    assert _same(x, ref.x) and float(f) == float(ref.fun)


def test_nll_grad_with_and_without_the_dimension_major_copy() -> None:
    rng = np.random.default_rng(4)
    X = rng.random((20, 5))
    ys = rng.standard_normal(20)
    gp = G.MaternProductGP(random_state=0)
    D = np.abs(X[:, None, :] - X[None, :, :])
    DT = np.ascontiguousarray(np.moveaxis(D, -1, 0))
    p = np.concatenate([np.log(rng.uniform(0.1, 1.0, 5)), [0.8]])
    f1, g1 = gp._nll_grad(p, D, ys)
    f2, g2 = gp._nll_grad(p, D, ys, DT)
    assert f1 == f2 and _same(g1, g2)
    assert _same(gp._batch_nll(p[None, :], D, ys), gp._batch_nll(p[None, :], D, ys, DT))


# -- CMA-ES ----------------------------------------------------------------------------------
def _cma_state(es: CMA) -> list[np.ndarray]:
    return [np.asarray(v, dtype=float) for v in (es._mean, es._sigma, es._C, es._p_sigma, es._pc,
                                                 es._funhist_values, es._g)]


@pytest.mark.parametrize("popsize", [None, 20, 7])
def test_tell_population_equals_cmaes_tell(popsize: int | None) -> None:
    """Generation after generation the vectorised tell leaves the CMA-ES exactly where
    ``CMA.tell`` does: ties (stable order), the 1e300 loss of -inf log EQI, a clipped box."""
    d = 9
    rng = np.random.default_rng(5)
    target = rng.random(d)

    def make() -> CMA:
        return CMA(mean=np.full(d, 0.8), sigma=0.25, bounds=np.tile([0.0, 1.0], (d, 1)), seed=99,
                   population_size=popsize, n_max_resampling=0)

    a, b = make(), make()
    a._funhist_values[:] = b._funhist_values[:] = 0.0  # np.empty in the library: unwritten slots hold garbage
    assert I._can_tell_population(b)
    consts = I._tell_constants(b)
    for gen in range(40):
        Xa = np.array([a.ask() for _ in range(a.population_size)])
        Xb = I._sample_population(b, own_eigen=True)
        assert _same(Xa, Xb)
        losses = np.round(np.sum((Xa - target) ** 2, axis=1), 2)  # rounding makes ties
        losses[gen % losses.size] = 1e300
        a.tell([(x, float(v)) for x, v in zip(Xa, losses)])
        I._tell_population(b, Xb, losses, consts if gen % 2 else None)
        for u, v in zip(_cma_state(a), _cma_state(b)):
            assert _same(u, v)
        if gen % 5 == 4:
            assert a.should_stop() == I._should_stop(b)
            for u, v in zip(_cma_state(a), _cma_state(b)):
                assert _same(u, v)
    # a flat criterion: the function-value range test stops both, the same generation
    stops = []
    for gen in range(60):
        Xa = np.array([a.ask() for _ in range(a.population_size)])
        Xb = I._sample_population(b, own_eigen=True)
        losses = np.ones(Xa.shape[0])
        a.tell([(x, float(v)) for x, v in zip(Xa, losses)])
        I._tell_population(b, Xb, losses)
        sa, sb = a.should_stop(), I._should_stop(b)
        assert sa == sb
        stops.append(sa)
    assert any(stops) and not all(stops)


def test_eigen_std_and_norm_helpers_equal_the_library() -> None:
    rng = np.random.default_rng(6)
    for k in (3, 10, 20):
        X = rng.random((k, 9))
        assert _same(I._std_axis0(X), X.std(axis=0))
        M = rng.standard_normal((9, k))
        assert _same(I._norm_axis0(M), np.linalg.norm(M, axis=0))
    a = CMA(mean=np.full(9, 0.5), sigma=0.3, seed=1)
    b = CMA(mean=np.full(9, 0.5), sigma=0.3, seed=1)
    M = rng.standard_normal((9, 9))
    a._C = M @ M.T + 0.1 * np.eye(9)
    b._C = a._C.copy()
    Ba, Da = a._eigen_decomposition()
    Bb, Db = I._eigen_decomposition(b)
    assert _same(Ba, Bb) and _same(Da, Db) and _same(a._C, b._C)


# -- EQI -------------------------------------------------------------------------------------
def _log_eqi_main(mu, s, q_min, tau2, beta=0.65, variant="picheny"):  # type: ignore[no-untyped-def]
    """eqi.log_eqi (with quantile_moments and _log_h) as in main at 04a8332."""
    def qm(mu, s, tau2, beta, variant):  # type: ignore[no-untyped-def]
        mu = np.asarray(mu, dtype=float)
        s2 = np.asarray(s, dtype=float) ** 2
        t = tau2 if variant == "picheny" else math.sqrt(tau2)
        with np.errstate(divide="ignore", invalid="ignore"):
            m_q = mu + float(ndtri(beta)) * np.sqrt(np.nan_to_num(t * s2 / (t + s2)))
            s_q = np.nan_to_num(s2 / np.sqrt(tau2 + s2))
        return m_q, s_q

    def log_h(u):  # type: ignore[no-untyped-def]
        u = np.asarray(u, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            direct = np.log(u * ndtr(u) + np.exp(-0.5 * u * u) / math.sqrt(2.0 * math.pi))
            a = np.maximum(-u, 1.0)
            inner = 1.0 - a * math.sqrt(math.pi / 2.0) * erfcx(a / math.sqrt(2.0))
            tail = np.where(a < 1e3, np.log(np.maximum(inner, 1e-300)), -2.0 * np.log(a))
            asym = -0.5 * a * a - 0.5 * math.log(2.0 * math.pi) + tail
        return np.where(u > -1.0, direct, asym)

    s = np.asarray(s, dtype=float)
    small = s < 1e-6
    s_safe = np.where(small, 1.0, s)
    m_q, s_q = qm(mu, s_safe, tau2, beta, variant)
    u = (q_min - m_q) / s_q
    return np.where(small, -np.inf, np.log(s_q) + log_h(u))


@pytest.mark.parametrize("variant", ["picheny", "mlrmbo"])
def test_log_eqi_equals_mains_implementation(variant: str) -> None:
    rng = np.random.default_rng(7)
    for case in range(60):
        m = int(rng.integers(1, 40))
        mu = rng.normal(0.0, 20.0, m)
        s = rng.uniform(0.0, 15.0, m)
        if case % 3 == 0:
            s[rng.integers(0, m)] = 1e-7  # below S_MIN: -inf
        if case % 4 == 1:
            mu = mu - 200.0  # every u > -1: the direct branch only
        if case % 4 == 2:
            mu = mu + 500.0  # every u <= -1, some beyond the 1e3 asymptote
        q_min, tau2 = float(rng.normal(0.0, 10.0)), float(rng.choice([0.0, 1e-3, 4.0, 90.0]))
        ref = _log_eqi_main(mu, s, q_min, tau2, 0.65, variant)
        assert _same(log_eqi(mu, s, q_min, tau2, 0.65, variant), ref)
        assert _same(LogEQI(q_min, tau2, 0.65, variant)(mu, s), ref)
    assert _same(log_eqi(0.5, 2.0, 1.0, 0.1), _log_eqi_main(0.5, 2.0, 1.0, 0.1))  # 0-d stays an array
