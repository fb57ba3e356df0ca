"""Object descriptions shared by the coordinator (memory, similarity) and workers (simulation).

An object's geometry travels as a content-addressed mesh file (sha256 of its bytes); the
physical properties travel in :class:`ObjectSpec`.
"""

from __future__ import annotations

import re
from enum import Enum
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

#: An object name (also a file-name component on workers and in exports): 1-64 letters, digits,
#: ``_``, ``.``, ``-``, starting with a letter or digit, so ``.``, ``..`` and hidden names are refused.
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$"
#: The mesh formats an object may travel in (``mesh_format``; the worker's cache file suffix).
#: A fixed list: the value becomes part of a file name on every worker (issue 17, finding 1).
MESH_FORMATS = ("obj", "stl", "ply", "off", "glb", "gltf")
MeshFormat = Literal["obj", "stl", "ply", "off", "glb", "gltf"]
#: How :data:`NAME_PATTERN` reads in an error message.
NAME_RULE = "1-64 letters, digits, _ . -, starting with a letter or digit"
_NAME_RE = re.compile(NAME_PATTERN)


def is_object_name(name: object) -> bool:
    """``name`` matches :data:`NAME_PATTERN` (a string that is safe as a file-name component)."""
    return isinstance(name, str) and _NAME_RE.match(name) is not None


class ObjectRole(str, Enum):
    TARGET = "target"  # a new object to learn, paired with a known sibling
    KNOWN = "known"  # an already-learned object, source of meta-learning
    DISSIMILAR = "dissimilar"  # catalogue object unlike any pair
    FOREIGN = "foreign"  # a mesh shipped with pybullet_data
    USER = "user"  # added with `farm objects add`


class ObjectSpec(BaseModel):
    """What a worker needs besides the mesh bytes to simulate a heap of this object."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(pattern=NAME_PATTERN)
    role: ObjectRole = ObjectRole.USER
    family: str | None = Field(default=None, pattern=NAME_PATTERN)  # e.g. "elbow"; siblings share one
    sibling: str | None = Field(default=None, pattern=NAME_PATTERN)  # the similar object of a catalogue pair
    mass_kg: float = Field(gt=0, le=50)
    friction: float = Field(gt=0, le=5)
    mesh_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    mesh_format: MeshFormat = "obj"  # file extension of the mesh bytes (one of MESH_FORMATS)
