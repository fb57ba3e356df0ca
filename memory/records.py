"""Typed records the memory stores and returns (pydantic models).

The evaluation result itself is :class:`shared.evaluation.EvalOutcome`, the object description
:class:`shared.objects.ObjectSpec` and bounds are :class:`shared.space.SearchSpace` style
``{"p1": (lo, hi), ...}`` mappings; the models here add the bookkeeping around them (campaign,
run, iteration, attempt, worker, time).

Times are naive ``datetime`` objects in UTC (stored as DuckDB ``TIMESTAMP``).
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from enum import Enum
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from shared.evaluation import EvalOutcome, EvalStatus, SimSettings
from shared.objects import ObjectSpec
from shared.space import DEFAULT_SPACE

#: The episodic table has one named DOUBLE column per parameter, in this order.
PARAM_NAMES: tuple[str, ...] = DEFAULT_SPACE.names

Bounds = dict[str, tuple[float, float]]


def utcnow() -> datetime:
    """Current time as a naive UTC datetime (what the memory stores)."""
    return datetime.now(UTC).replace(tzinfo=None)


def _check_bounds(v: Bounds | None) -> Bounds | None:
    if v is None:
        return v
    for name, (lo, hi) in v.items():
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"bounds of {name!r} must be finite with lo < hi, got [{lo}, {hi}]")
    return v


class EvalPhase(str, Enum):
    """Which part of a BO run an evaluation belongs to (``coordinator.bo.Phase`` values)."""

    INITIAL = "initial"
    INFILL = "infill"
    FINAL = "final"


class CampaignRecord(BaseModel):
    """One submitted campaign. ``config`` is the validated campaign file as a JSON-able dict."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    campaign_id: str = Field(min_length=1)
    name: str
    status: str = "pending"
    priority: int = 0
    config: dict[str, Any] = Field(default_factory=dict)
    created_at: datetime = Field(default_factory=utcnow)
    updated_at: datetime = Field(default_factory=utcnow)


class RunRecord(BaseModel):
    """One BO run of a campaign: enough, with its episodic rows, to resume it from the file.

    ``bounds`` are the bounds the run searched in (None = :data:`shared.space.DEFAULT_SPACE`);
    ``bo_state`` is ``BORun.to_state()`` after the last recorded evaluation.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    run_id: str = Field(min_length=1)
    campaign_id: str | None = None
    object_name: str
    condition: str
    seed: int = Field(ge=0)
    status: str = "pending"
    bounds: Bounds | None = None
    similar_object: str | None = None
    similar_distance: float | None = None
    #: the meta-learning set-up (similar objects and distances, bounds and their provenance,
    #: seed points); ``coordinator.meta.conditions.MetaSetup.to_json()``, None for plain runs
    setup: dict[str, Any] | None = None
    #: why the run ended as it did (an aborted run's reason); None while it runs or when done
    status_reason: str | None = None
    bo_state: dict[str, Any] | None = None
    created_at: datetime = Field(default_factory=utcnow)
    updated_at: datetime = Field(default_factory=utcnow)

    _b = field_validator("bounds")(classmethod(lambda cls, v: _check_bounds(v)))


class EvaluationRecord(BaseModel):
    """One evaluation = one episodic row, keyed by ``(run_id, iteration, attempt_id)``.

    ``params`` must name exactly p1..p9. ``attempt_id`` is the dispatch attempt of that
    iteration (0 for the first dispatch, 1 for the first retry, ...).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    campaign_id: str | None = None
    run_id: str = Field(min_length=1)
    object_name: str
    condition: str
    phase: EvalPhase
    iteration: int = Field(ge=0)
    attempt_id: int = Field(0, ge=0)
    params: dict[str, float]
    outcome: EvalOutcome
    seed: int = Field(ge=0)
    sim_settings: SimSettings | None = None
    worker_id: str | None = None
    created_at: datetime = Field(default_factory=utcnow)

    @field_validator("params")
    @classmethod
    def _names(cls, v: dict[str, float]) -> dict[str, float]:
        if set(v) != set(PARAM_NAMES):
            raise ValueError(
                f"params must name exactly {list(PARAM_NAMES)}; got {sorted(v)}"
            )
        bad = [k for k, x in v.items() if not math.isfinite(x)]
        if bad:
            raise ValueError(f"parameters {bad} are not finite numbers")
        return {n: float(v[n]) for n in PARAM_NAMES}

    @model_validator(mode="after")
    def _score_status(self) -> EvaluationRecord:
        if self.outcome.status == EvalStatus.OK and self.outcome.score is None:
            raise ValueError("an OK outcome needs a score")
        return self

    @property
    def score(self) -> float | None:
        """The score, None when the evaluation failed."""
        return self.outcome.score if self.outcome.status == EvalStatus.OK else None


