"""LOWESS (tricube local linear regression): exact cases, an independent loop, ties, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.report.lowess import lowess
from shared.errors import ReportError


def _reference(x: np.ndarray, y: np.ndarray, x0: float, frac: float) -> float:
    """Cleveland's local linear fit at x0, written out independently: q nearest points, h = the
    q-th smallest distance, tricube weights, weighted least squares via lstsq."""
    n = len(x)
    q = max(2, math.ceil(frac * n))
    d = np.abs(x - x0)
    h = sorted(d)[q - 1]
    w = np.array([(1 - (di / h) ** 3) ** 3 if di < h else 0.0 for di in d])
    A = np.stack([np.ones(n), x - x0], axis=1) * np.sqrt(w)[:, None]
    coef, *_ = np.linalg.lstsq(A, y * np.sqrt(w), rcond=None)
    return float(coef[0])


def test_a_straight_line_is_reproduced_exactly() -> None:
    x = np.linspace(0, 10, 23)
    y = 3.0 - 0.7 * x
    np.testing.assert_allclose(lowess(x, y, frac=0.3), y, atol=1e-10)
    np.testing.assert_allclose(lowess(x, y, frac=0.3, xout=[0.25, 9.9]), 3.0 - 0.7 * np.array([0.25, 9.9]), atol=1e-10)


def test_matches_an_independent_implementation() -> None:
    rng = np.random.default_rng(3)
    x = np.sort(rng.uniform(0, 5, 40))
    y = np.sin(x) + rng.normal(0, 0.2, x.size)
    for frac in (0.2, 0.5, 0.75, 1.0):
        got = lowess(x, y, frac=frac, xout=[0.3, 1.7, 2.5, 4.9])
        want = [_reference(x, y, x0, frac) for x0 in (0.3, 1.7, 2.5, 4.9)]
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_hand_computed_value() -> None:
    # x = 0..4, y = 0,1,0,1,0, frac 0.6 -> q = 3; at x0 = 2: d = 2,1,0,1,2, h = 1 -> only x=2
    # gets weight (d < h), so the fit is local constant 0.
    x = np.arange(5.0)
    y = np.array([0.0, 1.0, 0.0, 1.0, 0.0])
    assert lowess(x, y, frac=0.6, xout=[2.0])[0] == pytest.approx(0.0)
    # frac 1 -> q = 5, h = 2: weights (1-(d/2)^3)^3 = 0, 0.669921875, 1, 0.669921875, 0 ->
    # symmetric, the slope is 0 and the value the weighted mean 2*0.6699/(1+2*0.6699)
    w = (1 - 0.5**3) ** 3
    assert lowess(x, y, frac=1.0, xout=[2.0])[0] == pytest.approx(2 * w / (1 + 2 * w))


def test_tied_x_values_one_point_per_run_and_iteration() -> None:
    rng = np.random.default_rng(0)
    its = np.repeat(np.arange(1, 36), 12).astype(float)  # 12 runs x 35 iterations
    y = 60 + 0.5 * its + rng.normal(0, 5, its.size)
    sm = lowess(its, y, frac=0.75, xout=np.arange(1, 36))
    assert np.all(np.isfinite(sm))
    np.testing.assert_allclose(sm, 60 + 0.5 * np.arange(1, 36), atol=2.5)
    # very small span: the neighbourhood is the tie group itself (h = 0) -> that iteration's mean
    sm0 = lowess(its, y, frac=0.01, xout=[5.0])
    assert sm0[0] == pytest.approx(y[its == 5].mean())


def test_robustness_iterations_resist_an_outlier() -> None:
    x = np.arange(20.0)
    y = 2 * x + 1
    y[10] = 500.0
    plain = lowess(x, y, frac=0.5, xout=[10.0])[0]
    robust = lowess(x, y, frac=0.5, xout=[10.0], iterations=3)[0]
    assert abs(robust - 21.0) < 1.0 < abs(plain - 21.0)


@pytest.mark.parametrize("kw, msg", [
    (dict(x=[1.0, 2.0], y=[1.0]), "same length"),
    (dict(x=[1.0], y=[1.0]), "at least 2"),
    (dict(x=[1.0, float("nan")], y=[1.0, 2.0]), "finite"),
    (dict(x=[1.0, 2.0], y=[1.0, 2.0], frac=0.0), "frac"),
    (dict(x=[1.0, 2.0], y=[1.0, 2.0], frac=1.5), "frac"),
    (dict(x=[1.0, 2.0], y=[1.0, 2.0], iterations=-1), "iterations"),
    (dict(x=[1.0, 2.0], y=[1.0, 2.0], xout=[float("inf")]), "xout"),
])
def test_bad_input_is_refused(kw: dict, msg: str) -> None:
    with pytest.raises(ReportError, match=msg):
        lowess(**kw)
