"""The GP surrogates on small known problems."""

import numpy as np
import pytest
from scipy.optimize import approx_fprime

from coordinator.bo.gp import ALPHA_MAX, MaternProductGP, SklearnARDGP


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