class ObjectRecord(BaseModel):
    """Semantic memory of one object.

    ``extents``: (3,) axis-aligned size in metres; ``point_cloud``: (k, 3) sampled surface points
    (centred, unit sphere) or None; ``mesh_path`` where the mesh file lives when its bytes are not
    stored as an asset; ``decomposition_sha256`` the convex decomposition asset, if stored.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    spec: ObjectSpec
    extents: tuple[float, float, float] | None = None
    point_cloud: list[tuple[float, float, float]] | None = None
    mesh_path: str | None = None
    decomposition_sha256: str | None = Field(None, pattern=r"^[0-9a-f]{64}$")
    created_at: datetime = Field(default_factory=utcnow)

    @property
    def name(self) -> str:
        return self.spec.name


class FeatureRecord(BaseModel):
    """A shape descriptor of an object (e.g. the 1024-d PointNet feature), by descriptor name."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    object_name: str
    descriptor: str = Field(min_length=1)  # e.g. "pointnet", "geometric-fallback"
    model_version: str = ""  # checkpoint hash/version, "" when not model based
    feature: list[float] = Field(min_length=1)
    created_at: datetime = Field(default_factory=utcnow)

    @field_validator("feature")
    @classmethod
    def _finite(cls, v: list[float]) -> list[float]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError("feature contains non-finite values")
        return v


class RunResultRecord(BaseModel):
    """Procedural memory of one finished run: the optimised parameters and final mean."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    run_id: str
    campaign_id: str | None = None
    object_name: str
    condition: str
    best_params: dict[str, float]
    final_scores: list[float]
    final_mean: float
    n_search: int = Field(ge=0, description="search iterations (initial + infill) of the run")
    created_at: datetime = Field(default_factory=utcnow)

    _p = field_validator("best_params")(classmethod(lambda cls, v: EvaluationRecord._names(v)))


class ReducedBoundsRecord(BaseModel):
    """Procedural memory: reduced bounds of an object, with full provenance.

    ``bounds`` the new bounds, ``source_bounds`` the bounds the source runs used,
    ``provenance`` everything the reducer computed (per-parameter p-values, decisions,
    percentiles, thresholds); see ``coordinator.meta.bounds.BoundsReduction.provenance``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    bounds_id: int | None = None  # assigned by the store
    object_name: str
    method: str = "paper"
    bounds: Bounds
    source_bounds: Bounds
    source_runs: list[str]
    n_total: int = Field(ge=0, description="N: scored search iterations used")
    n_best: int = Field(ge=0, description="n: best iterations kept")
    provenance: dict[str, Any] = Field(default_factory=dict)
    code_version: str
    created_at: datetime = Field(default_factory=utcnow)

    _b = field_validator("bounds", "source_bounds")(classmethod(lambda cls, v: _check_bounds(v)))


class SearchIteration(BaseModel):
    """A scored search iteration (initial or infill) as the bounds reducer reads it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    run_id: str
    iteration: int
    attempt_id: int
    phase: EvalPhase
    params: dict[str, float]
    score: float
    bounds: Bounds  # the bounds the run searched in
