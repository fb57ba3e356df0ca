"""The Dudewicz–van der Meulen test against R uniftest's ``dudewicz.unif.test`` semantics.

R is not available here, so :func:`r_dudewicz` re-implements R's code literally (1-based
indices, a loop, explicit clipping of i-m and i+m to 1..n) as an independent second version.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.meta import dvdm
from coordinator.meta.dvdm import dudewicz_van_der_meulen, dvdm_pvalue
from shared.errors import MetaLearningError


def r_dudewicz(x: list[float], m: int | None = None) -> float:
    """uniftest::dudewicz.unif.test's statistic, written as R's loop (with the odd-n window fix)."""
    n = len(x)
    if m is None:
        m = n // 2 if n % 2 else n / 2  # n/2 for even n; floor(n/2) for odd n
    xs = [math.nan] + sorted(x)  # xs[1..n]
    total = 0.0
    for i in range(1, n + 1):
        a = xs[1] if i - m < 1 else xs[int(i - m)]
        b = xs[n] if i + m > n else xs[int(i + m)]
        arg = n / (2 * m) * (b - a)
        total += -math.inf if arg == 0 else math.log(arg, 2)
    return -total / n


def test_hand_computed_values() -> None:
    # n = 4, m = 2, factor 1: spacings 0.6, 0.8, 0.8, 0.5
    h = dudewicz_van_der_meulen([0.9, 0.1, 0.7, 0.4])
    assert h == pytest.approx(-(math.log2(0.6) + 2 * math.log2(0.8) + math.log2(0.5)) / 4, abs=1e-15)
    assert h == pytest.approx(0.5952054, abs=1e-7)
    # n = 3 (odd), m = 1, factor 1.5: spacings 0.3, 0.4, 0.1
    h = dudewicz_van_der_meulen([0.6, 0.2, 0.5])
    assert h == pytest.approx(-(math.log2(0.45) + math.log2(0.6) + math.log2(0.15)) / 3, abs=1e-15)
    assert h == pytest.approx(1.5419781, abs=1e-7)
    # evenly spread points: n = 2, m = 1 -> spacing 0.5 twice, factor 1 -> H = 1
    assert dudewicz_van_der_meulen([0.25, 0.75]) == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 10, 11, 35, 105, 106])
def test_equals_r_loop_version(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(5):
        x = rng.random(n)
        assert dudewicz_van_der_meulen(x) == pytest.approx(r_dudewicz(list(x)), rel=1e-12, abs=1e-12)
        y = rng.beta(0.5, 3.0, n)  # non-uniform data, too
        assert dudewicz_van_der_meulen(y) == pytest.approx(r_dudewicz(list(y)), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("m", [1, 2, 3, 7])
def test_explicit_window_equals_r(m: int) -> None:
    x = np.random.default_rng(m).random(15)
    assert dudewicz_van_der_meulen(x, m=m) == pytest.approx(r_dudewicz(list(x), m=m), rel=1e-12)


def test_ties_give_infinite_statistic_and_zero_p() -> None:
    x = [0.5, 0.5, 0.5, 0.5]
    assert dudewicz_van_der_meulen(x) == math.inf
    h, p = dvdm_pvalue(x, rng=0)
    assert h == math.inf and p == 0.0


def test_pvalue_definition_strictly_greater_no_correction() -> None:
    x = np.random.default_rng(1).random(12)
    h, p = dvdm_pvalue(x, nrepl=500, rng=123)
    # the same replicates, computed one by one with the R-loop statistic
    gen = np.random.default_rng(123)
    reps = [r_dudewicz(list(gen.random(12))) for _ in range(500)]
    assert h == pytest.approx(r_dudewicz(list(x)))
    assert p == sum(r > h for r in reps) / 500


def test_seeded_and_chunked_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    x = np.random.default_rng(2).random(40)
    a = dvdm_pvalue(x, nrepl=2000, rng=9)
    assert dvdm_pvalue(x, nrepl=2000, rng=np.random.default_rng(9)) == a
    monkeypatch.setattr(dvdm, "_CHUNK_ELEMENTS", 40 * 7)  # 7 rows per chunk
    assert dvdm_pvalue(x, nrepl=2000, rng=9) == a


def test_uniform_samples_give_roughly_uniform_p() -> None:
    rng = np.random.default_rng(5)
    ps = np.array([dvdm_pvalue(rng.random(20), nrepl=400, rng=rng)[1] for _ in range(300)])
    # under H0 p ~ U(0,1) (discretised by nrepl): mean 0.5, P(p < 0.15) = 0.15
    assert abs(ps.mean() - 0.5) < 0.06
    frac = float(np.mean(ps < 0.15))
    assert abs(frac - 0.15) < 4 * math.sqrt(0.15 * 0.85 / 300)
    from scipy import stats

    assert stats.kstest(ps, "uniform").pvalue > 0.001


def test_clustered_sample_gives_p_near_zero() -> None:
    rng = np.random.default_rng(6)
    x = np.clip(rng.normal(0.3, 0.03, 35), 0, 1)
    h, p = dvdm_pvalue(x, rng=7)
    assert p < 0.005 and h > 1.0


def test_pvalue_within_monte_carlo_error_of_a_long_run() -> None:
    x = np.random.default_rng(8).beta(1.3, 1.0, 30)  # mildly non-uniform: p in the middle
    _, p_ref = dvdm_pvalue(x, nrepl=40000, rng=1)
    _, p = dvdm_pvalue(x, nrepl=2000, rng=2)
    se = math.sqrt(max(p_ref * (1 - p_ref), 1e-4) / 2000)
    assert abs(p - p_ref) < 4 * se


def test_bad_input() -> None:
    with pytest.raises(MetaLearningError, match="at least 2"):
        dudewicz_van_der_meulen([0.5])
    with pytest.raises(MetaLearningError, match="1-D"):
        dudewicz_van_der_meulen([[0.1, 0.2]])
    with pytest.raises(MetaLearningError, match="NaN"):
        dudewicz_van_der_meulen([0.1, float("nan")])
    with pytest.raises(MetaLearningError, match="window"):
        dudewicz_van_der_meulen([0.1, 0.2, 0.3], m=0)
    with pytest.raises(MetaLearningError, match="nrepl"):
        dvdm_pvalue([0.1, 0.2, 0.3], nrepl=0, rng=1)
