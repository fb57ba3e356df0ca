"""The bounds reducer (Algorithm 1), bound extension, bounding box, and memory round trips."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from coordinator.meta.bounds import (
    CODE_VERSION,
    BoundExtension,
    bounding_box,
    bounding_box_for_objects,
    min_iterations,
    reduce_bounds,
    reduce_bounds_for_object,
)
from coordinator.meta.dvdm import dvdm_pvalue
from memory import MemoryStore, RunRecord
from shared.errors import InsufficientDataError, MetaLearningError
from shared.space import DEFAULT_SPACE, SearchSpace
from tests.memory.synthetic import GOOD, fill, score_of


def _source(n: int = 300, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = rng.random((n, 9))
    return u, score_of(u) + rng.normal(0, 2, n)


def test_known_good_region_is_found() -> None:
    u, y = _source()
    r = reduce_bounds(u, y, DEFAULT_SPACE, rng=1)
    assert (r.n_total, r.n_best) == (300, 105)
    p1, p2 = r.params[0], r.params[1]
    assert p1.decision == "raise-lower" and p1.new[1] == 20.0 and p1.new[0] > -20.0
    assert p2.decision == "lower-upper" and p2.new[0] == 5.0 and p2.new[1] < 15.0
    best = DEFAULT_SPACE.from_unit(np.array([GOOD["p1"], GOOD["p2"]] + [0.5] * 7))
    assert r.space["p1"].lo < best[0] and r.space["p2"].hi > best[1]  # the optimum stays inside
    assert {"p1", "p2"} <= set(r.changed)
    assert DEFAULT_SPACE.contains_space(r.space)


def test_each_step_by_hand() -> None:
    """Recompute parameter p1's whole pipeline with plain numpy/scipy calls."""
    u, y = _source(n=40, seed=3)
    r = reduce_bounds(u, y, DEFAULT_SPACE, rng=np.random.default_rng(11), nrepl=500)
    n = math.floor(0.35 * 40)
    assert r.n_best == n == 14
    best = u[np.argsort(-y, kind="stable")[:n]]
    gen = np.random.default_rng(11)
    for j, p in enumerate(r.params):
        h, pv = dvdm_pvalue(best[:, j], nrepl=500, rng=gen)  # same generator, same order
        assert (p.dvdm_statistic, p.p_dvdm) == (h, pv)
        q5, q95 = np.percentile(best[:, j], [5, 95])
        assert (p.q_low, p.q_high) == (q5, q95)
        lo, hi = DEFAULT_SPACE.parameters[j].lo, DEFAULT_SPACE.parameters[j].hi
        if pv >= 0.15:
            assert p.decision == "uniform-kept" and p.new == (lo, hi)
            continue
        w = stats.wilcoxon(best[:, j] - 0.5, method="exact")
        assert p.p_wilcoxon == pytest.approx(w.pvalue, rel=1e-12) and p.wilcoxon_method == "exact"
        med = np.median(best[:, j])
        if w.pvalue < 0.15 and med > 0.5:
            assert p.new == (lo + q5 * (hi - lo), hi)
        elif w.pvalue < 0.15 and med < 0.5:
            assert p.new == (lo, lo + q95 * (hi - lo))
        else:
            assert p.new == (lo + q5 * (hi - lo), lo + q95 * (hi - lo))
    assert r.params[0].decision == "raise-lower"


def test_wilcoxon_pinned_values() -> None:
    from coordinator.meta.bounds import _wilcoxon

    # all 6 differences positive, no ties: exact two-sided p = 2 / 2^6 (R: wilcox.test(x, mu=0.5))
    stat, p, method = _wilcoxon(np.array([0.6, 0.7, 0.8, 0.9, 0.55, 0.65]))
    assert method == "exact" and p == pytest.approx(2 / 64, abs=1e-12) and stat == 0.0
    # ties -> normal approximation with continuity correction, as R:
    x = np.array([0.6, 0.4, 0.7, 0.7, 0.8, 0.9, 0.45, 0.75])
    d = x - 0.5
    ranks = stats.rankdata(np.abs(d))
    v = ranks[d > 0].sum()
    nn = len(d)
    _, counts = np.unique(np.abs(d), return_counts=True)
    sigma = math.sqrt(nn * (nn + 1) * (2 * nn + 1) / 24 - (counts**3 - counts).sum() / 48)
    z = (v - nn * (nn + 1) / 4 - 0.5 * np.sign(v - nn * (nn + 1) / 4)) / sigma
    _, p, method = _wilcoxon(x)
    assert method == "approx+cc" and p == pytest.approx(2 * stats.norm.sf(abs(z)), rel=1e-9)
    # n >= 50 -> approximation even without ties (R: exact only for n < 50)
    _, _, method = _wilcoxon(np.linspace(0.01, 0.99, 50) + 1e-4)
    assert method == "approx+cc"


