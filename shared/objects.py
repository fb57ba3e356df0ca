"""Object descriptions shared by the coordinator (memory, similarity) and workers (simulation).

An object's geometry travels as a content-addressed mesh file (sha256 of its bytes); the
physical properties travel in :class:`ObjectSpec`.
"""

from __future__ import annotations

from enum import Enum

from pydantic import BaseModel, ConfigDict, Field


class ObjectRole(str, Enum):
    TARGET = "target"  # a new object to learn, paired with a known sibling
    KNOWN = "known"  # an already-learned object, source of meta-learning
    DISSIMILAR = "dissimilar"  # catalogue object unlike any pair
    FOREIGN = "foreign"  # a mesh shipped with pybullet_data
    USER = "user"  # added with `farm objects add`


class ObjectSpec(BaseModel):
    """What a worker needs besides the mesh bytes to simulate a heap of this object."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(pattern=r"^[A-Za-z0-9_.\-]{1,64}$")
    role: ObjectRole = ObjectRole.USER
    family: str | None = None  # e.g. "elbow", "hammer"; siblings share a family
    sibling: str | None = None  # the similar object of a catalogue pair
    mass_kg: float = Field(gt=0, le=50)
    friction: float = Field(gt=0, le=5)
    mesh_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    mesh_format: str = "obj"  # file extension of the mesh bytes
