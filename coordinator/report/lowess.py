"""LOWESS: tricube-weighted local linear regression (Cleveland 1979), in numpy.

The smoothing curve of the report's per-iteration figure (the paper's Fig. 5 draws a loess
curve). Written here instead of depending on statsmodels for ~40 lines.

At each output point ``x0`` the ``q = ceil(frac * n)`` nearest observations define the
bandwidth ``h`` = distance to the q-th nearest one (R's ``loess`` / ``lowess`` rule); each
observation gets the tricube weight ``w = (1 - (|x - x0| / h)^3)^3`` for ``|x - x0| < h`` (0
beyond), and a straight line is fitted by weighted least squares; its value at ``x0`` is the
smoothed value. With ties in ``x`` (the report has one point per run at every iteration) ``h``
may be 0; then the observations *at* ``x0`` get weight 1 and the fit is their mean. Where the
weighted design has no spread in ``x`` the fit falls back to the weighted mean (local constant).

Optional robustness iterations (``iterations > 0``) reweight by the bisquare of the residuals
over 6 median absolute residuals, as in Cleveland's paper.
"""

from __future__ import annotations

import math

import numpy as np

from shared.errors import ReportError


def _tricube(u: np.ndarray) -> np.ndarray:
    u = np.clip(np.abs(u), 0.0, 1.0)
    return (1.0 - u**3) ** 3


def _fit_at(x0: float, x: np.ndarray, y: np.ndarray, q: int, rw: np.ndarray) -> float:
    d = np.abs(x - x0)
    h = float(np.partition(d, q - 1)[q - 1])
    if h > 0.0:
        w = _tricube(d / h) * (d < h)
    else:
        w = (d == 0.0).astype(float)
    w = w * rw
    sw = w.sum()
    if sw <= 0.0:  # every neighbour was down-weighted to 0 by the robustness step
        w = (d <= h).astype(float)
        sw = w.sum()
    xm = float((w * x).sum() / sw)
    ym = float((w * y).sum() / sw)
    sxx = float((w * (x - xm) ** 2).sum())
    if sxx <= 1e-12 * max(1.0, xm * xm) * sw:
        return ym  # no spread in x among the weighted points: local constant
    slope = float((w * (x - xm) * (y - ym)).sum()) / sxx
    return ym + slope * (x0 - xm)


def lowess(
    x: np.ndarray,
    y: np.ndarray,
    frac: float = 0.75,
    xout: np.ndarray | None = None,
    iterations: int = 0,
) -> np.ndarray:
    """Smooth ``y`` against ``x``; return the smoothed values at ``xout`` (default: at ``x``).

    ``x, y: (n,)`` finite observations, n >= 2; ``frac`` in (0, 1]: the fraction of the
    observations in each local fit (R's ``span``, default 0.75 as in ``loess``); ``xout: (m,)``
    where to evaluate; ``iterations``: robustness iterations (0 = plain weighted least squares).
    Returns ``(m,)`` (or ``(n,)``). Raises :class:`ReportError` on bad input.
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.shape != y.shape:
        raise ReportError(f"lowess: x and y must have the same length, got {x.size} and {y.size}")
    if x.size < 2:
        raise ReportError(f"lowess: need at least 2 observations, got {x.size}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ReportError("lowess: x and y must be finite (drop failed evaluations first)")
    if not (0.0 < frac <= 1.0):
        raise ReportError(f"lowess: frac must be in (0, 1], got {frac}")
    if iterations < 0:
        raise ReportError(f"lowess: iterations must be >= 0, got {iterations}")
    xo = x if xout is None else np.asarray(xout, dtype=float).ravel()
    if not np.isfinite(xo).all():
        raise ReportError("lowess: xout must be finite")
    n = x.size
    q = min(n, max(2, math.ceil(frac * n)))
    rw = np.ones(n)
    for _ in range(iterations):
        fitted = np.array([_fit_at(float(x0), x, y, q, rw) for x0 in x])
        res = y - fitted
        s = float(np.median(np.abs(res)))
        if s <= 0.0:
            break
        rw = np.clip(1.0 - (res / (6.0 * s)) ** 2, 0.0, 1.0) ** 2  # bisquare
    return np.array([_fit_at(float(x0), x, y, q, rw) for x0 in xo])
