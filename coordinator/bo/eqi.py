"""Expected Quantile Improvement (Picheny, Ginsbourger, Richet & Caplin, Technometrics 2013).

Pure functions over a posterior (``mu``, ``s`` arrays of the same shape), minimisation form
(the engine uses ``y = −score``). With ``z = Φ⁻¹(β)``:

- ``q_min = min_i [μ(x_i) + z·s(x_i)]`` over the evaluated points (:func:`quantile_min`);
- ``m_Q = μ + z·sqrt(τ²s²/(τ²+s²))``, ``s_Q = s²/sqrt(τ²+s²)`` (:func:`quantile_moments`);
- ``u = (q_min − m_Q)/s_Q``, ``EQI = (q_min − m_Q)Φ(u) + s_Q φ(u)``; EQI = 0 where ``s < 1e-6``.

``variant="picheny"`` (default) is the formula above. ``variant="mlrmbo"`` reproduces mlrMBO's
``infillCritEQI``, which writes the noise *sd* τ where Picheny has the variance τ² inside the
``m_Q`` square root: ``m_Q = μ + z·sqrt(τ s²/(τ + s²))``.

:func:`log_eqi` is the same criterion on a log scale, computed without underflow (for the
CMA-ES ranking, where EQI underflows to 0 far from the data and every such point would tie).
:func:`log_ei` is plain expected improvement below ``q_min`` on the same log scale, an
alternative criterion (``BOConfig.infill_criterion = "ei"``), not the paper's.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Literal

import numpy as np
from scipy.special import erfcx, ndtr, ndtri

EQIVariant = Literal["picheny", "mlrmbo"]
S_MIN = 1e-6
_SQRT_2PI = math.sqrt(2.0 * math.pi)
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
_SQRT2 = math.sqrt(2.0)
_SQRT_HALF_PI = math.sqrt(math.pi / 2.0)


@lru_cache(maxsize=64)
def z_of_beta(beta: float) -> float:
    """``Φ⁻¹(β)``; ``β = 0.65`` gives 0.38532."""
    if not 0.0 < beta < 1.0:
        raise ValueError(f"beta must be in (0, 1), got {beta}")
    return float(ndtri(beta))


def quantile_min(mu_obs: np.ndarray, s_obs: np.ndarray, beta: float = 0.65) -> float:
    """``q_min = min_i μ(x_i) + Φ⁻¹(β)·s(x_i)`` over the evaluated points ``(n,)``."""
    return float(np.min(np.asarray(mu_obs) + z_of_beta(beta) * np.asarray(s_obs)))


def quantile_moments(
    mu: np.ndarray, s: np.ndarray, tau2: float, beta: float = 0.65, variant: EQIVariant = "picheny"
) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``m_Q`` and sd ``s_Q`` of the updated β-quantile at the candidates (same shape).

    Picheny 2013: ``m_Q = μ + z·sqrt(τ²s²/(τ²+s²))``, ``s_Q = s²/sqrt(τ²+s²)``; with
    ``variant="mlrmbo"`` the first τ² (both places inside ``m_Q``) is τ.
    """
    t = _tau_term(tau2, variant)
    with np.errstate(divide="ignore", invalid="ignore"):
        return _quantile_moments(np.asarray(mu, dtype=float), np.asarray(s, dtype=float), tau2, t, z_of_beta(beta))


def _tau_term(tau2: float, variant: str) -> float:
    """The noise term inside ``m_Q``: τ² (Picheny) or τ (mlrMBO); checks both arguments."""
    if not (math.isfinite(tau2) and tau2 >= 0.0):
        raise ValueError(f"tau2 must be a finite variance >= 0, got {tau2}")
    if variant == "picheny":
        return tau2
    if variant == "mlrmbo":
        return math.sqrt(tau2)  # mlrMBO's τ-for-τ² slip, kept for reproduction
    raise ValueError(f"unknown EQI variant {variant!r}; use 'picheny' or 'mlrmbo'")


def _nan_to_num(x: np.ndarray) -> np.ndarray:
    """``np.nan_to_num(x)`` with a fast path for the usual all-finite array (returned as is)."""
    return x if np.isfinite(x).all() else np.nan_to_num(x)


