"""Maximin LHS and the CMA-ES infill maximiser."""

import numpy as np
import pytest
from scipy.stats import qmc

from coordinator.bo.design import maximin_lhs, min_pairwise_distance
from coordinator.bo.infill import CMASettings, _can_sample_population, _sample_population, _snap_to_faces, maximise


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


def test_cma_flat_criterion_does_not_return_the_start() -> None:
    """Where EQI is flat (or 0 everywhere) the start point must not win by ties."""
    x0 = np.full(3, 0.3)
    res = maximise(lambda X: np.zeros(X.shape[0]), x0, np.random.default_rng(0), CMASettings())
    assert not np.array_equal(res.x, x0) and np.all((res.x >= 0) & (res.x <= 1))
    res = maximise(lambda X: np.full(X.shape[0], -np.inf), x0, np.random.default_rng(0), CMASettings())
    assert res.value == -np.inf and np.all((res.x >= 0) & (res.x <= 1))


def test_cma_first_start_is_the_given_point() -> None:
    x0 = np.array([0.9, 0.1, 0.95])

    def f(X: np.ndarray) -> np.ndarray:  # a narrow peak at x0 that random starts would miss
        return -np.sum((X - x0) ** 2, axis=1) * 1e4

    res = maximise(f, x0, np.random.default_rng(0), CMASettings(random_starts=0, ipop_restarts=0))
    assert np.max(np.abs(res.x - x0)) < 0.02


def test_face_snapping_reaches_the_bounds_and_never_loses() -> None:
    """The face search puts near-bound coordinates exactly on the bounds when the criterion
    gains, leaves interior ones alone, and never lowers the value."""
    target = np.array([1.0, 0.0, 1.0, 0.4])

    def f(X: np.ndarray) -> np.ndarray:
        return -np.sum(np.abs(X - target), axis=1)

    x0 = np.array([0.93, 0.05, 0.88, 0.41])
    x, v, k = _snap_to_faces(f, x0, float(f(x0[None])[0]), width=0.15)
    assert np.array_equal(x[:3], target[:3]) and x[3] == 0.41 and k > 0
    assert v == pytest.approx(-0.01)
    x, v, _ = _snap_to_faces(f, x0, float(f(x0[None])[0]), width=0.1)  # 0.88 is 0.12 from 1
    assert x[2] == 0.88 and x[0] == 1.0 and x[1] == 0.0
    # a criterion that is worse on the faces: nothing moves
    g = lambda X: -np.sum((X - 0.1) ** 2, axis=1)  # noqa: E731
    y0 = np.array([0.05, 0.2])
    x, v, _ = _snap_to_faces(g, y0, float(g(y0[None])[0]), width=0.2)
    assert np.array_equal(x, y0)
    # inside maximise: never worse than without, never outside the box
    h = lambda X: -np.sum((X - np.array([1.02, -0.03, 0.5])) ** 2, axis=1)  # noqa: E731
    plain = maximise(h, np.full(3, 0.5), np.random.default_rng(3), CMASettings())
    snap = maximise(h, np.full(3, 0.5), np.random.default_rng(3), CMASettings(snap_bounds=0.2))
    assert snap.value >= plain.value and snap.x[0] == 1.0 and snap.x[1] == 0.0
    assert np.all((snap.x >= 0) & (snap.x <= 1))


def test_restart_only_best_gives_the_restart_to_the_leader_only() -> None:
    """A lane whose run converged level with the best value (within ``tol_fun``) but below it:
    by default it gets its IPOP restart (population doubled); with ``restart_only_best`` it
    finishes. The lane holding the best value restarts either way."""
    from coordinator.bo.infill import _Lane

    def converged_lane(only_best: bool, best_elsewhere: float) -> tuple[bool, int]:
        st = CMASettings(ipop_restarts=1, restart_only_best=only_best)
        lane = _Lane(np.full(3, 0.5), st, np.random.default_rng(0))
        X = np.full((lane.es.population_size, 3), 0.5)  # sd 0 < tol_x: the run stops
        vals = np.ones(X.shape[0])
        go_on = lane.tell(X, vals, 100, np.random.default_rng(1), max(1.0, best_elsewhere), [])
        return go_on, lane.es.population_size

    level = 1.0 + 0.5 * CMASettings().tol_fun
    assert converged_lane(False, level) == (True, 2 * 7)  # λ₀ = 4 + ⌊3 ln 3⌋ = 7, doubled
    assert converged_lane(True, level)[0] is False
    assert converged_lane(True, 1.0) == (True, 14)  # it holds the best value itself


@pytest.mark.parametrize("window", [3, 7, 10])
def test_plateau_window_stops_a_flat_run_after_that_many_generations(window: int) -> None:
    """On a flat criterion the best value never improves: a run stops once it has looked for
    ``tol_fun_gens`` generations (at generation ``tol_fun_gens + 1``), not before."""
    st = CMASettings(random_starts=0, ipop_restarts=0, tol_fun_gens=window)
    res = maximise(lambda X: np.zeros(X.shape[0]), np.full(4, 0.5), np.random.default_rng(0), st)
    assert res.n_generations == window + 1


@pytest.mark.parametrize("restart_sigma", [None, 0.05])
def test_ipop_restart_starts_at_the_last_mean_with_restart_sigma(restart_sigma: float | None) -> None:
    """The IPOP restart keeps the last mean, doubles the population and starts with step size
    ``restart_sigma`` (``None``: ``sigma0``, the rule before state version 5)."""
    from coordinator.bo.infill import _Lane

    st = CMASettings(ipop_restarts=1, sigma0=0.25, restart_sigma=restart_sigma)
    lane = _Lane(np.full(3, 0.5), st, np.random.default_rng(0))
    twin = _Lane(np.full(3, 0.5), st, np.random.default_rng(0))
    X = np.full((lane.es.population_size, 3), 0.3)  # sd 0 < tol_x: the run stops
    twin.es.tell([(x, -1.0) for x in X])  # the first run's last update, as the lane makes it
    end = np.clip(twin.es.mean, 0.0, 1.0)
    assert lane.tell(X, np.ones(X.shape[0]), 100, np.random.default_rng(1), 1.0, []) is True
    assert lane.es.population_size == 14 and lane.es._sigma == (0.25 if restart_sigma is None else restart_sigma)
    assert np.array_equal(lane.es.mean, end)


def test_population_sampling_is_bit_identical_to_cmaes_ask() -> None:
    """The batched sampler reproduces ``cmaes.CMA.ask`` exactly (same stream, same floats),
    generation after generation, clipping at the box included; a change in the installed
    cmaes that breaks this shows here (the sampler reads its internals)."""
    from cmaes import CMA

    d = 9
    rng = np.random.default_rng(3)
    target = rng.random(d)

    def make(popsize: int | None) -> CMA:
        return CMA(mean=np.full(d, 0.9), sigma=0.25, bounds=np.tile([0.0, 1.0], (d, 1)), seed=1234,
                   population_size=popsize, n_max_resampling=0)

    for popsize in (None, 20):
        a, b = make(popsize), make(popsize)
        assert _can_sample_population(b)
        clipped = 0
        for _ in range(25):
            Xa = np.array([a.ask() for _ in range(a.population_size)])
            Xb = _sample_population(b)
            assert Xb.shape == Xa.shape and Xa.tobytes() == Xb.tobytes()
            clipped += int(np.sum((Xa == 0.0) | (Xa == 1.0)))
            vals = np.sum((Xa - target) ** 2, axis=1)
            a.tell(list(zip(Xa, vals)))
            b.tell(list(zip(Xb, vals)))
        assert clipped > 0  # the box was hit: clipping is covered
