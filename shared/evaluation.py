"""What one evaluation is asked and what it returns, independent of transport and storage.

The worker's evaluators (the PyBullet simulator, an external command, a Python entry point)
take an :class:`EvalRequest` and return an :class:`EvalOutcome`; the farm carries both over
Zenoh inside its job/result messages, and the memory stores them as episodic rows.
"""

from __future__ import annotations

import hashlib
import json
import math
from enum import Enum

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


#: Settings added after the first results of simulator version 2, each with the value that
#: reproduces the behaviour from before it existed (bit for bit). :meth:`SimSettings.fingerprint`
#: leaves such a field out while it has this value, so settings equal to the old behaviour keep
#: the fingerprint they always had (``2aaaeaede8370ce1`` for the old default), and
#: :meth:`SimSettings.from_stored` reads settings stored before the field existed as this value.
LEGACY_VALUES: dict[str, object] = {
    "sim_version": 2,
    "resettle_max_s": 0.6,
    "settle_check_steps": 6,
    "freeze_when_clear": False,
    "hull_vertex_budget": None,
}


#: Longest failure reason kept (a worker's text is cut there, marked: issue 17, minor findings).
MAX_REASON_CHARS = 2000


def cap_text(v: object, n: int = MAX_REASON_CHARS) -> object:
    """``v`` cut to ``n`` characters (with a note of how much was cut) when it is a longer string."""
    if isinstance(v, str) and len(v) > n:
        return v[:n] + f" ... [{len(v) - n} more characters cut]"
    return v


#: Longest ``SimSettings.time_limit_s``: a job's lease (limit + margin) must stay far inside the
#: wire's 7-day ``Job.deadline_s`` bound, and a slot is never held longer (issue 17, finding 5).
MAX_TIME_LIMIT_S = 3600.0


