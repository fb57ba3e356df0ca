"""Long-term memory in DuckDB: episodic, semantic and procedural memory, campaigns and runs.

May import ``shared`` only. Never imports zenoh, pybullet, torch, ``worker`` or ``coordinator``.
The schema is documented in ``docs/schema.md``; the entry point is :class:`MemoryStore`.
"""

from memory.records import (
    PARAM_NAMES,
    CampaignRecord,
    EvalPhase,
    EvaluationRecord,
    FeatureRecord,
    ObjectRecord,
    ReducedBoundsRecord,
    RunRecord,
    RunResultRecord,
    SearchIteration,
)
from memory.schema import CURRENT_VERSION
from memory.store import MemoryStore

__all__ = [
    "CURRENT_VERSION",
    "PARAM_NAMES",
    "CampaignRecord",
    "EvalPhase",
    "EvaluationRecord",
    "FeatureRecord",
    "MemoryStore",
    "ObjectRecord",
    "ReducedBoundsRecord",
    "RunRecord",
    "RunResultRecord",
    "SearchIteration",
]