def test_n_is_floor_of_35_percent_and_ties_are_stable() -> None:
    assert [math.floor(0.35 * n + 1e-9) for n in (20, 31, 300)] == [7, 10, 105]
    u = np.random.default_rng(0).random((20, 9))
    r = reduce_bounds(u, np.full(20, 50.0), rng=0)
    assert r.n_best == 7
    first7 = u[:7]  # equal scores: the first rows in input order are kept
    assert r.params[4].median == float(np.median(first7[:, 4]))


def test_too_few_iterations_says_how_many() -> None:
    assert min_iterations() == 12 and min_iterations(0.35, 10) == 29
    u, y = _source(n=11)
    with pytest.raises(InsufficientDataError, match="has 11 scored search iterations.*at least 12"):
        reduce_bounds(u, y, rng=0, source_object="elbow")
    reduce_bounds(*_source(n=12), rng=0)  # 12 is enough


def test_bad_input_is_refused() -> None:
    u, y = _source(n=30)
    with pytest.raises(MetaLearningError, match="unit cube"):
        reduce_bounds(u * 2, y, rng=0)
    with pytest.raises(MetaLearningError, match="shape"):
        reduce_bounds(u[:, :8], y, rng=0)
    with pytest.raises(MetaLearningError, match="scores"):
        reduce_bounds(u, y[:-1], rng=0)
    with pytest.raises(MetaLearningError, match="finite"):
        reduce_bounds(u, np.where(np.arange(30) == 3, np.nan, y), rng=0)


def test_degenerate_parameter_keeps_its_bounds() -> None:
    u, y = _source(n=60)
    u[:, 5] = 0.5  # every point has the same p6 -> DvdM H = inf, Wilcoxon n.s., box of width 0
    r = reduce_bounds(u, y, rng=0)
    assert r.params[5].p_dvdm == 0.0 and r.params[5].decision == "degenerate-kept"
    assert r.params[5].new == r.params[5].old


def test_bound_extension_widens_a_piled_bound_up_to_the_hard_limit() -> None:
    rng = np.random.default_rng(4)
    u = rng.random((200, 9))
    u[:, 0] = u[:, 0] ** 0.2  # like a BO run that kept sampling against p1's upper bound
    y = 100 * u[:, 0] ** 8  # the best points pile against p1's upper bound
    hard = DEFAULT_SPACE.with_bounds({"p1": (-20.0, 35.0)})
    r0 = reduce_bounds(u, y, rng=0)
    assert r0.params[0].new[1] == 20.0 and r0.method == "paper"
    r = reduce_bounds(u, y, rng=0, extension=BoundExtension(hard_limits=hard, step=0.5))
    p1 = r.params[0]
    assert p1.extended == (False, True) and r.method == "extension"
    assert p1.new == (r0.params[0].new[0], 35.0)  # 20 + 0.5 * 40 = 40, capped at the hard limit 35
    assert all(p.extended == (False, False) for p in r.params[1:])  # no room beyond the defaults
    assert r.thresholds["extension"]["hard_limits"] is not None
    with pytest.raises(MetaLearningError, match="contain"):
        reduce_bounds(u, y, rng=0, extension=BoundExtension(hard_limits=DEFAULT_SPACE.with_bounds({"p1": (0, 1)})))


