"""The objects the coordinator knows: names, specs and mesh bytes (memory, then catalogue).

:class:`ObjectResolver` is read-only and thread-safe (the loop, the set-up thread and the asset
server's Zenoh callbacks all use it); :func:`remember_objects` writes the objects a campaign or a
shape feature refers to into the semantic memory.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

from shared.objects import ObjectSpec

if TYPE_CHECKING:  # pragma: no cover
    from memory import MemoryStore


class ObjectResolver:
    """Object names, specs and mesh bytes the coordinator knows: the memory's objects, then the
    built-in catalogue (``shared.catalogue``). Thread-safe (read-only)."""

    def __init__(self, store: MemoryStore | None, *, use_catalogue: bool = True, extra: Iterable[ObjectSpec] = ()) -> None:
        self._specs: dict[str, ObjectSpec] = {}
        self._catalogue_names: dict[str, str] = {}  # sha256 -> name, built-in meshes
        self._store = store
        if use_catalogue:
            try:
                from shared import catalogue
            except ImportError:  # catalogue not installed in this build
                catalogue = None  # type: ignore[assignment]
            if catalogue is not None:
                for name, spec in catalogue.catalogue().items():
                    self._specs[name] = spec
                    self._catalogue_names[spec.mesh_sha256] = name
        if store is not None:
            for rec in store.list_objects():
                self._specs[rec.name] = rec.spec
        for spec in extra:
            self._specs[spec.name] = spec

    def names(self) -> set[str]:
        return set(self._specs)

    def spec(self, name: str) -> ObjectSpec | None:
        return self._specs.get(name)

    def mesh_hash(self, name: str) -> str | None:
        """The sha256 of ``name``'s mesh, or None for an unknown object."""
        spec = self._specs.get(name)
        return spec.mesh_sha256 if spec is not None else None

    def asset(self, sha256: str) -> bytes | None:
        """Mesh bytes by hash (memory assets first, then the generated catalogue meshes)."""
        if self._store is not None and self._store.has_asset(sha256):
            return self._store.get_asset(sha256)
        name = self._catalogue_names.get(sha256)
        if name is not None:
            from shared import catalogue

            return catalogue.mesh_bytes(name)
        return None


def remember_objects(store: MemoryStore, resolver: ObjectResolver, names: Iterable[str]) -> None:
    """Store each named object the memory lacks (spec + mesh bytes from the resolver)."""
    from memory.records import ObjectRecord

    have = {rec.name for rec in store.list_objects()}
    for name in names:
        spec = resolver.spec(name)
        if name in have or spec is None:
            continue
        store.put_object(ObjectRecord(spec=spec), mesh_bytes=resolver.asset(spec.mesh_sha256))
