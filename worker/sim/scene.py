"""A settled heap and what the grasp pipeline makes of it, for people to look at.

:func:`snapshot` builds the same world an evaluation with ``seed`` starts from, renders the
TinyRenderer RGB picture and the height map the pipeline reads, and runs the pipeline once.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from shared.evaluation import SimSettings
from shared.objects import ObjectSpec
from worker.sim.evaluate import BinPickingSim
from worker.sim.pipeline import Detection, GraspParams, ImageGeometry, detect


@dataclass(frozen=True)
class Scene:
    """``rgb: (H, W, 3)`` uint8 perspective picture; ``height_mm: (H, W)`` orthographic height
    map (the pipeline's input, noise included); ``detection``: its candidates and rejections."""

    rgb: np.ndarray
    height_mm: np.ndarray
    geometry: ImageGeometry
    detection: Detection
    params: GraspParams


def snapshot(obj: ObjectSpec, mesh_file: Path, params: Mapping[str, float], seed: int,
             settings: SimSettings | None = None) -> Scene:
    """Settle a heap of ``obj`` exactly as evaluation ``seed`` does and run the pipeline once."""
    gp = GraspParams.from_point(params)
    st = settings or SimSettings()
    with BinPickingSim(obj, mesh_file, st, seed) as sim:
        w = sim.world
        height, rgb = w.render_height_mm(rgb=True)
        assert w.geometry is not None
        return Scene(rgb, height, w.geometry, detect(height, w.geometry, gp), gp)
