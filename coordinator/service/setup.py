"""Setting a run up: its meta-learning (similar object(s), bounds, seed points) and its BO engine.

Everything here runs on the coordinator's set-up thread, never on the loop (a set-up may load
PointNet and compute shape features: seconds). The loop's side is two calls:

- :func:`set_up_run` ``(spec, store, meta, bo_factory) -> SetupResult`` — plans the set-up with
  :func:`coordinator.meta.conditions.plan_setup` over the objects that have completed runs and
  builds the engine; a failure becomes ``SetupResult(bo=None, error=...)`` (that run alone aborts).
- :func:`update_object_memory` ``(meta, name) -> error | None`` — the developmental memory update
  of an object whose runs completed (``MetaLearner.update_object`` when the learner has it).

:class:`MemoryMetaLearner` is the default :class:`MetaLearner` over the memory.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from coordinator.campaign import RunSpec
from coordinator.runmachine import BOEngine
from coordinator.service.objects import ObjectResolver, remember_objects
from shared.errors import BofarmError, MetaLearningError
from shared.evaluation import SimSettings
from shared.space import DEFAULT_SPACE, SearchSpace

if TYPE_CHECKING:  # pragma: no cover
    from memory import MemoryStore

log = logging.getLogger(__name__)

Bounds = dict[str, tuple[float, float]]


class MetaLearner(Protocol):
    """Meta-learning the set-up of a run needs (runs on the set-up executor). Optional methods,
    used when present (:class:`MemoryMetaLearner` has them): ``nearest(target, candidates, k)``,
    ``source_bounds(source, method) -> BoundsChoice``, ``bounding_box(sources, margin)``,
    ``update_object(name)``, ``scoped(settings)`` (the learner for a run under those simulator
    settings, with ``exclude_runs``: the source runs it leaves out); see
    :mod:`coordinator.meta.conditions`."""

    def most_similar(self, target: str, candidates: list[str]) -> tuple[str, float | None]: ...
    def reduced_bounds(self, source: str, seed: int) -> Bounds: ...
    def seed_points(self, source: str, k: int) -> list[dict[str, float]]: ...


BOFactory = Callable[[RunSpec, SearchSpace, "list[dict[str, float]] | None"], BOEngine]
BORestore = Callable[[dict[str, Any]], BOEngine]


def default_bo_factory(spec: RunSpec, space: SearchSpace, seed_points: list[dict[str, float]] | None) -> BOEngine:
    """A real :class:`coordinator.bo.BORun` with the campaign's budget and BO settings."""
    from coordinator.bo import BOConfig, BORun

    cfg = BOConfig(**{**spec.bo, **spec.budget.model_dump()})
    return BORun(space, cfg, seed=spec.bo_seed, seed_points=seed_points)


def default_bo_restore(state: dict[str, Any]) -> BOEngine:
    """A :class:`coordinator.bo.BORun` from its snapshot (``BORun.to_state()``, the runs table);
    a :class:`coordinator.meta.transfer.TransferRun` when the snapshot has its ``"transfer"`` part."""
    from coordinator.bo import BORun

    if isinstance(state, dict) and "transfer" in state:
        from coordinator.meta.transfer import TransferRun

        return TransferRun.from_state(state)
    return BORun.from_state(state)


def transfer_run(spec: RunSpec, space: SearchSpace, sources: list[Any]) -> Any:
    """The ``transfer`` condition's engine: a :class:`coordinator.meta.transfer.TransferRun` over
    ``sources`` (``SourceRun`` list) with the campaign's budget and BO settings, and
    ``TransferConfig.eager()`` when the campaign says ``meta: {transfer: eager}``."""
    from coordinator.bo import BOConfig
    from coordinator.meta.transfer import TransferRun

    from coordinator.meta.transfer import TransferConfig

    cfg = BOConfig(**{**spec.bo, **spec.budget.model_dump()})
    tc = TransferConfig.eager() if spec.meta.transfer == "eager" else TransferConfig()
    return TransferRun(space, sources, cfg, tc, seed=spec.bo_seed)


