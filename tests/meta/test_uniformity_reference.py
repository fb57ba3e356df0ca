"""The reducer's ``uniformity_reference="sample"`` option (DvdM against random subsets of the
source's own points) and :func:`dvdm_subset_pvalue`."""

from __future__ import annotations

import numpy as np
import pytest

from coordinator.meta.bounds import reduce_bounds
from coordinator.meta.dvdm import dudewicz_van_der_meulen, dvdm_subset_pvalue
from shared.errors import MetaLearningError
from shared.space import DEFAULT_SPACE
from tests.memory.synthetic import score_of


def _bo_like(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """60 iterations like 2 BO runs: 20 uniform initial points, 40 infill points clustered round
    two incumbents; scores pure noise (they say nothing about where the good region is)."""
    rng = np.random.default_rng(seed)
    init = rng.random((20, 9))
    inc = rng.random((2, 9))
    infill = np.clip(np.repeat(inc, 20, axis=0) + rng.normal(0, 0.05, (40, 9)), 0, 1)
    return np.vstack([init, infill]), rng.normal(30, 10, 60)


def test_sample_reference_does_not_cut_on_where_bo_sampled() -> None:
    cuts_uniform, cuts_sample = [], []
    for seed in range(4):
        u, y = _bo_like(seed)
        cuts_uniform.append(len(reduce_bounds(u, y, rng=seed, nrepl=500).changed))
        cuts_sample.append(len(reduce_bounds(u, y, rng=seed, nrepl=500, uniformity_reference="sample").changed))
    # the paper's reference calls BO's clusters "non-uniform" although the scores are noise
    assert np.mean(cuts_uniform) >= 5
    # against the sampled points only the (absent) selection by score counts: ~ alpha * 9 cuts
    assert np.mean(cuts_sample) <= 2.5
    assert np.mean(cuts_sample) < np.mean(cuts_uniform) - 3


def test_sample_reference_still_finds_a_real_good_region() -> None:
    rng = np.random.default_rng(0)
    u = rng.random((300, 9))
    y = score_of(u) + rng.normal(0, 2, 300)
    r = reduce_bounds(u, y, rng=1, uniformity_reference="sample")
    assert {"p1", "p2"} <= set(r.changed)
    assert r.thresholds["uniformity_reference"] == "sample"
    assert reduce_bounds(u, y, rng=1).thresholds["uniformity_reference"] == "uniform"


def test_default_is_the_paper() -> None:
    u, y = _bo_like(9)
    a = reduce_bounds(u, y, rng=3, nrepl=300)
    b = reduce_bounds(u, y, rng=3, nrepl=300, uniformity_reference="uniform")
    assert a.space == b.space and [p.p_dvdm for p in a.params] == [p.p_dvdm for p in b.params]


def test_subset_pvalue() -> None:
    pool = np.random.default_rng(1).random(50)
    # the whole pool as the subset: every "random subset" is the pool itself -> p = 1
    h, p = dvdm_subset_pvalue(pool, pool, 200, rng=0)
    assert h == dudewicz_van_der_meulen(pool) and p == 1.0
    # a tight cluster drawn from a spread pool is significant; the +1 correction bounds p below
    sub = np.sort(pool)[:10]
    _, p = dvdm_subset_pvalue(sub, pool, 199, rng=0)
    assert p == pytest.approx(1 / 200) or p < 0.05
    assert p >= 1 / 200
    with pytest.raises(MetaLearningError, match="larger than the pool"):
        dvdm_subset_pvalue(pool, pool[:10], 10, rng=0)


def test_bad_reference_is_refused() -> None:
    u, y = _bo_like(0)
    with pytest.raises(MetaLearningError, match="uniformity_reference"):
        reduce_bounds(u, y, rng=0, uniformity_reference="beta")  # type: ignore[arg-type]