def test_bounding_box() -> None:
    pts = DEFAULT_SPACE.from_unit(np.array([[0.2] * 9, [0.4] * 9, [0.3] * 9]))
    box = bounding_box(pts)
    assert box.space["p1"].lo == pytest.approx(-20 + 0.2 * 40) and box.space["p1"].hi == pytest.approx(-20 + 0.4 * 40)
    wide = bounding_box(pts, margin=0.1)
    assert wide.space["p1"].lo == pytest.approx(-20 + 0.1 * 40)
    assert DEFAULT_SPACE.contains_space(bounding_box(pts, margin=5.0).space)  # stays inside
    one = bounding_box(pts[:1], min_width=0.1)
    assert one.space["p2"].hi - one.space["p2"].lo == pytest.approx(0.1 * 10)
    edge = bounding_box(DEFAULT_SPACE.lower[None, :], min_width=0.1)  # a corner point: box shifted inside
    assert edge.space["p1"].lo == -20.0 and edge.space["p1"].hi == pytest.approx(-16.0)
    many = np.vstack([np.repeat(pts[1:2], 19, axis=0), DEFAULT_SPACE.upper[None, :]])  # one outlier
    assert bounding_box(many).space["p1"].hi == 20.0
    assert bounding_box(many, slack_quantile=0.1).space["p1"].hi < 0.0  # slack variant drops it
    with pytest.raises(MetaLearningError, match="outside"):
        bounding_box(pts * 10)
    with pytest.raises(MetaLearningError, match="shape"):
        bounding_box(np.zeros((0, 9)))


def test_reduce_from_memory_and_store_with_provenance(tmp_path: Path) -> None:
    with MemoryStore.open(tmp_path / "m.duckdb") as m:
        ids = fill(m, n_runs=2, conditions=("default",), fail_every=10)
        r = reduce_bounds_for_object(m, "src", rng=0)
        assert r.n_total == 2 * 27 and r.n_best == math.floor(0.35 * 54)
        assert r.source_runs == tuple(sorted(ids["default"]))
        assert r.params[0].decision == "raise-lower" and r.params[1].decision == "lower-upper"
        bid = m.put_reduced_bounds(r.to_record())
        got = m.latest_reduced_bounds("src")
        assert got.bounds_id == bid and got.bounds == r.space.bounds()
        assert got.source_bounds == DEFAULT_SPACE.bounds() and got.code_version == CODE_VERSION
        prov = got.provenance
        assert prov["N"] == r.n_total and prov["n"] == r.n_best
        assert prov["thresholds"]["alpha_dvdm"] == 0.15 and prov["thresholds"]["nrepl"] == 2000
        assert [p["p_dvdm"] for p in prov["params"]] == [p.p_dvdm for p in r.params]
        assert json.loads(json.dumps(prov)) == prov
        # the bounding box of the (only) similar object's best points, stored too
        box = bounding_box_for_objects(m, ["src"], per_run=3)
        assert box.n_points == 6
        m.put_reduced_bounds(box.to_record("target", source_runs=ids["default"]))
        assert m.latest_reduced_bounds("target", method="bbox").n_total == 6


def test_tied_best_points_are_stored_with_json_safe_provenance(tmp_path: Path) -> None:
    """Best points piled on a bound (BO clips CMA-ES samples onto the box, so exact ties are
    common) give DvdM's H = +inf (p = 0, non-uniform) and, when all sit at 0.5, a NaN Wilcoxon
    statistic: the decision stands and the provenance stores them as strings (a regression:
    storing once failed with "Out of range float values are not JSON compliant")."""
    rng = np.random.default_rng(5)
    u = rng.random((40, 9))
    scores = rng.random(40)
    best = np.argsort(-scores, kind="stable")[:14]
    u[best, 0] = 1.0  # p1: every best point on the upper bound
    u[best, 1] = 0.5  # p2: every best point exactly in the middle
    r = reduce_bounds(u, scores, rng=0, source_object="src")
    p1, p2 = r.params[0], r.params[1]
    assert p1.dvdm_statistic == math.inf and p1.p_dvdm == 0.0 and p1.decision == "degenerate-kept"
    assert math.isnan(p2.wilcoxon_statistic) and p2.decision == "degenerate-kept"
    prov = r.provenance()
    assert prov["params"][0]["dvdm_statistic"] == "Infinity"
    assert prov["params"][1]["wilcoxon_statistic"] == "NaN"
    json.dumps(prov, allow_nan=False)
    with MemoryStore.open(tmp_path / "m.duckdb") as m:
        m.put_reduced_bounds(r.to_record())
        got = m.latest_reduced_bounds("src")
        assert got.provenance == prov and got.bounds == r.space.bounds()


