"""The worker's content-addressed asset cache.

Meshes (and decompositions) are addressed by the sha256 of their bytes. :class:`AssetCache`
keeps them under ``root/ab/abcdef...`` (first two hex digits as a fan-out folder); a missing
asset is fetched with ``fetch(sha256) -> bytes`` (over Zenoh: :func:`zenoh_fetcher`, from the
coordinator's AssetServer), its hash is **verified** before it is stored, and it is written
atomically (temporary file + rename) so that concurrent slots or a crash never leave a partial
file under a valid name. A cached file is re-hashed once per process on first use; a corrupt one
is deleted and fetched again.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from shared import keys
from shared.errors import EvaluationError, ProtocolError, TransportError
from shared.objects import MESH_FORMATS

if TYPE_CHECKING:  # pragma: no cover
    import zenoh

log = logging.getLogger(__name__)

#: Largest asset a worker stores (``shared.meshes.MAX_MESH_BYTES``; decompositions are smaller).
MAX_ASSET_BYTES = 64 << 20

#: The only suffixes a cached asset may have: ``.`` + one of :data:`shared.objects.MESH_FORMATS`.
_SUFFIX = re.compile(r"\.(?:" + "|".join(MESH_FORMATS) + r")")


class AssetError(EvaluationError):
    """An asset could not be obtained: unknown to the coordinator, unreachable, or corrupt."""


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "bofarm" / "assets"


class AssetCache:
    """Hash-addressed files under ``root``; ``fetch`` supplies the bytes of a missing hash."""

    def __init__(self, root: Path, fetch: Callable[[str], bytes]) -> None:
        self.root = Path(root)
        self.fetch = fetch
        self._verified: set[str] = set()
        self._lock = threading.Lock()
        self.fetches = 0  # number of fetches made (for tests and status)

    def path_for(self, sha256: str, suffix: str = "") -> Path:
        """``root/ab/abcdef...suffix``; :class:`ProtocolError` for a bad hash or suffix, or a
        path that would leave ``root`` (every part comes from a received job: issue 17)."""
        keys.check_sha256(sha256)
        if suffix and not _SUFFIX.fullmatch(suffix):
            raise ProtocolError(
                f"mesh suffix {suffix[:40]!r} is not one of {', '.join('.' + f for f in MESH_FORMATS)}")
        root = self.root.resolve()
        path = (root / sha256[:2] / (sha256 + suffix)).resolve()
        if not path.is_relative_to(root):  # defence in depth: cannot happen with the checks above
            raise ProtocolError(f"asset path {path} would leave the cache {root}")
        return path

    def get(self, sha256: str, suffix: str = "") -> Path:
        """Local path of the asset ``sha256`` (fetched and verified if not cached yet)."""
        try:
            path = self.path_for(sha256, suffix)
        except ProtocolError as e:
            raise AssetError(str(e)) from None
        with self._lock:
            if path.exists():
                if sha256 in self._verified:
                    return path
                actual = sha256_file(path)
                if actual == sha256:
                    self._verified.add(sha256)
                    return path
                log.warning("cached asset %s is corrupt (hash %s); fetching it again", path, actual)
                path.unlink(missing_ok=True)
            data = self.fetch(sha256)
            self.fetches += 1
            if len(data) > MAX_ASSET_BYTES:
                raise AssetError(f"asset {sha256} is {len(data)} bytes, more than {MAX_ASSET_BYTES}: refusing it")
            actual = sha256_bytes(data)
            if actual != sha256:
                raise AssetError(
                    f"asset {sha256} arrived with hash {actual} ({len(data)} bytes): refusing it; "
                    "the coordinator's asset store may be corrupt"
                )
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".part-")
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(data)
                os.replace(tmp, path)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
            self._verified.add(sha256)
            return path


def zenoh_fetcher(session: zenoh.Session, timeout_s: float = 30.0) -> Callable[[str], bytes]:
    """``fetch(sha256) -> bytes`` from the coordinator's AssetServer over ``session``."""
    from shared.protocol import AssetMissing, decode_as

    def fetch(sha256: str) -> bytes:
        replies: list[Any] = list(session.get(keys.asset(sha256), timeout=timeout_s))
        for r in replies:
            if r.ok is not None:
                return r.ok.payload.to_bytes()
        for r in replies:
            if r.err is not None:
                payload = r.err.payload.to_bytes()
                try:
                    msg = decode_as(payload, AssetMissing)
                    raise AssetError(f"the coordinator has no asset {sha256}: {msg.reason}")
                except ProtocolError:
                    raise AssetError(f"asset {sha256}: error reply {payload[:200]!r}") from None
        raise TransportError(
            f"no reply for asset {sha256} within {timeout_s:g} s: is the coordinator running and "
            "serving assets (AssetServer)?"
        )

    return fetch
