"""The GP surrogates on small known problems."""

import numpy as np
import pytest
from scipy.optimize import approx_fprime

from coordinator.bo.gp import ALPHA_MAX, GPPrior, MaternProductGP, SklearnARDGP


def _data(n: int = 30, d: int = 4, noise: float = 0.1, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.random((n, d))
    y = np.sin(3 * X[:, 0]) + X[:, 1] ** 2 + noise * rng.standard_normal(n)
    return X, y


def test_analytic_gradient_matches_finite_differences() -> None:
    X, y = _data()
    gp = MaternProductGP(random_state=0)
    D = np.abs(X[:, None, :] - X[None, :, :])
    ys = (y - y.mean()) / y.std()
    rng = np.random.default_rng(1)
    for _ in range(4):
        p = np.concatenate([np.log(rng.uniform(0.1, 2.0, X.shape[1])), [rng.uniform(0.3, 0.99)]])
        f, g = gp._nll_grad(p, D, ys)
        num = approx_fprime(p, lambda q: gp._nll_grad(q, D, ys)[0], 1e-7)
        assert np.allclose(g, num, rtol=1e-4, atol=1e-4)
        assert gp._batch_nll(p[None, :], D, ys)[0] == pytest.approx(f, rel=1e-10)


def test_fit_predict_shapes_bounds_and_determinism() -> None:
    X, y = _data()
    gp = MaternProductGP(random_state=3).fit(X, y)
    ranges = X.max(0) - X.min(0)
    assert np.all(gp.theta_ >= 1e-10) and np.all(gp.theta_ <= 2 * ranges + 1e-12)
    assert 0.0 <= gp.alpha_ <= ALPHA_MAX
    Xs = np.random.default_rng(9).random((7, X.shape[1]))
    mean, sd = gp.predict(Xs)
    assert mean.shape == (7,) and sd.shape == (7,) and np.all(sd > 0)
    gp2 = MaternProductGP(random_state=3).fit(X, y)
    m2, s2 = gp2.predict(Xs)
    assert np.array_equal(mean, m2) and np.array_equal(sd, s2)
    # a good fit: held-out error well below the spread of y
    Xt, yt = _data(200, seed=5, noise=0.0)
    mt, _ = gp.predict(Xt)
    assert np.sqrt(np.mean((mt - yt) ** 2)) < 0.35 * np.std(yt)


def test_noisy_data_gives_a_nugget_and_noisy_observation_sd() -> None:
    rng = np.random.default_rng(0)
    X = rng.random((60, 1))
    y = np.sin(6 * X[:, 0]) + 0.3 * rng.standard_normal(60)
    gp = MaternProductGP(random_state=0).fit(X, y)
    assert 0.03 < gp.nugget_ < 0.3  # true τ² = 0.09
    mean, sd = gp.predict(X)
    assert not np.allclose(mean, y)  # noisy mode smooths, never interpolates
    assert np.all(sd >= np.sqrt(gp.nugget_) - 1e-9)  # sd of a noisy observation includes τ
    assert gp.sigma2_ + gp.nugget_ == pytest.approx(gp.v_s_ * gp.y_sd_**2)


def test_condition_keeps_hyperparameters() -> None:
    X, y = _data()
    gp = MaternProductGP(random_state=0).fit(X, y)
    same = gp.condition(X, y)
    Xs = np.random.default_rng(2).random((5, X.shape[1]))
    assert np.allclose(same.predict(Xs)[0], gp.predict(Xs)[0])
    # fantasising a point at its own mean keeps the mean and shrinks the sd there
    x_new = Xs[:1]
    m_new, s_new = gp.predict(x_new)
    kb = gp.condition(np.vstack([X, x_new]), np.concatenate([y, m_new]))
    m_kb, s_kb = kb.predict(x_new)
    assert np.array_equal(kb.theta_, gp.theta_)
    assert m_kb[0] == pytest.approx(m_new[0], abs=1e-6)
    assert s_kb[0] < s_new[0]


def test_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        MaternProductGP(random_state=0).fit(np.zeros((1, 2)), np.zeros(1))
    with pytest.raises(ValueError):
        MaternProductGP(random_state=0).fit(np.random.default_rng(0).random((4, 2)), np.array([0, 1, np.nan, 2]))
    with pytest.raises(ValueError, match="random_state"):
        MaternProductGP().fit(np.random.default_rng(0).random((4, 2)), np.arange(4.0))


def test_sklearn_kernel() -> None:
    X, y = _data(25)
    gp = SklearnARDGP(n_restarts=1, random_state=np.random.default_rng(0)).fit(X, y)
    Xs = np.random.default_rng(4).random((6, X.shape[1]))
    mean, sd = gp.predict(Xs)
    assert mean.shape == (6,) and np.all(sd > 0) and gp.nugget_ > 0
    assert np.all(gp.predict(X)[1] >= np.sqrt(gp.nugget_) * 0.99)
    kb = gp.condition(np.vstack([X, Xs[:1]]), np.concatenate([y, mean[:1]]))
    assert kb.predict(Xs[:1])[1][0] < sd[0]


# -- MAP fit (BOConfig.gp_fit = "map") ----------------------------------------------------------
def test_map_objective_gradient_matches_finite_differences() -> None:
    X, y = _data(n=20)
    prior = GPPrior(theta_loc=0.5, theta_scale=1.3, noise_loc=-3.0, noise_scale=0.8)
    gp = MaternProductGP(random_state=0, prior=prior)
    D = np.abs(X[:, None, :] - X[None, :, :])
    ys = (y - y.mean()) / y.std()
    rng = np.random.default_rng(2)
    for _ in range(4):
        p = np.concatenate([np.log(rng.uniform(0.1, 2.0, X.shape[1])), [rng.uniform(0.05, 0.99)]])
        f, g = gp._objective(p, D, ys)
        num = approx_fprime(p, lambda q: gp._objective(q, D, ys)[0], 1e-7)
        assert np.allclose(g, num, rtol=1e-4, atol=1e-4)
        # the objective is the NLL plus the prior's -log density, in one batch as well
        assert f == pytest.approx(gp._nll_grad(p, D, ys)[0] + float(prior.neg_log(p[None, :])[0][0]), rel=1e-12)
        assert gp._batch_objective(p[None, :], D, ys)[0] == pytest.approx(f, rel=1e-10)
    # the prior term alone: value 0 at its mode, analytic gradient
    p = np.array([0.5, 0.5, 1.0 / (1.0 + np.exp(-3.0))])  # log θ = loc, log((1-α)/α) = -3
    val, grad = prior.neg_log(p[None, :])
    assert val[0] == pytest.approx(0.0, abs=1e-12) and np.allclose(grad, 0.0, atol=1e-9)


def test_map_prior_pulls_hyperparameters() -> None:
    # pure noise: maximum likelihood says "all noise" (α near 0); a noise prior keeps a signal
    rng = np.random.default_rng(0)
    X = rng.random((25, 3))
    y = rng.standard_normal(25)
    ml = MaternProductGP(random_state=0).fit(X, y)
    tight = GPPrior(theta_loc=np.log(0.7), theta_scale=0.05, noise_loc=np.log(0.25), noise_scale=0.05)
    mp = MaternProductGP(random_state=0, prior=tight).fit(X, y)
    assert ml.alpha_ < 0.3
    assert mp.alpha_ == pytest.approx(0.8, abs=0.02)  # τ²/σ² = 0.25
    assert np.allclose(mp.theta_, 0.7, rtol=0.1)
    assert mp.nugget_ / mp.sigma2_ == pytest.approx(0.25, rel=0.1)
    # with informative data a weak prior leaves a good fit: short θ where the signal is
    Xd, yd = _data(40, noise=0.05)
    weak = GPPrior(theta_loc=3.06, theta_scale=3.0, noise_loc=-3.5, noise_scale=1.0)
    gp = MaternProductGP(random_state=0, prior=weak).fit(Xd, yd)
    Xt, yt = _data(200, seed=5, noise=0.0)
    assert np.sqrt(np.mean((gp.predict(Xt)[0] - yt) ** 2)) < 0.35 * np.std(yt)
    assert gp.theta_[0] < gp.theta_[3]  # x0 matters (sin 3x), x3 does not
    # the conditioned copy keeps the prior and the bound
    assert gp.condition(Xd, yd).prior is weak


def test_gp_prior_and_bound_reject_bad_values() -> None:
    with pytest.raises(ValueError, match="scales"):
        GPPrior(theta_loc=0.0, theta_scale=0.0, noise_loc=0.0, noise_scale=1.0)
    with pytest.raises(ValueError, match="finite"):
        GPPrior(theta_loc=float("nan"), theta_scale=1.0, noise_loc=0.0, noise_scale=1.0)
    with pytest.raises(ValueError, match="theta_upper"):
        MaternProductGP(random_state=0, theta_upper=0.0)


def test_theta_upper_bounds_the_lengthscales() -> None:
    rng = np.random.default_rng(1)
    X = rng.random((20, 2))
    y = X[:, 0] + 0.01 * rng.standard_normal(20)  # linear: ML wants θ as long as allowed
    ranges = X.max(0) - X.min(0)
    for k in (0.5, 2.0):
        gp = MaternProductGP(random_state=0, theta_upper=k).fit(X, y)
        assert np.all(gp.theta_ <= k * ranges * (1 + 1e-9))