def _quantile_moments(
    mu: np.ndarray, s: np.ndarray, tau2: float, t: float, z: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`quantile_moments` for float arrays, checked ``t`` and ``z``; the caller holds an
    ``np.errstate`` that ignores division and invalid-value warnings."""
    s2 = s**2
    m_q = mu + z * np.sqrt(_nan_to_num(t * s2 / (t + s2)))
    s_q = _nan_to_num(s2 / np.sqrt(tau2 + s2))
    return m_q, s_q


def eqi(
    mu: np.ndarray,
    s: np.ndarray,
    q_min: float,
    tau2: float,
    beta: float = 0.65,
    variant: EQIVariant = "picheny",
) -> np.ndarray:
    """EQI at candidates with posterior mean ``mu`` and sd ``s`` (arrays, same shape)."""
    s = np.asarray(s, dtype=float)
    m_q, s_q = quantile_moments(mu, s, tau2, beta, variant)
    diff = q_min - m_q
    with np.errstate(divide="ignore", invalid="ignore"):
        u = diff / s_q
        val = diff * ndtr(u) + s_q * np.exp(-0.5 * u * u) / _SQRT_2PI
    return np.where(s < S_MIN, 0.0, val)


def _log_h(u: np.ndarray) -> np.ndarray:
    """``log(u Φ(u) + φ(u))`` for any real ``u``, without underflow or cancellation.

    ``u > −1``: directly. ``u ≤ −1``: ``h(u) = φ(u)(1 − a·M(a))`` with ``a = −u`` and the Mills
    ratio ``M(a) = sqrt(π/2)·erfcx(a/√2)``; for ``a ≥ 1e3`` the asymptote ``h ≈ φ(u)/a²``.
    """
    u = np.asarray(u, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return np.asarray(_log_h_core(u))


def _log_h_core(u: np.ndarray) -> np.ndarray:
    """:func:`_log_h` for a float array under the caller's ``np.errstate``. A branch that no
    element takes is not computed (the other elements' floats are the same either way)."""
    up = u > -1.0
    n_up = int(np.count_nonzero(up))
    if n_up == up.size:
        return np.log(u * ndtr(u) + np.exp(-0.5 * u * u) / _SQRT_2PI)
    a = np.maximum(-u, 1.0)
    inner = 1.0 - a * _SQRT_HALF_PI * erfcx(a / _SQRT2)
    tail = np.where(a < 1e3, np.log(np.maximum(inner, 1e-300)), -2.0 * np.log(a))
    asym = -0.5 * a * a - _LOG_SQRT_2PI + tail
    if n_up == 0:
        return asym
    direct = np.log(u * ndtr(u) + np.exp(-0.5 * u * u) / _SQRT_2PI)
    return np.where(up, direct, asym)


def log_eqi(
    mu: np.ndarray,
    s: np.ndarray,
    q_min: float,
    tau2: float,
    beta: float = 0.65,
    variant: EQIVariant = "picheny",
) -> np.ndarray:
    """``log EQI`` (−inf where ``s < 1e-6``), exact in regions where :func:`eqi` underflows."""
    t = _tau_term(tau2, variant)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        out = _log_eqi(np.asarray(mu, dtype=float), np.asarray(s, dtype=float), q_min, tau2, t, z_of_beta(beta))
    return np.asarray(out)


def _log_eqi(mu: np.ndarray, s: np.ndarray, q_min: float, tau2: float, t: float, z: float) -> np.ndarray:
    """:func:`log_eqi` for float arrays, checked ``t`` and ``z``, under the caller's
    ``np.errstate`` (divide, invalid and overflow ignored); the same floats."""
    small = s < S_MIN
    any_small = bool(small.any())
    s_safe = np.where(small, 1.0, s) if any_small else s
    m_q, s_q = _quantile_moments(mu, s_safe, tau2, t, z)
    u = (q_min - m_q) / s_q
    out = np.log(s_q) + _log_h_core(u)
    return np.where(small, -np.inf, out) if any_small else out


class LogEQI:
    """``log EQI`` as a prepared callable ``(mu, s) -> log EQI`` for one ``q_min``, τ², β and
    variant (arguments checked once): the infill search calls it once per CMA-ES generation.
    The same floats as :func:`log_eqi`."""

    def __init__(self, q_min: float, tau2: float, beta: float = 0.65, variant: EQIVariant = "picheny") -> None:
        self.q_min, self.tau2 = float(q_min), float(tau2)
        self.t, self.z = _tau_term(self.tau2, variant), z_of_beta(beta)

    def __call__(self, mu: np.ndarray, s: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return _log_eqi(np.asarray(mu, dtype=float), np.asarray(s, dtype=float), self.q_min, self.tau2, self.t, self.z)


def log_ei(mu: np.ndarray, s: np.ndarray, q_min: float) -> np.ndarray:
    """``log EI``: log of ``E[max(q_min − Y, 0)]``, ``Y ~ N(mu, s²)`` (−inf where ``s < 1e-6``).

    ``EI = s·h(u)`` with ``u = (q_min − mu)/s`` and ``h(u) = uΦ(u) + φ(u)``; ``s`` is meant to be
    the sd of the *latent* function (``BOConfig.infill_criterion = "ei"``), ``q_min`` the same
    threshold as EQI's. Not the paper's criterion: an alternative offered beside EQI.
    """
    s = np.asarray(s, dtype=float)
    small = s < S_MIN
    s_safe = np.where(small, 1.0, s)
    u = (q_min - np.asarray(mu, dtype=float)) / s_safe
    return np.where(small, -np.inf, np.log(s_safe) + _log_h(u))


class EQI:
    """EQI as a tiny object over a posterior: ``EQI(q_min, tau2, beta, variant)(mu, s)``."""

    def __init__(self, q_min: float, tau2: float, beta: float = 0.65, variant: EQIVariant = "picheny") -> None:
        self.q_min, self.tau2, self.beta, self.variant = float(q_min), float(tau2), float(beta), variant

    def __call__(self, mu: np.ndarray, s: np.ndarray) -> np.ndarray:
        return eqi(mu, s, self.q_min, self.tau2, self.beta, self.variant)

    def log(self, mu: np.ndarray, s: np.ndarray) -> np.ndarray:
        return log_eqi(mu, s, self.q_min, self.tau2, self.beta, self.variant)