class SimSettings(BaseModel):
    """Physics and protocol settings of one simulated evaluation.

    Solver settings shift the score level: pick one setting per campaign, record it with every
    result (:meth:`fingerprint`), never mix. :meth:`legacy` gives the settings that were the
    default before the cheaper physics (``resettle_max_s``, ``settle_check_steps``,
    ``freeze_when_clear``, ``hull_vertex_budget``; docs/simulator.md) became it.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    sim_version: int = Field(
        5, ge=2, le=5,
        description="simulator version: 5 (default) = version 4 with a bin sized to the part, a servo "
        "gripper's close (fast to the seen width, slow the last millimetres, the squeeze solved finely) "
        "and no repeat of a grasp that just failed; 4 = version 3 with fingers that reach the bin's floor, "
        "grasps centred on the object's centre of mass that the descent can reach, two grasp axes per "
        "peak, and rotational slip; 3 = the friction-limited grasp hold and the fitting, centring grasp "
        "pipeline; 2 = the first simulator (the results of every version stay readable and reproducible)")
    attempts: int = Field(15, ge=1, le=1000, description="grasp attempts per evaluation")
    n_instances: int = Field(10, ge=1, le=100, description="objects in the heap")
    dt: float = Field(1.0 / 120.0, gt=0, le=0.05, description="physics time step (s)")
    solver_iterations: int = Field(10, ge=1, le=500)
    image_width: int = Field(320, ge=32, le=2048)
    image_height: int = Field(240, ge=32, le=2048)
    max_convex_pieces: int = Field(6, ge=1, le=64)
    hull_vertex_budget: int | None = Field(
        96, ge=8, le=10_000,
        description="hull vertices of all convex pieces of an object together, shared equally among them "
        "(each piece keeps min(32, budget // pieces), at least 8; farthest-point selection); "
        "None = 32 per piece, the old behaviour")
    time_limit_s: float = Field(
        120.0, gt=0, le=MAX_TIME_LIMIT_S, description="wall-clock limit of one evaluation (at most 1 h)")
    resettle_max_s: float = Field(
        0.35, gt=0, le=5.0,
        description="longest settle after each attempt (s of simulated time; it stops earlier once every "
        "object is at rest); old behaviour 0.6")
    settle_check_steps: int = Field(
        2, ge=1, le=60,
        description="every settle checks whether every object is at rest after this many physics steps; "
        "old behaviour 6")
    freeze_when_clear: bool = Field(
        False,
        description="freeze the rest of the heap during the lift as soon as the gripper and the load are "
        "above it (instead of at the end of the lift); measured, not worth it: off by default, as before")

    @model_validator(mode="after")
    def _version_options(self) -> SimSettings:
        if self.freeze_when_clear and self.sim_version >= 3:
            raise ValueError("freeze_when_clear is an option of simulator version 2 only (set sim_version: 2, "
                             "or leave it out)")
        return self

    @classmethod
    def legacy(cls, **overrides: object) -> SimSettings:
        """The settings that reproduce the old default (simulator version 2 before the cheaper
        physics): every field of :data:`LEGACY_VALUES` at its old value, plus ``overrides``."""
        return cls(**{**LEGACY_VALUES, **overrides})

    @classmethod
    def from_stored(cls, data: dict) -> SimSettings:
        """Settings read back from a stored result: a field missing from ``data`` was stored
        before it existed, so it takes its old value (:data:`LEGACY_VALUES`), not today's default."""
        return cls(**{**LEGACY_VALUES, **data})

    def level_fingerprint(self) -> str:
        """:meth:`fingerprint` of the settings that shape the score *level*: all but
        ``attempts`` (more attempts: less noise, the same expected score) and ``time_limit_s``.
        Meta-learning only learns from runs whose level fingerprint equals the target's."""
        return self.model_copy(update={"attempts": 15, "time_limit_s": 120.0}).fingerprint()

    def fingerprint(self) -> str:
        """Short stable hash of every setting, stored with each result. A field of
        :data:`LEGACY_VALUES` at its old value is left out of the hash, so settings that behave
        as before have the fingerprint they had before the field was added."""
        d = self.model_dump(mode="json")
        for k, v in LEGACY_VALUES.items():
            if d[k] == v and type(d[k]) is type(v):
                del d[k]
        blob = json.dumps(d, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


class EvalRequest(BaseModel):
    """Evaluate ``params`` on ``object_name`` with ``seed``: the unit of work of a worker."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    object_name: str
    #: content hash of the object's asset bundle (mesh + decomposition); None = built-in lookup.
    object_hash: str | None = None
    params: dict[str, float]
    seed: int = Field(ge=0)
    settings: SimSettings = SimSettings()

    @field_validator("params")
    @classmethod
    def _finite(cls, v: dict[str, float]) -> dict[str, float]:
        bad = [k for k, x in v.items() if not math.isfinite(x)]
        if bad:
            raise ValueError(f"parameters {bad} are not finite numbers")
        return v


class AttemptStatus(str, Enum):
    """How one grasp attempt ended."""

    DELIVERED = "delivered"  # reached the deposit box: 1
    DROPPED = "dropped"  # grasped, then slipped/dropped before the box: 0.5
    MISSED = "missed"  # closed on nothing / lost during lift: 0
    NO_CANDIDATE = "no_candidate"  # no grasp found (bin shaken afterwards): 0
    PHYSICS_ERROR = "physics_error"  # blow-up, NaN pose, escape: 0, reason recorded


ATTEMPT_VALUE: dict[AttemptStatus, float] = {
    AttemptStatus.DELIVERED: 1.0,
    AttemptStatus.DROPPED: 0.5,
    AttemptStatus.MISSED: 0.0,
    AttemptStatus.NO_CANDIDATE: 0.0,
    AttemptStatus.PHYSICS_ERROR: 0.0,
}


class AttemptOutcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    index: int = Field(ge=0)
    status: AttemptStatus
    reason: str | None = None
    sim_time_s: float = Field(0.0, ge=0)
    wall_s: float = Field(0.0, ge=0)

    @property
    def value(self) -> float:
        return ATTEMPT_VALUE[self.status]


class EvalStatus(str, Enum):
    OK = "ok"
    FAILED = "failed"  # evaluation error: reason says why; score is None
    TIMEOUT = "timeout"  # ran past SimSettings.time_limit_s; score is None


class EvalOutcome(BaseModel):
    """Result of one evaluation. ``score`` is 100 x mean attempt value, in [0, 100]."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    status: EvalStatus
    score: float | None = Field(None, ge=0.0, le=100.0)
    attempts: list[AttemptOutcome] = Field(default_factory=list)
    failure_reason: str | None = None
    cpu_s: float = Field(0.0, ge=0)
    wall_s: float = Field(0.0, ge=0)
    settings_fingerprint: str | None = None
    evaluator: str = "pybullet"

    @field_validator("failure_reason", mode="before")
    @classmethod
    def _cap_reason(cls, v: object) -> object:
        return cap_text(v)

    @field_validator("score")
    @classmethod
    def _finite(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v):
            raise ValueError(f"score {v} is not a finite number")
        return v

    @classmethod
    def from_attempts(cls, attempts: list[AttemptOutcome], **kw: object) -> EvalOutcome:
        """An OK outcome whose score is 100 x the mean attempt value."""
        score = 100.0 * sum(a.value for a in attempts) / len(attempts) if attempts else 0.0
        return cls(status=EvalStatus.OK, score=score, attempts=attempts, **kw)  # type: ignore[arg-type]