@dataclass(frozen=True)
class SetupResult:
    """What :func:`set_up_run` hands the loop: the engine (None when the set-up failed, with
    ``error``) and what was chosen (``setup``: a :class:`coordinator.meta.conditions.MetaSetup`)."""

    run_id: str
    bo: BOEngine | None
    source: str | None = None
    distance: float | None = None
    bounds: Bounds | None = None
    error: str | None = None
    setup: Any = None  # coordinator.meta.conditions.MetaSetup

    def message(self) -> str | None:
        """The run's status line once set up (``RunInfo.message``)."""
        if self.setup is not None:
            return self.setup.message()
        return f"similar object: {self.source}" if self.source else None

    def setup_json(self) -> Any:
        """The ``runs.setup`` column: ``MetaSetup.to_json()`` when a source was used, else None."""
        if self.setup is None or not self.setup.source:
            return None
        return self.setup.to_json()


def set_up_run(spec: RunSpec, store: MemoryStore, meta: MetaLearner, bo_factory: BOFactory) -> SetupResult:
    """Similar object(s), bounds, seed points (:func:`coordinator.meta.conditions.plan_setup`;
    candidates: the objects with rows in ``run_results``), then the BO engine. Never raises: a
    failure is ``SetupResult(bo=None, error="set-up failed: ...")`` (unexpected ones logged)."""
    from coordinator.meta.conditions import plan_setup

    try:
        candidates: list[str] = []
        if spec.condition.needs_source:
            if hasattr(meta, "scoped"):  # learn only from runs measured under this run's settings
                meta = meta.scoped(spec.settings)
            other = getattr(meta, "exclude_runs", frozenset())
            candidates = sorted({r.object_name for r in store.run_results() if r.run_id not in other})
        setup = plan_setup(spec, candidates, meta)
        if spec.condition.transfers:
            if not hasattr(meta, "source_runs"):
                raise MetaLearningError(f"this meta-learner ({type(meta).__name__}) cannot give source runs (no source_runs)")
            bo = transfer_run(spec, setup.space(DEFAULT_SPACE), meta.source_runs([n for n, _ in setup.similar]))
            summaries = tuple(s.to_json() for s in bo.sources)
            for t in summaries:
                if not t["used"]:
                    log.warning("run %s: transfer source %s skipped: %s", spec.run_id, t["name"], t["reason"])
            setup = dataclasses.replace(setup, transfer_sources=summaries)
        else:
            bo = bo_factory(spec, setup.space(DEFAULT_SPACE), list(setup.seed_points) or None)
        return SetupResult(spec.run_id, bo, setup.source, setup.distance, setup.bounds, setup=setup)
    except Exception as e:  # noqa: BLE001 - a failed set-up aborts that run only
        if not isinstance(e, BofarmError):
            log.exception("set-up of run %s failed", spec.run_id)
        return SetupResult(spec.run_id, None, error=f"set-up failed: {e}")


def update_object_memory(meta: MetaLearner, object_name: str, settings: SimSettings | None = None) -> str | None:
    """The developmental memory update of an object whose runs completed
    (``meta.update_object(name)`` when present), from its runs under ``settings`` (the completed
    runs' simulator settings; ``meta.scoped`` when present). Returns an error message when it
    failed (logged), else None."""
    if settings is not None and hasattr(meta, "scoped"):
        meta = meta.scoped(settings)
    update = getattr(meta, "update_object", None)
    if update is None:
        return None
    try:
        update(object_name)
    except Exception as e:  # noqa: BLE001 - a failed update must not stop the loop
        log.exception("procedural memory update of %s failed", object_name)
        return f"procedural memory update of {object_name} failed: {e}"
    return None


