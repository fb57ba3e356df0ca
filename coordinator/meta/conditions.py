"""The meta-learning set-up of one run, per campaign condition, as pure logic over a meta-learner.

:func:`plan_setup` turns a run's condition (``coordinator.campaign.Condition``) into a
:class:`MetaSetup`: which known object(s) it learns from (pinned by the campaign, or the nearest
ones by the similarity module among ``candidates``, the objects with completed runs), the bounds it
searches in, and the points seeded into its initial design. The coordinator computes it on its
set-up executor (never on the dispatch loop) and stores ``MetaSetup.to_json()`` in ``runs.setup``.

=============== ======================================================= ==========================
condition       search space                                            initial design
=============== ======================================================= ==========================
``none``        default bounds                                          maximin LHS
``bounds``      reduced bounds of the nearest object (paper)            maximin LHS
``seed``        default bounds                                          its best parameters + LHS
``bounds+seed`` reduced bounds of the nearest object                    its best parameters inside
                                                                        them + LHS
``box``         bounding box of the best points of the k nearest        maximin LHS
``extend``      reduced bounds with bound extension (hard limits: the   maximin LHS
                default bounds, which the simulator enforces)
``consensus``   run-consensus bounds: each of the source's runs reduced maximin LHS
                alone, the hull of their boxes (a parameter is cut only
                as far as every run supports; beyond the paper)
``transfer``    default bounds; a ranking-weighted ensemble of the k     sources' best points + LHS
                nearest objects' runs and the target GP, a trust-gated  inside their boxes + LHS
                box (:mod:`coordinator.meta.transfer`; the engine is
                built by ``coordinator.service.setup``)
=============== ======================================================= ==========================

The meta-learner is anything with the methods of :class:`MetaLearner` (``coordinator.service``
gives the memory-backed one); pure helpers here: :func:`choose_source_runs` (which of an object's
finished runs feed its bounds reduction) and :func:`reduction_seed` (the reducer's Monte-Carlo
seed, derived from those runs' seeds only, so a recomputation, or a rerun of the campaign,
gives the stored result again).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from shared.errors import MetaLearningError, SearchSpaceError
from shared.space import DEFAULT_SPACE, SearchSpace

Bounds = dict[str, tuple[float, float]]

__all__ = [
    "BoundsChoice",
    "MetaLearner",
    "MetaSetup",
    "choose_source_runs",
    "plan_setup",
    "reduction_seed",
]


@dataclass(frozen=True)
class BoundsChoice:
    """Bounds a meta-learner gives a run, with where they come from.

    ``method``: ``paper`` / ``extension`` (a ``reduced_bounds`` row of the source, ``bounds_id``)
    or ``bbox``; ``reused``: the stored row was used as is (not recomputed)."""

    bounds: Bounds
    method: str
    bounds_id: int | None = None
    source_runs: tuple[str, ...] = ()
    n_total: int | None = None
    n_best: int | None = None
    reused: bool = False
    provenance: dict[str, Any] = field(default_factory=dict)


class MetaLearner(Protocol):
    """What :func:`plan_setup` asks. Only the first three are required; ``nearest``,
    ``source_bounds`` and ``bounding_box`` are used when present (the memory-backed learner has
    them); without ``source_bounds``/``bounding_box`` the conditions ``extend``/``box`` fail."""

    def most_similar(self, target: str, candidates: list[str]) -> tuple[str, float | None]: ...
    def reduced_bounds(self, source: str, seed: int) -> Bounds: ...
    def seed_points(self, source: str, k: int) -> list[dict[str, float]]: ...


@dataclass(frozen=True)
class MetaSetup:
    """The meta-learning set-up of one run (stored as ``runs.setup``).

    ``source``/``distance``: the nearest similar object (``runs.similar_object`` /
    ``similar_distance``; distance None when pinned); ``similar``: every object used with its
    distance (k of them for ``box``); ``candidates``: the objects the similarity module chose
    among; ``bounds``: the search bounds (None = default); ``seed_points``: the points put into the
    initial design; ``seed_points_outside``: the source's best points that lay outside the
    reduced bounds and were therefore not seeded (``bounds+seed``)."""

    condition: str
    source: str | None = None
    distance: float | None = None
    pinned: bool = False
    similar: tuple[tuple[str, float | None], ...] = ()
    candidates: tuple[str, ...] = ()
    bounds: Bounds | None = None
    bounds_choice: BoundsChoice | None = None
    seed_points: tuple[dict[str, float], ...] = ()
    seed_points_outside: tuple[dict[str, float], ...] = ()
    transfer_sources: tuple[dict[str, Any], ...] = ()

    def space(self, base: SearchSpace = DEFAULT_SPACE) -> SearchSpace:
        return base if self.bounds is None else base.with_bounds(self.bounds)

    def message(self) -> str | None:
        """A one-line summary for ``farm status``."""
        if self.source is None:
            return None
        how = "pinned" if self.pinned else (f"distance {self.distance:.3g}" if self.distance is not None else "")
        msg = f"similar object: {self.source}" + (f" ({how})" if how else "")
        if self.condition == "transfer":
            used = [t["name"] for t in self.transfer_sources if t["used"]]
            skipped = [f"{t['name']} skipped: {t['reason']}" for t in self.transfer_sources if not t["used"]]
            msg += f"; transfer from {', '.join(used) if used else 'no source (plain BO)'}"
            if skipped:
                msg += f" ({'; '.join(skipped)})"
        elif len(self.similar) > 1:
            msg += f"; box over {', '.join(n for n, _ in self.similar)}"
        if self.seed_points:
            msg += f"; {len(self.seed_points)} seed points"
        if self.seed_points_outside:
            msg += f" ({len(self.seed_points_outside)} outside the bounds not seeded)"
        return msg

    def to_json(self) -> dict[str, Any]:
        bc = self.bounds_choice
        return {
            "condition": self.condition,
            "source": self.source,
            "distance": self.distance,
            "pinned": self.pinned,
            "similar": [{"object": n, "distance": d} for n, d in self.similar],
            "candidates": list(self.candidates),
            "bounds": None if self.bounds is None else {k: [float(lo), float(hi)] for k, (lo, hi) in self.bounds.items()},
            "bounds_method": bc.method if bc else None,
            "bounds_id": bc.bounds_id if bc else None,
            "bounds_reused": bc.reused if bc else None,
            "bounds_source_runs": list(bc.source_runs) if bc else [],
            "bounds_n_total": bc.n_total if bc else None,
            "bounds_n_best": bc.n_best if bc else None,
            "bounds_provenance": bc.provenance if bc else None,
            "seed_points": [dict(p) for p in self.seed_points],
            "seed_points_outside": [dict(p) for p in self.seed_points_outside],
            "transfer_sources": [dict(t) for t in self.transfer_sources],
        }


def reduction_seed(source_runs: Sequence[Any]) -> int:
    """The bounds reducer's Monte-Carlo seed for a set of source runs (records with
    ``object_name`` and ``seed``, e.g. ``memory.RunRecord``): from each run's object and BO seed
    only, order-free. So the same runs always give the same reduced bounds, whoever computes them
    and when, and **a rerun of a campaign with the same seed gives the same ones again**: a run's
    seed derives from (campaign seed, run index), while its id carries the campaign id, which is
    new at every submission (seeding from the ids made reruns differ wherever a DvdM p-value sat
    near α)."""
    keys = sorted(f"{r.object_name}:{int(r.seed)}" for r in source_runs)
    digest = hashlib.sha256("\n".join(keys).encode()).digest()
    words = [int.from_bytes(digest[i : i + 4], "big") for i in range(0, 16, 4)]
    return int(np.random.SeedSequence(words).generate_state(1, dtype=np.uint32)[0] >> 1)


def choose_source_runs(runs: Sequence[Any], *, prefer_default: bool = True) -> list[str]:
    """Which finished runs of one object feed its bounds reduction (all must share one set of
    bounds). ``runs``: records with ``run_id``, ``status``, ``bounds`` (None = default).

    Groups the ``done`` runs by the bounds they searched in. ``prefer_default`` (the paper's
    reduction): the default-bounds runs when there are any, else the largest other group.
    Otherwise (bound extension, which can only widen a bound narrower than the default): the
    largest group of runs in reduced bounds, else the default-bounds runs. Ties by the latest
    run id. Returns [] when the object has no finished run.
    """
    groups: dict[Any, list[str]] = {}
    for r in runs:
        if r.status != "done":
            continue
        key = None if r.bounds is None else tuple(sorted((k, (float(a), float(b))) for k, (a, b) in r.bounds.items()))
        groups.setdefault(key, []).append(r.run_id)
    if not groups:
        return []
    default = groups.pop(None, None)
    other = max(groups.values(), key=lambda ids: (len(ids), max(ids)), default=None)
    first, second = (default, other) if prefer_default else (other, default)
    return sorted(first if first else second or [])


def _dist(d: float | None) -> float | None:
    return None if d is None else float(d)


def plan_setup(spec: Any, candidates: Sequence[str], meta: Any) -> MetaSetup:
    """The set-up of one run (``spec``: a ``coordinator.campaign.RunSpec``).

    ``candidates``: objects with completed runs (the similarity module chooses among them, the
    target itself excluded); ignored when the campaign pins ``spec.source``. Raises
    :class:`MetaLearningError` (with what to do) when a meta-learning condition finds no source,
    and whatever the meta-learner raises (e.g. ``InsufficientDataError`` from the reducer).
    """
    cond = spec.condition
    if not cond.needs_source:
        return MetaSetup(condition=cond.value)
    cands = sorted(set(candidates) - {spec.object_name})
    pinned = spec.source is not None
    k = spec.meta.k if cond.value in ("box", "transfer") else 1
    if pinned:
        similar: list[tuple[str, float | None]] = [(spec.source, None)]
    else:
        if not cands:
            raise MetaLearningError(
                f"condition {cond.value!r} of {spec.object_name!r} needs a known object with finished runs, "
                "and the memory has none: list known objects under `known` with `sources_first: true`, "
                "or pin one with `source: {target: known}`"
            )
        if k > 1 and hasattr(meta, "nearest"):
            similar = [(str(n), _dist(d)) for n, d in meta.nearest(spec.object_name, cands, min(k, len(cands)))]
        else:
            n, d = meta.most_similar(spec.object_name, cands)
            similar = [(str(n), _dist(d))]
    source, distance = similar[0]

    bounds: Bounds | None = None
    choice: BoundsChoice | None = None
    if cond.reduces_bounds:
        method = {"extend": "extension", "consensus": "consensus"}.get(cond.value, "paper")
        if hasattr(meta, "source_bounds"):
            choice = meta.source_bounds(source, method)
        elif method == "paper":
            choice = BoundsChoice(bounds=dict(meta.reduced_bounds(source, spec.campaign_seed)), method="paper")
        else:
            raise MetaLearningError(
                f"this meta-learner ({type(meta).__name__}) cannot compute {method} bounds (no source_bounds)")
        bounds = dict(choice.bounds)
    elif cond.value == "box":
        if not hasattr(meta, "bounding_box"):
            raise MetaLearningError(f"this meta-learner ({type(meta).__name__}) cannot compute a bounding box")
        choice = meta.bounding_box([n for n, _ in similar], margin=spec.meta.box_margin)
        bounds = dict(choice.bounds)

    seeds: list[dict[str, float]] = []
    outside: list[dict[str, float]] = []
    if cond.seeds_design:
        space = DEFAULT_SPACE if bounds is None else DEFAULT_SPACE.with_bounds(bounds)
        for p in meta.seed_points(source, spec.n_seed):
            try:
                space.validate_point(p)
            except SearchSpaceError:
                outside.append(dict(p))
                continue
            seeds.append({n: float(p[n]) for n in space.names})
    return MetaSetup(
        condition=cond.value,
        source=source,
        distance=distance,
        pinned=pinned,
        similar=tuple(similar),
        candidates=() if pinned else tuple(cands),
        bounds=bounds,
        bounds_choice=choice,
        seed_points=tuple(seeds),
        seed_points_outside=tuple(outside),
    )


def bounds_of(rec: Mapping[str, Any]) -> Bounds:
    """``{"p1": [lo, hi], ...}`` (JSON) -> ``{"p1": (lo, hi), ...}``."""
    return {k: (float(v[0]), float(v[1])) for k, v in rec.items()}