def test_from_memory_errors(tmp_path: Path) -> None:
    with MemoryStore.open(tmp_path / "m.duckdb") as m:
        with pytest.raises(InsufficientDataError, match="no scored search iterations.*at least 12"):
            reduce_bounds_for_object(m, "ghost", rng=0)
        fill(m, n_runs=1, n_search=10, conditions=("default",))
        with pytest.raises(InsufficientDataError, match="has 10 .*at least 12"):
            reduce_bounds_for_object(m, "src", rng=0)
        fill(m, campaign_id="C2", n_runs=1, conditions=("default",))
        run = m.get_run("C2/src/default/0")
        m.put_run(run.model_copy(update={"bounds": SearchSpace.from_bounds(
            {**DEFAULT_SPACE.bounds(), "p1": (-30.0, 30.0)}).bounds()}))
        with pytest.raises(MetaLearningError, match="2 different bounds"):
            reduce_bounds_for_object(m, "src", rng=0)
        r = reduce_bounds_for_object(m, "src", rng=0, runs=["C2/src/default/0"])
        assert r.source_space["p1"].lo == -30.0 and r.space["p1"].lo >= -30.0
        m.put_run(run.model_copy(update={"bounds": SearchSpace.from_bounds(
            {**DEFAULT_SPACE.bounds(), "p1": (0.0, 20.0)}).bounds()}))
        with pytest.raises(MetaLearningError, match="outside the bounds its run used"):
            reduce_bounds_for_object(m, "src", rng=0, runs=["C2/src/default/0"])
        assert isinstance(run, RunRecord)


def test_condition_picks_runs_with_one_set_of_bounds(tmp_path: Path) -> None:
    with MemoryStore.open(tmp_path / "m.duckdb") as m:
        ids = fill(m, n_runs=1, conditions=("default", "reduced"))
        wide = SearchSpace.from_bounds({**DEFAULT_SPACE.bounds(), "p1": (-30.0, 30.0)}).bounds()
        (rid,) = ids["reduced"]
        m.put_run(m.get_run(rid).model_copy(update={"bounds": wide}))
        with pytest.raises(MetaLearningError, match="condition="):
            reduce_bounds_for_object(m, "src", rng=0)
        r = reduce_bounds_for_object(m, "src", rng=0, condition="default")
        assert r.source_runs == tuple(ids["default"]) and r.source_space == DEFAULT_SPACE
        r = reduce_bounds_for_object(m, "src", rng=0, condition="reduced")
        assert r.source_runs == (rid,) and r.source_space["p1"].lo == -30.0


def test_reduction_does_not_depend_on_how_run_ids_sort(tmp_path: Path) -> None:
    """The same runs (same data) under other campaign ids: the reducer reads them in another id
    order, yet gives the same bounds and the same statistics (pooled and per-run consensus). A
    campaign rerun gets new ids; the reducer must not see them."""
    from coordinator.meta.bounds import reduce_bounds_per_run_for_object

    got = []
    for first, second in (("a", "b"), ("c", "b")):  # the first campaign's runs sort before, then after
        with MemoryStore.open(tmp_path / f"{first}.duckdb") as m:
            fill(m, object_name="src", campaign_id=first, conditions=("default",), n_runs=2, seed=1)
            fill(m, object_name="src", campaign_id=second, conditions=("default",), n_runs=2, seed=2)
            pooled = reduce_bounds_for_object(m, "src", rng=3)
            cons = reduce_bounds_per_run_for_object(m, "src", rng=3)
            prov = {k: v for k, v in pooled.provenance().items() if k != "source_runs"}
            per_run = sorted(json.dumps({"bounds": r.space.bounds(), "params": r.provenance()["params"]}, sort_keys=True)
                             for r in cons.per_run)  # the Monte-Carlo p-values of each run's reduction
            got.append((pooled.space.bounds(), json.dumps(prov, sort_keys=True), cons.space.bounds(), per_run))
    assert got[0] == got[1]