class MemoryMetaLearner:
    """The default meta-learner over the memory: the similarity module
    (``coordinator.meta.similarity.SimilarityModel``, PointNet when its checkpoint is found)
    and the paper's bounds reducer (``coordinator.meta.bounds``). Features are cached in the
    memory (``object_features``), reduced bounds stored with their provenance."""

    def __init__(self, store: MemoryStore, resolver: ObjectResolver, model: Any = None) -> None:
        self.store = store
        self.resolver = resolver
        self._model = model
        self._lock = threading.Lock()
        #: runs this learner leaves out (measured under other simulator settings; see scoped)
        self.exclude_runs: frozenset[str] = frozenset()

    def scoped(self, settings: SimSettings) -> MemoryMetaLearner:
        """This learner for a target measured under simulator ``settings``: every source run with
        evaluations under settings of another score level is left out
        (``MemoryStore.runs_with_other_settings``)."""
        view = copy.copy(self)
        view.exclude_runs = frozenset(self.store.runs_with_other_settings(settings))
        return view

    def _runs(self, name: str) -> list[Any]:
        return [r for r in self.store.list_runs(object_name=name) if r.run_id not in self.exclude_runs]

    def _feature(self, model: Any, name: str) -> Any:
        import numpy as np

        from memory.records import FeatureRecord

        def stored() -> Any:
            for rec in self.store.get_features(model.descriptor, model.model_version):
                if rec.object_name == name:
                    return np.asarray(rec.feature, dtype=float)
            return None

        f = stored()
        if f is not None:
            return f
        spec = self.resolver.spec(name)
        data = self.resolver.asset(spec.mesh_sha256) if spec is not None else None
        if data is None:
            raise MetaLearningError(f"no mesh for object {name!r}: cannot compute its shape feature")
        f = model.feature(data)
        remember_objects(self.store, self.resolver, [name])
        self.store.put_feature(
            FeatureRecord(object_name=name, descriptor=model.descriptor, model_version=model.model_version, feature=[float(x) for x in f])
        )
        return stored()  # as stored, so a later (resumed) choice computes the very same distances

    def most_similar(self, target: str, candidates: list[str]) -> tuple[str, float | None]:
        return self.nearest(target, candidates, 1)[0]

    def nearest(self, target: str, candidates: list[str], k: int) -> list[tuple[str, float | None]]:
        """The ``k`` candidates nearest to ``target`` by shape feature, nearest first."""
        from coordinator.meta.similarity import SimilarityModel

        with self._lock:
            if self._model is None:
                self._model = SimilarityModel()
            model = self._model
            q = self._feature(model, target)
            known = {c: self._feature(model, c) for c in candidates}
        return [(str(name), float(dist)) for name, dist in model.nearest(q, known, k=k)]

    def reduced_bounds(self, source: str, seed: int) -> Bounds:
        """The paper's reduced bounds of ``source`` (``seed`` is ignored: the reducer's seed
        derives from the source runs' seeds, see :func:`coordinator.meta.conditions.reduction_seed`)."""
        return dict(self.source_bounds(source, "paper").bounds)

    def source_bounds(self, source: str, method: str = "paper") -> Any:
        """Reduced bounds of ``source`` (``method`` ``paper``, ``extension`` or ``consensus``) as a
        :class:`~coordinator.meta.conditions.BoundsChoice`: the stored ``reduced_bounds`` row
        when it was computed from the very runs that would be used now (procedural memory,
        written when the object's runs completed), else computed, stored with provenance and
        returned."""
        from coordinator.meta.bounds import BoundExtension, reduce_bounds_for_object, reduce_bounds_per_run_for_object
        from coordinator.meta.conditions import BoundsChoice, choose_source_runs, reduction_seed

        candidates = self._runs(source)
        runs = choose_source_runs(candidates, prefer_default=method != "extension")
        seed = reduction_seed([r for r in candidates if r.run_id in runs])
        if not runs:
            raise MetaLearningError(f"known object {source!r} has no finished run to reduce bounds from"
                                    + self._excluded_note(source))
        stored = self.store.latest_reduced_bounds(source, method)
        if stored is not None and sorted(stored.source_runs) == runs:
            return BoundsChoice(
                bounds=dict(stored.bounds), method=stored.method, bounds_id=stored.bounds_id,
                source_runs=tuple(stored.source_runs), n_total=stored.n_total, n_best=stored.n_best, reused=True,
            )
        if method == "consensus":
            hull = reduce_bounds_per_run_for_object(self.store, source, rng=seed, runs=runs)
            rec = hull.to_record(source)
            bid = self.store.put_reduced_bounds(rec)
            return BoundsChoice(
                bounds=dict(hull.space.bounds()), method="consensus", bounds_id=bid,
                source_runs=tuple(hull.source_runs), n_total=rec.n_total, n_best=rec.n_best, reused=False,
                provenance={"per_run_changed": [r.changed for r in hull.per_run]},
            )
        ext = BoundExtension(hard_limits=DEFAULT_SPACE) if method == "extension" else None
        red = reduce_bounds_for_object(self.store, source, rng=seed, runs=runs, extension=ext)
        bid = self.store.put_reduced_bounds(red.to_record(source))
        return BoundsChoice(
            bounds=dict(red.space.bounds()), method=red.method, bounds_id=bid, source_runs=tuple(red.source_runs),
            n_total=red.n_total, n_best=red.n_best, reused=False,
            provenance={"extended": [p.name for p in red.params if any(p.extended)]} if ext else {},
        )

    def bounding_box(self, sources: list[str], margin: float = 0.0) -> Any:
        """The bounding box (inside the default bounds) of the best search point of every
        finished run of ``sources`` (Perrone et al. 2019)."""
        from coordinator.meta.bounds import bounding_box_for_objects
        from coordinator.meta.conditions import BoundsChoice

        if self.exclude_runs and not any(r.run_id not in self.exclude_runs for n in sources for r in self.store.list_runs(object_name=n)):
            raise MetaLearningError(f"the objects {list(sources)} have no run" + self._excluded_note(sources[0]))
        box = bounding_box_for_objects(self.store, sources, DEFAULT_SPACE, margin=margin, exclude_runs=self.exclude_runs)
        runs = sorted({it.run_id for name in sources for it in self.store.search_iterations(name)} - self.exclude_runs)
        return BoundsChoice(
            bounds=dict(box.space.bounds()), method="bbox", source_runs=tuple(runs), n_total=box.n_points,
            n_best=box.n_points, provenance={"source_objects": list(box.source_objects), "margin": box.margin,
                                             "slack_quantile": box.slack_quantile, "min_width": box.min_width},
        )

    def update_object(self, name: str) -> Any:
        """Developmental memory: after ``name``'s runs completed, recompute its reduced bounds
        (paper) from its finished runs and store them with provenance, unless the stored ones
        already come from those runs. Returns the :class:`BoundsChoice`, or None when the object
        has too little data (logged)."""
        from shared.errors import InsufficientDataError

        try:
            choice = self.source_bounds(name, "paper")
        except (InsufficientDataError, MetaLearningError) as e:
            log.info("procedural memory of %s not updated: %s", name, e)
            return None
        log.info("procedural memory of %s: reduced bounds #%s (%s)", name, choice.bounds_id,
                 "unchanged" if choice.reused else "recomputed")
        return choice

    def _excluded_note(self, name: str) -> str:
        n = sum(1 for r in self.store.list_runs(object_name=name) if r.run_id in self.exclude_runs)
        if not n:
            return ""
        return (f" under this campaign's simulator settings ({n} of its runs used other settings and are "
                "left out: give the campaign those runs' `sim:` settings, or run the known object again)")

    def source_runs(self, sources: list[str]) -> list[Any]:
        """Every finished run of ``sources`` (under this learner's settings scope) as
        :class:`coordinator.meta.transfer.SourceRun`: its scored search iterations (finals and
        failures excluded) and the bounds it searched in. A source with no finished run raises
        :class:`MetaLearningError`."""
        from coordinator.meta.transfer import SourceRun

        out: list[Any] = []
        for name in sources:
            done = sorted(r.run_id for r in self._runs(name) if r.status == "done")
            if not done:
                raise MetaLearningError(f"known object {name!r} has no finished run to transfer from"
                                        + self._excluded_note(name))
            by_run: dict[str, list[Any]] = {}
            for it in self.store.search_iterations(name, runs=done):
                by_run.setdefault(it.run_id, []).append(it)
            for run_id in sorted(by_run):
                its = by_run[run_id]
                out.append(SourceRun(name, [dict(it.params) for it in its], [float(it.score) for it in its],
                                     dict(its[0].bounds)))
        return out

    def seed_points(self, source: str, k: int) -> list[dict[str, float]]:
        """The best parameters of ``source``'s ``k`` best finished runs (by final mean)."""
        results = sorted((r for r in self.store.run_results(source) if r.run_id not in self.exclude_runs),
                         key=lambda r: (-r.final_mean, r.run_id))
        if not results:
            raise MetaLearningError(f"known object {source!r} has no finished run to seed from" + self._excluded_note(source))
        return [dict(r.best_params) for r in results[:k]]
