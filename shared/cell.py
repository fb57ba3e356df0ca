"""What the simulated bin-picking cell can pick: a check both the worker (before any simulation)
and ``farm objects add`` (before anything is stored) apply to an object's size.

The gripper opens 104 mm and the grasp pipeline keeps 16 mm free around what it grips, so an
object needs a side of at most 88 mm; the bin is 300 x 220 mm; the 20 mm fingers need something
of at least 15 mm to grip (docs/simulator.md, "Bad meshes").
"""

from __future__ import annotations

from collections.abc import Iterable

from shared.errors import MeshError

#: the smallest side must fit between the fingers (m)
CELL_MAX_SMALLEST_SIDE_M = 0.088
#: the longest side must lie in the bin (m)
CELL_MAX_LARGEST_SIDE_M = 0.25
#: the fingers need this much to grip (m)
CELL_MIN_LARGEST_SIDE_M = 0.015


def check_fits_cell(name: str, extents_m: Iterable[float]) -> None:
    """Refuse (:class:`MeshError`) an object the cell cannot handle, saying why and what range
    works: too large for the gripper (no side narrow enough to fit between the fingers), larger
    than the bin, or too small for the fingers to grip. ``extents_m``: its bounding box (m)."""
    ext = sorted(float(e) for e in extents_m)
    mm = [round(1000 * e, 1) for e in ext]
    if ext[0] > CELL_MAX_SMALLEST_SIDE_M:
        raise MeshError(
            f"object {name!r} is too large for the gripper: its sides are {mm} mm and even the smallest is wider "
            f"than the {1000 * CELL_MAX_SMALLEST_SIDE_M:.0f} mm the fingers can close around (they open 104 mm); "
            "the simulated cell picks objects with a side of at most 88 mm")
    if ext[2] > CELL_MAX_LARGEST_SIDE_M:
        raise MeshError(
            f"object {name!r} is larger than the bin: its longest side is {mm[2]} mm, the 300 x 220 mm bin takes "
            f"objects of at most {1000 * CELL_MAX_LARGEST_SIDE_M:.0f} mm (check the mesh's units: metres)")
    if ext[2] < CELL_MIN_LARGEST_SIDE_M:
        raise MeshError(
            f"object {name!r} is too small for the gripper: its sides are {mm} mm; the 20 mm fingers need an "
            f"object of at least {1000 * CELL_MIN_LARGEST_SIDE_M:.0f} mm (check the mesh's units: metres)")
