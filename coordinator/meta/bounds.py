"""Parameter-bounds reduction (Petit et al. 2020, Algorithm 1) and two selectable variants.

:func:`reduce_bounds` follows ``docs/algorithms.md`` "Bounds reduction" exactly:

1. keep the best ``keep_fraction`` (35 %) of the source object's scored search iterations
   (initial + infill, never the final repeats): ``n = floor(0.35 N)``, ties by a stable rule
   (higher score first; equal scores keep their input order);
2. per parameter, the Dudewicz–van der Meulen test of U(0, 1) (:mod:`coordinator.meta.dvdm`,
   Monte-Carlo p-value, ``nrepl`` = 2000, seeded); non-uniform when ``p < alpha_dvdm`` (0.15);
3. if non-uniform, the two-sided one-sample Wilcoxon signed-rank test of ``x - 0.5``
   (exact when n < 50 and no ties/zeros, else the normal approximation with continuity
   correction, as R's ``wilcox.test``); significant when ``p < alpha_wilcoxon`` (0.15):
   median > 0.5 -> lower bound = 5th percentile; median < 0.5 -> upper bound = 95th percentile;
   not significant -> both; numpy linear percentiles (R type 7), mapped back ``lo + q (hi - lo)``.

Beyond the paper, selectable:

- **bound extension** (:class:`BoundExtension`): when the best points pile up against a bound
  the reduction kept, widen that bound, never beyond a hard limit the user sets;
- **bounding box** (:func:`bounding_box`, Perrone et al. 2019): the smallest box containing the
  best points of the k most similar objects, with a slack variant (inner quantiles, margin).

- **run consensus** (:func:`consensus_bounds`, :func:`reduce_bounds_per_run_for_object`): reduce
  each source run alone and keep the per-parameter hull of the per-run boxes, so a parameter is
  cut only as far as *every* run of the source supports it; when the runs converged to different
  places the box widens (docs/reproduce.md measured that two runs of a source usually disagree
  and that the pooled box then excludes the target's good points).

Pure numpy/scipy; the ``*_for_object`` helpers read the inputs from a ``memory.MemoryStore``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Collection, Sequence
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import stats

from coordinator.meta.dvdm import dudewicz_van_der_meulen, dvdm_pvalue, dvdm_subset_pvalue
from shared import __version__
from shared.errors import InsufficientDataError, MetaLearningError
from shared.space import DEFAULT_SPACE, SearchSpace

if TYPE_CHECKING:
    from memory import MemoryStore, ReducedBoundsRecord

__all__ = [
    "CODE_VERSION",
    "BoundExtension",
    "BoundingBox",
    "BoundsReduction",
    "ParamReduction",
    "RunConsensus",
    "consensus_bounds",
    "reduce_bounds_per_run_for_object",
    "bounding_box",
    "bounding_box_for_objects",
    "dudewicz_van_der_meulen",
    "dvdm_pvalue",
    "dvdm_subset_pvalue",
    "min_iterations",
    "reduce_bounds",
    "reduce_bounds_for_object",
]

#: stored with every reduction: the package version and the version of this algorithm's code
CODE_VERSION = f"bofarm-{__version__}/bounds-1"

Decision = Literal["uniform-kept", "raise-lower", "lower-upper", "both", "degenerate-kept"]

#: what the DvdM statistic of the best points is compared with (``reduce_bounds(uniformity_reference=)``)
UniformityReference = Literal["uniform", "sample"]


class BoundExtension(BaseModel):
    """Widen a bound the best points pile against (the paper's future work).

    For each side the reduction left at the source bound: if at least ``pile_fraction`` of the
    best points lie within ``edge`` (unit-cube distance) of it, move it outwards by
    ``step`` x the source width, never past ``hard_limits`` (which must contain the source space).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    hard_limits: SearchSpace
    pile_fraction: float = Field(0.25, gt=0, le=1)
    edge: float = Field(0.05, gt=0, lt=0.5)
    step: float = Field(0.5, gt=0)


class ParamReduction(BaseModel):
    """What the reducer computed and decided for one parameter (bounds in raw units).

    ``dvdm_statistic`` is +inf when best points tie (a zero spacing) and ``wilcoxon_statistic``
    NaN when every best point sits at 0.5; in the JSON provenance they are the strings
    ``"Infinity"`` / ``"NaN"`` (JSON has no such numbers)."""

    model_config = ConfigDict(frozen=True, ser_json_inf_nan="strings")

    name: str
    old: tuple[float, float]
    new: tuple[float, float]
    dvdm_statistic: float
    p_dvdm: float
    uniform: bool
    p_wilcoxon: float | None = None
    wilcoxon_statistic: float | None = None
    wilcoxon_method: str | None = None
    median: float  # of the best points, unit scale
    q_low: float  # the q_low-th percentile of the best points, unit scale
    q_high: float
    decision: Decision
    extended: tuple[bool, bool] = (False, False)  # (lower widened, upper widened)

    @property
    def changed(self) -> bool:
        return self.new != self.old


class BoundsReduction(BaseModel):
    """Result of :func:`reduce_bounds`: the new space and the full provenance."""

    model_config = ConfigDict(frozen=True)

    space: SearchSpace
    source_space: SearchSpace
    params: tuple[ParamReduction, ...]
    n_total: int  # N: scored search iterations given
    n_best: int  # n: best iterations kept
    method: Literal["paper", "extension"]
    thresholds: dict[str, Any]
    source_object: str | None = None
    source_runs: tuple[str, ...] = ()
    code_version: str = CODE_VERSION

    @property
    def changed(self) -> list[str]:
        """Names of the parameters whose bounds changed."""
        return [p.name for p in self.params if p.changed]

    def provenance(self) -> dict[str, Any]:
        """JSON-able provenance: N, n, every p-value and decision, thresholds, code version."""
        return {
            "source_object": self.source_object,
            "source_runs": list(self.source_runs),
            "N": self.n_total,
            "n": self.n_best,
            "method": self.method,
            "thresholds": self.thresholds,
            "code_version": self.code_version,
            "params": [json.loads(p.model_dump_json()) for p in self.params],
        }

    def to_record(self, object_name: str | None = None) -> ReducedBoundsRecord:
        """The procedural-memory record (``MemoryStore.put_reduced_bounds``)."""
        from memory import ReducedBoundsRecord

        name = object_name or self.source_object
        if not name:
            raise MetaLearningError("give the object name the reduced bounds belong to")
        return ReducedBoundsRecord(
            object_name=name, method=self.method, bounds=self.space.bounds(),
            source_bounds=self.source_space.bounds(), source_runs=list(self.source_runs),
            n_total=self.n_total, n_best=self.n_best, provenance=self.provenance(),
            code_version=self.code_version)


def _n_best(n_total: int, keep_fraction: float) -> int:
    # floor with a small guard so that e.g. 0.35 * 20 = 7 exactly despite binary rounding
    return int(math.floor(n_total * keep_fraction + 1e-9))


def min_iterations(keep_fraction: float = 0.35, min_best: int = 4) -> int:
    """The smallest N for which ``floor(keep_fraction N) >= min_best``."""
    n = max(1, math.ceil(min_best / keep_fraction) - 1)
    while _n_best(n, keep_fraction) < min_best:
        n += 1
    return n


def _wilcoxon(x: np.ndarray) -> tuple[float, float, str]:
    """Two-sided one-sample Wilcoxon of ``x`` against 0.5, as R's ``wilcox.test(x, mu=0.5)``."""
    d = x - 0.5
    nz = d[d != 0]
    if nz.size == 0:
        return math.nan, 1.0, "none (all values equal 0.5)"
    ties = np.unique(np.abs(nz)).size < nz.size
    exact = nz.size == d.size and not ties and d.size < 50
    method = "exact" if exact else "approx"
    res = stats.wilcoxon(d, zero_method="wilcox", correction=True, alternative="two-sided", method=method)
    return float(res.statistic), float(res.pvalue), method if exact else "approx+cc"


def reduce_bounds(
    u: ArrayLike,
    scores: ArrayLike,
    space: SearchSpace = DEFAULT_SPACE,
    *,
    rng: np.random.Generator | int,
    keep_fraction: float = 0.35,
    alpha_dvdm: float = 0.15,
    alpha_wilcoxon: float = 0.15,
    q_low: float = 5.0,
    q_high: float = 95.0,
    nrepl: int = 2000,
    min_best: int = 4,
    extension: BoundExtension | None = None,
    uniformity_reference: UniformityReference = "uniform",
    source_object: str | None = None,
    source_runs: Sequence[str] = (),
) -> BoundsReduction:
    """Reduce ``space`` from the source object's search iterations (Algorithm 1).

    ``u: (N, d)``: the search iterations (initial + infill, not the final repeats), each scaled
    to [0, 1] in the bounds its run used, columns in ``space.names`` order; ``scores: (N,)``
    their observed scores (higher is better); ``space``: the bounds to map the percentiles back
    into (the bounds the source runs used). ``rng`` seeds the DvdM Monte Carlo (one generator for
    all parameters, used in ``space.names`` order). Raises :class:`InsufficientDataError` when
    ``floor(keep_fraction N) < min_best`` (the message says how many iterations are needed).

    ``uniformity_reference``: ``"uniform"`` (the paper, default): a parameter is non-uniform when
    its best points' DvdM statistic is unusual for n iid U(0, 1) values; ``"sample"`` (beyond
    the paper): when it is unusual for n points drawn at random from *all N iterations*
    (:func:`~coordinator.meta.dvdm.dvdm_subset_pvalue`), so that where the optimiser happened to
    sample (BO infill clusters round each run's incumbent) is not mistaken for where the good
    points are: only the selection by score counts. docs/reproduce.md measured that with the
    paper's reference and N = 60 from 2 runs the reducer still cuts 3-7 of 9 parameters when the
    scores are shuffled at random.
    """
    x = np.asarray(u, dtype=float)
    y = np.asarray(scores, dtype=float)
    if x.ndim != 2 or x.shape[1] != space.dim:
        raise MetaLearningError(
            f"u must be (N, {space.dim}) in the order {list(space.names)}, got shape {x.shape}")
    if y.shape != (x.shape[0],):
        raise MetaLearningError(f"scores must have shape ({x.shape[0]},), got {y.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise MetaLearningError("u and scores must be finite (drop failed evaluations first)")
    if np.any(x < -1e-12) or np.any(x > 1 + 1e-12):
        raise MetaLearningError("u must lie in the unit cube: scale each iteration in its run's bounds")
    if not 0 < keep_fraction <= 1:
        raise MetaLearningError(f"keep_fraction must be in (0, 1], got {keep_fraction}")
    if not 0 <= q_low < q_high <= 100:
        raise MetaLearningError(f"need 0 <= q_low < q_high <= 100, got {q_low}, {q_high}")
    if min_best < 2:
        raise MetaLearningError("min_best must be at least 2 (the DvdM test needs 2 values)")
    if uniformity_reference not in ("uniform", "sample"):
        raise MetaLearningError(
            f"uniformity_reference must be 'uniform' (the paper) or 'sample', got {uniformity_reference!r}")
    if extension is not None and not extension.hard_limits.contains_space(space):
        raise MetaLearningError("the extension's hard limits must contain the source space (same names)")
    n_total = x.shape[0]
    n_best = _n_best(n_total, keep_fraction)
    if n_best < min_best:
        need = min_iterations(keep_fraction, min_best)
        who = f"object {source_object!r}" if source_object else "the source"
        raise InsufficientDataError(
            f"{who} has {n_total} scored search iterations; the bounds reducer needs at least "
            f"{need} (n = floor({keep_fraction} N) must be >= {min_best}). Run more BO runs on it first.")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    order = np.argsort(-y, kind="stable")  # best first; ties keep input order
    best = x[order[:n_best]]

    out: list[ParamReduction] = []
    new_bounds: dict[str, tuple[float, float]] = {}
    for j, p in enumerate(space.parameters):
        xj = best[:, j]
        if uniformity_reference == "uniform":
            h, p_dm = dvdm_pvalue(xj, nrepl, rng=gen)
        else:
            h, p_dm = dvdm_subset_pvalue(xj, x[:, j], nrepl, rng=gen)
        uniform = not p_dm < alpha_dvdm
        ql, qh = (float(v) for v in np.percentile(xj, [q_low, q_high]))
        med = float(np.median(xj))
        lo, hi = p.lo, p.hi
        w_stat = w_p = None
        w_method = None
        if uniform:
            decision: Decision = "uniform-kept"
        else:
            w_stat, w_p, w_method = _wilcoxon(xj)
            if w_p < alpha_wilcoxon and med > 0.5:
                decision = "raise-lower"
                lo = p.lo + ql * p.width
            elif w_p < alpha_wilcoxon and med < 0.5:
                decision = "lower-upper"
                hi = p.lo + qh * p.width
            else:
                decision = "both"
                lo, hi = p.lo + ql * p.width, p.lo + qh * p.width
            if not hi - lo > 1e-9 * p.width:  # all best points equal: a box of width 0 is no space
                decision = "degenerate-kept"
                lo, hi = p.lo, p.hi
        ext = (False, False)
        if extension is not None:
            lim = extension.hard_limits[p.name]
            frac_lo = float(np.mean(xj <= extension.edge))
            frac_hi = float(np.mean(xj >= 1 - extension.edge))
            widen_lo = lo == p.lo and frac_lo >= extension.pile_fraction and p.lo > lim.lo
            widen_hi = hi == p.hi and frac_hi >= extension.pile_fraction and p.hi < lim.hi
            if widen_lo:
                lo = max(lim.lo, p.lo - extension.step * p.width)
            if widen_hi:
                hi = min(lim.hi, p.hi + extension.step * p.width)
            ext = (widen_lo, widen_hi)
        new_bounds[p.name] = (lo, hi)
        out.append(ParamReduction(
            name=p.name, old=(p.lo, p.hi), new=(lo, hi), dvdm_statistic=h, p_dvdm=p_dm,
            uniform=uniform, p_wilcoxon=w_p, wilcoxon_statistic=w_stat, wilcoxon_method=w_method,
            median=med, q_low=ql, q_high=qh, decision=decision, extended=ext))
    thresholds = {"keep_fraction": keep_fraction, "alpha_dvdm": alpha_dvdm,
                  "alpha_wilcoxon": alpha_wilcoxon, "q_low": q_low, "q_high": q_high,
                  "nrepl": int(nrepl), "min_best": min_best, "percentile_method": "linear (R type 7)",
                  "uniformity_reference": uniformity_reference,
                  "extension": extension.model_dump(mode="json") if extension else None}
    return BoundsReduction(
        space=SearchSpace.from_bounds(new_bounds), source_space=space, params=tuple(out),
        n_total=n_total, n_best=n_best, method="extension" if extension else "paper",
        thresholds=thresholds, source_object=source_object, source_runs=tuple(source_runs))


def _content_key(it: Any, names: Sequence[str]) -> tuple[Any, ...]:
    """Order of search iterations by what they hold (score, then parameters), not by run id:
    ids carry the campaign id, new at every submission, and the reducer's result depends on its
    input order (ties among the best scores, the DvdM subset draws), so a campaign rerun must not
    reorder it."""
    return (float(it.score), *(float(it.params[n]) for n in names))


def reduce_bounds_for_object(
    store: MemoryStore,
    object_name: str,
    *,
    rng: np.random.Generator | int,
    runs: Sequence[str] | None = None,
    condition: str | None = None,
    **kwargs: Any,
) -> BoundsReduction:
    """:func:`reduce_bounds` on the memory's search iterations of ``object_name``.

    ``runs`` restricts to those run ids, ``condition`` to the object's runs of one condition
    (e.g. ``"default"``: the runs that searched the default bounds).

    Reads ``store.search_iterations`` (scored initial + infill rows; failures and final repeats
    excluded), scales each in its run's bounds, and maps back into those bounds; all runs used
    must share one set of bounds (else :class:`MetaLearningError`; pick runs with ``runs=``).
    Does not store the result: ``store.put_reduced_bounds(result.to_record())`` does.
    """
    if condition is not None:
        of_condition = [r.run_id for r in store.list_runs(object_name=object_name) if r.condition == condition]
        runs = [r for r in of_condition if runs is None or r in runs]
    its = store.search_iterations(object_name, runs=runs)
    if not its:
        raise InsufficientDataError(
            f"object {object_name!r} has no scored search iterations in the memory; the bounds "
            f"reducer needs at least {min_iterations(kwargs.get('keep_fraction', 0.35), kwargs.get('min_best', 4))}")
    distinct = {tuple(sorted(it.bounds.items())) for it in its}
    if len(distinct) > 1:
        by_run: dict[str, Any] = {}
        for it in its:
            by_run.setdefault(it.run_id, it.bounds)
        raise MetaLearningError(
            f"the runs of {object_name!r} used {len(distinct)} different bounds; choose runs that "
            f"share one set with runs=[...] or condition=... ({ {k: v for k, v in list(by_run.items())[:4]} })")
    space = SearchSpace.from_bounds(its[0].bounds)
    if set(space.names) != set(its[0].params):
        raise MetaLearningError(f"run bounds {list(space.names)} do not name the stored parameters")
    its = sorted(its, key=lambda it: _content_key(it, space.names))
    raw = np.array([[it.params[n] for n in space.names] for it in its])
    u = space.to_unit(raw)
    bad = np.any((u < 0) | (u > 1), axis=1)
    if np.any(bad):
        first = its[int(np.argmax(bad))]
        raise MetaLearningError(
            f"{int(bad.sum())} search iterations of {object_name!r} lie outside the bounds its run "
            f"used (first: run {first.run_id!r} iteration {first.iteration}); the runs table is wrong")
    scores = np.array([it.score for it in its])
    source_runs = sorted({it.run_id for it in its})
    return reduce_bounds(u, scores, space, rng=rng, source_object=object_name,
                         source_runs=source_runs, **kwargs)


class RunConsensus(BaseModel):
    """Result of :func:`consensus_bounds`: the hull of per-run reductions of one source."""

    model_config = ConfigDict(frozen=True)

    space: SearchSpace
    source_space: SearchSpace
    per_run: tuple[BoundsReduction, ...]
    source_object: str | None = None
    code_version: str = CODE_VERSION

    @property
    def source_runs(self) -> tuple[str, ...]:
        """Every run used, sorted by id (``per_run`` is in the reducer's order: by data)."""
        return tuple(sorted(r for red in self.per_run for r in red.source_runs))

    @property
    def changed(self) -> list[str]:
        return [n for n in self.space.names if self.space[n] != self.source_space[n]]

    def provenance(self) -> dict[str, Any]:
        return {"source_object": self.source_object, "method": "consensus", "combine": "hull of per-run boxes",
                "code_version": self.code_version,
                "per_run": [{"runs": list(r.source_runs), "bounds": {k: list(v) for k, v in r.space.bounds().items()},
                             "provenance": r.provenance()} for r in self.per_run]}

    def to_record(self, object_name: str | None = None) -> ReducedBoundsRecord:
        """The procedural-memory record (method ``"consensus"``)."""
        from memory import ReducedBoundsRecord

        name = object_name or self.source_object
        if not name:
            raise MetaLearningError("give the object name the reduced bounds belong to")
        return ReducedBoundsRecord(
            object_name=name, method="consensus", bounds=self.space.bounds(),
            source_bounds=self.source_space.bounds(), source_runs=list(self.source_runs),
            n_total=sum(r.n_total for r in self.per_run), n_best=sum(r.n_best for r in self.per_run),
            provenance=self.provenance(), code_version=self.code_version)


def consensus_bounds(per_run: Sequence[BoundsReduction]) -> RunConsensus:
    """The per-parameter hull (smallest interval containing each run's interval) of the reduced
    boxes of several runs of one source, all reduced in the same source space. One run gives its
    own box back. Raises :class:`MetaLearningError` when given none or different source spaces."""
    if not per_run:
        raise MetaLearningError("consensus_bounds needs at least one per-run reduction")
    src = per_run[0].source_space
    if any(r.source_space != src for r in per_run):
        raise MetaLearningError("the per-run reductions must share one source space (the bounds the runs used)")
    hull = {n: (min(r.space[n].lo for r in per_run), max(r.space[n].hi for r in per_run)) for n in src.names}
    return RunConsensus(space=SearchSpace.from_bounds(hull), source_space=src, per_run=tuple(per_run),
                        source_object=per_run[0].source_object)


def reduce_bounds_per_run_for_object(
    store: MemoryStore,
    object_name: str,
    *,
    rng: np.random.Generator | int,
    runs: Sequence[str] | None = None,
    condition: str | None = None,
    **kwargs: Any,
) -> RunConsensus:
    """:func:`reduce_bounds_for_object` on each of the object's runs alone (ordered by their data,
    not their ids, one generator seeded by ``rng`` used in that order), combined by
    :func:`consensus_bounds`.

    Each run needs ``floor(keep_fraction N_run) >= min_best`` (e.g. 12 search iterations), else
    :class:`InsufficientDataError` names the run."""
    if condition is not None:
        of_condition = [r.run_id for r in store.list_runs(object_name=object_name) if r.condition == condition]
        runs = [r for r in of_condition if runs is None or r in runs]
    by_run: dict[str, list[Any]] = {}
    for it in store.search_iterations(object_name, runs=runs):
        by_run.setdefault(it.run_id, []).append(it)
    if not by_run:
        raise InsufficientDataError(f"object {object_name!r} has no scored search iterations in the memory")
    names = sorted(next(iter(by_run.values()))[0].params)

    def data_of(run_id: str) -> list[tuple[Any, ...]]:  # runs in the order of their data (see _content_key)
        return sorted(_content_key(it, names) for it in by_run[run_id])

    ids = sorted(by_run, key=data_of)
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    per_run = []
    for r in ids:
        try:
            per_run.append(reduce_bounds_for_object(store, object_name, rng=gen, runs=[r], **kwargs))
        except InsufficientDataError as e:
            raise InsufficientDataError(
                f"run consensus reduces each run of {object_name!r} alone, and run {r} is too short: {e} "
                "Give the source's runs a larger budget, or use the pooled reduction (condition `bounds`)."
            ) from e
    return consensus_bounds(per_run)


class BoundingBox(BaseModel):
    """Result of :func:`bounding_box` (Perrone et al. 2019)."""

    model_config = ConfigDict(frozen=True)

    space: SearchSpace
    source_space: SearchSpace
    n_points: int
    slack_quantile: float
    margin: float
    min_width: float
    source_objects: tuple[str, ...] = ()
    code_version: str = CODE_VERSION

    @model_validator(mode="after")
    def _inside(self) -> BoundingBox:
        if not self.source_space.contains_space(self.space):
            raise ValueError("bounding box must lie inside the source space")
        return self

    def to_record(self, object_name: str, source_runs: Sequence[str] = ()) -> ReducedBoundsRecord:
        """A procedural-memory record for the target ``object_name`` (method ``"bbox"``)."""
        from memory import ReducedBoundsRecord

        return ReducedBoundsRecord(
            object_name=object_name, method="bbox", bounds=self.space.bounds(),
            source_bounds=self.source_space.bounds(), source_runs=list(source_runs),
            n_total=self.n_points, n_best=self.n_points,
            provenance={"source_objects": list(self.source_objects), "slack_quantile": self.slack_quantile,
                        "margin": self.margin, "min_width": self.min_width, "n_points": self.n_points},
            code_version=self.code_version)


def bounding_box(
    points: ArrayLike,
    space: SearchSpace = DEFAULT_SPACE,
    *,
    slack_quantile: float = 0.0,
    margin: float = 0.0,
    min_width: float = 0.05,
    source_objects: Sequence[str] = (),
) -> BoundingBox:
    """The smallest box (inside ``space``) containing the best points of similar tasks.

    ``points: (M, d)`` raw parameter values in ``space.names`` order (e.g. the best point of each
    run of the k most similar objects). Per coordinate: ``[q, 1-q]`` quantiles with
    ``q = slack_quantile`` (0 = min/max, the paper's box; > 0 tolerates outliers), widened by
    ``margin`` x the space width on each side and kept inside ``space``; a side narrower than
    ``min_width`` x the space width is grown symmetrically (a single point gives a small box).
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != space.dim or pts.shape[0] < 1:
        raise MetaLearningError(f"points must be (M >= 1, {space.dim}), got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise MetaLearningError("points must be finite")
    outside = np.any((pts < space.lower) | (pts > space.upper), axis=1)
    if np.any(outside):
        raise MetaLearningError(f"{int(outside.sum())} of the points lie outside the space's bounds")
    if not 0 <= slack_quantile < 0.5:
        raise MetaLearningError(f"slack_quantile must be in [0, 0.5), got {slack_quantile}")
    if margin < 0 or not 0 < min_width <= 1:
        raise MetaLearningError("need margin >= 0 and 0 < min_width <= 1")
    width = space.upper - space.lower
    lo = np.quantile(pts, slack_quantile, axis=0) - margin * width
    hi = np.quantile(pts, 1 - slack_quantile, axis=0) + margin * width
    lo, hi = np.maximum(lo, space.lower), np.minimum(hi, space.upper)
    need = min_width * width
    short = (hi - lo) < need
    centre = (lo + hi) / 2
    lo = np.where(short, np.clip(centre - need / 2, space.lower, space.upper - need), lo)
    hi = np.where(short, lo + need, hi)
    box = SearchSpace.from_bounds({n: (float(a), float(b)) for n, a, b in zip(space.names, lo, hi)})
    return BoundingBox(space=box, source_space=space, n_points=pts.shape[0], slack_quantile=slack_quantile,
                       margin=margin, min_width=min_width, source_objects=tuple(source_objects))


def bounding_box_for_objects(
    store: MemoryStore,
    objects: Sequence[str],
    space: SearchSpace = DEFAULT_SPACE,
    *,
    per_run: int = 1,
    exclude_runs: Collection[str] = (),
    **kwargs: Any,
) -> BoundingBox:
    """:func:`bounding_box` over the ``per_run`` best search iterations of every run of ``objects``
    (e.g. the k most similar objects) but ``exclude_runs``, read from the memory."""
    pts: list[list[float]] = []
    for name in objects:
        by_run: dict[str, list[Any]] = {}
        for it in store.search_iterations(name):
            if it.run_id not in exclude_runs:
                by_run.setdefault(it.run_id, []).append(it)
        for its in by_run.values():
            its.sort(key=lambda it: -it.score)  # stable: ties keep iteration order
            pts.extend([it.params[n] for n in space.names] for it in its[:per_run])
    if not pts:
        raise InsufficientDataError(f"none of the objects {list(objects)} has scored search iterations")
    return bounding_box(np.array(pts), space, source_objects=objects, **kwargs)
