"""Run-consensus bounds: the hull of per-run reductions (``consensus_bounds``,
``reduce_bounds_per_run_for_object``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coordinator.meta.bounds import (
    consensus_bounds,
    reduce_bounds,
    reduce_bounds_for_object,
    reduce_bounds_per_run_for_object,
)
from memory import MemoryStore
from shared.errors import InsufficientDataError, MetaLearningError
from shared.space import DEFAULT_SPACE
from tests.memory.synthetic import fill, score_of


def _run(centre: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """30 iterations of a run that converged near ``centre`` on p1..p9 (scores best there)."""
    rng = np.random.default_rng(seed)
    u = np.clip(centre + rng.normal(0, 0.08, (30, 9)), 0, 1)
    return u, 100 - 100 * np.abs(u - centre).sum(1) + rng.normal(0, 1, 30)


def test_disagreeing_runs_widen_the_box_agreeing_runs_do_not() -> None:
    (ua, ya), (ub, yb) = _run(0.2, 1), _run(0.8, 2)
    a, b = reduce_bounds(ua, ya, rng=1), reduce_bounds(ub, yb, rng=2)
    assert len(a.changed) >= 5 and len(b.changed) >= 5  # each run alone cuts round its incumbent
    hull = consensus_bounds([a, b])
    for n in DEFAULT_SPACE.names:
        assert hull.space[n].lo == min(a.space[n].lo, b.space[n].lo)
        assert hull.space[n].hi == max(a.space[n].hi, b.space[n].hi)
    # run b scored better: the pooled best 35 % are its points, its box excludes run a's incumbent;
    # the hull keeps both
    pooled = reduce_bounds(np.vstack([ua, ub]), np.concatenate([ya, yb + 30]), rng=3)
    inc_a = DEFAULT_SPACE.from_unit(np.full(9, 0.2))
    inc_b = DEFAULT_SPACE.from_unit(np.full(9, 0.8))
    inside = lambda sp, x: all(sp[n].lo <= v <= sp[n].hi for n, v in zip(sp.names, x))  # noqa: E731
    assert not (inside(pooled.space, inc_a) and inside(pooled.space, inc_b))
    assert inside(hull.space, inc_a) and inside(hull.space, inc_b)
    # two runs that agree keep a tight box
    (uc, yc) = _run(0.8, 3)
    tight = consensus_bounds([b, reduce_bounds(uc, yc, rng=4)])
    vol = np.prod([(tight.space[n].hi - tight.space[n].lo) / DEFAULT_SPACE[n].width for n in DEFAULT_SPACE.names])
    assert vol < 0.01
    assert consensus_bounds([a]).space == a.space  # one run: its own box


def test_refuses_empty_and_mixed_spaces() -> None:
    with pytest.raises(MetaLearningError, match="at least one"):
        consensus_bounds([])
    u, y = _run(0.5, 0)
    a = reduce_bounds(u, y, rng=0)
    other = DEFAULT_SPACE.with_bounds({"p1": (-10.0, 10.0)})
    b = reduce_bounds(u, y, other, rng=0)
    with pytest.raises(MetaLearningError, match="one source space"):
        consensus_bounds([a, b])


def test_from_memory_store_and_record(tmp_path: Path) -> None:
    with MemoryStore.open(tmp_path / "m.duckdb") as m:
        ids = fill(m, n_runs=3, conditions=("default",))
        c = reduce_bounds_per_run_for_object(m, "src", rng=5)
        order = [r.source_runs[0] for r in c.per_run]  # ordered by their data, not by id
        assert all(len(r.source_runs) == 1 for r in c.per_run) and sorted(order) == sorted(ids["default"])
        # each per-run box is reduce_bounds_for_object on that run with the shared generator
        gen = np.random.default_rng(5)
        for red, run in zip(c.per_run, order):
            assert red.space == reduce_bounds_for_object(m, "src", rng=gen, runs=[run]).space
        for n in DEFAULT_SPACE.names:
            assert c.space[n].lo == min(r.space[n].lo for r in c.per_run)
        bid = m.put_reduced_bounds(c.to_record())
        got = m.latest_reduced_bounds("src", method="consensus")
        assert got.bounds_id == bid and got.bounds == c.space.bounds()
        assert got.source_runs == sorted(ids["default"]) and len(got.provenance["per_run"]) == 3
        assert m.latest_reduced_bounds("src", method="paper") is None  # never taken for the paper's
        fill(m, object_name="tiny", campaign_id="C2", n_runs=1, n_search=10, conditions=("default",))
        with pytest.raises(InsufficientDataError, match="tiny"):
            reduce_bounds_per_run_for_object(m, "tiny", rng=0)
    assert score_of(np.full((1, 9), 0.5)).shape == (1,)
