"""The headless PyBullet bin-picking simulator (docs/simulator.md).

Entry point: :func:`evaluate` ``(request, obj, mesh_file) -> EvalOutcome``. PyBullet is imported
lazily, inside the functions that build a world.
"""

from worker.sim.evaluate import BinPickingSim, evaluate
from worker.sim.pipeline import DEFAULT_POINT, GraspParams

__all__ = ["BinPickingSim", "DEFAULT_POINT", "GraspParams", "evaluate"]
