"""EQI on hand-built posteriors (no fitted GP): the values of algorithms.md, both variants."""

import math

import numpy as np
import pytest

from coordinator.bo.eqi import EQI, eqi, log_ei, log_eqi, quantile_min, quantile_moments, z_of_beta


def test_z_of_beta() -> None:
    assert z_of_beta(0.65) == pytest.approx(0.38532, abs=1e-5)
    with pytest.raises(ValueError):
        z_of_beta(1.0)


@pytest.mark.parametrize(
    ("tau2", "variant", "expected"),
    [
        (1e-4, "mlrmbo", 0.052),
        (1e-4, "picheny", 0.067),
        (1e-2, "mlrmbo", 0.035),
        (1e-2, "picheny", 0.041),
    ],
)
def test_hand_values(tau2: float, variant: str, expected: float) -> None:
    # μ = −0.6, s = 0.1, q_min = −0.55, β = 0.65 (algorithms.md), 2 significant digits
    got = float(eqi(np.array([-0.6]), np.array([0.1]), -0.55, tau2, 0.65, variant)[0])
    assert round(got, 3) == expected


def test_hand_value_by_formula() -> None:
    # picheny, τ² = 1e-4, written out step by step
    mu, s, q, t2, z = -0.6, 0.1, -0.55, 1e-4, 0.3853204664075676
    m_q = mu + z * math.sqrt(t2 * s * s / (t2 + s * s))
    s_q = s * s / math.sqrt(t2 + s * s)
    u = (q - m_q) / s_q
    phi = math.exp(-u * u / 2) / math.sqrt(2 * math.pi)
    cdf = 0.5 * (1 + math.erf(u / math.sqrt(2)))
    ref = (q - m_q) * cdf + s_q * phi
    assert float(eqi(np.array([mu]), np.array([s]), q, t2)[0]) == pytest.approx(ref, rel=1e-12)
    mq, sq = quantile_moments(np.array([mu]), np.array([s]), t2)
    assert mq[0] == pytest.approx(m_q, rel=1e-12) and sq[0] == pytest.approx(s_q, rel=1e-12)


def test_variants_differ_only_in_m_q() -> None:
    mu, s = np.array([-0.6, 0.2]), np.array([0.1, 0.3])
    mp, sp = quantile_moments(mu, s, 0.01, variant="picheny")
    mm, sm = quantile_moments(mu, s, 0.01, variant="mlrmbo")
    assert np.array_equal(sp, sm)
    assert np.all(mm > mp)  # τ = 0.1 > τ² = 0.01 inflates the quantile
    with pytest.raises(ValueError, match="unknown EQI variant"):
        quantile_moments(mu, s, 0.01, variant="other")  # type: ignore[arg-type]


def test_zero_where_sd_tiny_and_nonnegative() -> None:
    mu = np.linspace(-2, 2, 50)
    s = np.where(np.arange(50) % 5 == 0, 1e-7, 0.2)
    v = eqi(mu, s, -0.5, 0.01)
    assert np.all(v[s < 1e-6] == 0.0)
    assert np.all(v >= 0.0)
    assert np.all(np.isneginf(log_eqi(mu, s, -0.5, 0.01)[s < 1e-6]))


def test_eqi_monotone_in_mean() -> None:
    mu = np.linspace(-1, 1, 21)
    v = eqi(mu, np.full(21, 0.2), 0.0, 0.01)
    assert np.all(np.diff(v) < 0)


def test_log_eqi_matches_log_and_survives_underflow() -> None:
    mu = np.linspace(-1.0, 60.0, 200)
    s = np.full(200, 0.3)
    v = eqi(mu, s, -0.5, 0.01)
    lv = log_eqi(mu, s, -0.5, 0.01)
    pos = v > 1e-250
    assert np.allclose(lv[pos], np.log(v[pos]), rtol=1e-9, atol=1e-9)
    assert np.any(v == 0.0)  # the plain EQI underflows far away ...
    assert np.all(np.isfinite(lv))  # ... the log form still ranks those points
    assert np.all(np.diff(lv) < 0)


def test_quantile_min_and_object() -> None:
    mu, s = np.array([1.0, 0.0, 0.5]), np.array([0.1, 1.0, 0.1])
    z = z_of_beta(0.65)
    assert quantile_min(mu, s) == pytest.approx(min(1 + 0.1 * z, z, 0.5 + 0.1 * z))
    crit = EQI(q_min=-0.55, tau2=1e-4)
    assert float(crit(np.array([-0.6]), np.array([0.1]))[0]) == pytest.approx(0.06698, abs=1e-5)
    assert float(np.exp(crit.log(np.array([-0.6]), np.array([0.1]))[0])) == pytest.approx(0.06698, abs=1e-5)


def test_log_ei_hand_value_and_tails() -> None:
    # μ = −0.6, s = 0.1, q_min = −0.55: u = 0.5, h(u) = 0.5·Φ(0.5) + φ(0.5) = 0.34573 + 0.35207
    # = 0.69780, EI = s·h = 0.069780
    got = float(np.exp(log_ei(np.array([-0.6]), np.array([0.1]), -0.55)[0]))
    assert got == pytest.approx(0.069780, abs=5e-6)
    # far below the threshold EI underflows; log EI stays finite and decreasing, and matches
    # the direct formula where that is representable
    mu = np.array([-0.6, 0.0, 1.0, 10.0, 100.0])
    v = log_ei(mu, np.full(5, 0.1), -0.55)
    assert np.all(np.isfinite(v)) and np.all(np.diff(v) < 0)
    u = (-0.55 - mu[1]) / 0.1
    direct = 0.1 * (u * 0.5 * (1 + math.erf(u / math.sqrt(2))) + math.exp(-u * u / 2) / math.sqrt(2 * math.pi))
    assert v[1] == pytest.approx(math.log(direct), rel=1e-9)
    assert log_ei(np.array([0.0]), np.array([1e-7]), -0.55)[0] == -np.inf
