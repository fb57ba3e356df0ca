"""Maximin LHS and the CMA-ES infill maximiser."""

import numpy as np
import pytest
from scipy.stats import qmc

from coordinator.bo.design import maximin_lhs, min_pairwise_distance
from coordinator.bo.infill import CMASettings, maximise


def test_maximin_lhs_is_a_lhs_and_beats_random_lhs() -> None:
    rng = np.random.default_rng(0)
    U = maximin_lhs(10, 9, rng, n_candidates=100)
    assert U.shape == (10, 9) and np.all((U >= 0) & (U <= 1))
    for j in range(9):  # one point per stratum in every column
        assert sorted(np.floor(U[:, j] * 10).astype(int)) == list(range(10))
    plain = [min_pairwise_distance(qmc.LatinHypercube(d=9, seed=s).random(10)) for s in range(100)]
    assert min_pairwise_distance(U) > np.percentile(plain, 95)
    assert np.array_equal(U, maximin_lhs(10, 9, np.random.default_rng(0), n_candidates=100))


def test_fixed_points_count_toward_the_design() -> None:
    fixed = np.array([[0.5] * 3, [0.1, 0.2, 0.3]])
    U = maximin_lhs(6, 3, np.random.default_rng(1), n_candidates=20, fixed=fixed)
    assert U.shape == (4, 3)
    assert maximin_lhs(2, 3, np.random.default_rng(1), fixed=fixed).shape == (0, 3)
    with pytest.raises(ValueError):
        maximin_lhs(1, 3, np.random.default_rng(1), fixed=fixed)


def test_cma_finds_the_maximum_inside_the_box() -> None:
    target = np.array([0.2, 0.9, 0.5, 1.0, 0.0])  # on the boundary in two coordinates
    seen: list[np.ndarray] = []

    def f(X: np.ndarray) -> np.ndarray:
        seen.append(X.copy())
        return -np.sum((X - target) ** 2, axis=1)

    res = maximise(f, np.full(5, 0.5), np.random.default_rng(0), CMASettings(tol_x=1e-4, tol_fun=1e-8))
    allX = np.vstack(seen)
    assert np.all(allX >= 0.0) and np.all(allX <= 1.0)  # never a point outside the bounds
    assert np.max(np.abs(res.x - target)) < 1e-2
    res2 = maximise(f, np.full(5, 0.5), np.random.default_rng(0), CMASettings(tol_x=1e-4, tol_fun=1e-8))
    assert np.array_equal(res.x, res2.x)


def test_cma_starts_at_the_given_point_and_handles_flat_minus_inf() -> None:
    x0 = np.full(3, 0.3)

    def f(X: np.ndarray) -> np.ndarray:  # a spike at x0, -inf elsewhere (EQI = 0)
        return np.where(np.max(np.abs(X - x0), axis=1) < 1e-12, 1.0, -np.inf)

    res = maximise(f, x0, np.random.default_rng(0), CMASettings(max_generations=30))
    assert np.array_equal(res.x, x0) and res.value == 1.0
