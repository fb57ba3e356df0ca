"""The coordinator's AssetServer: serves content-addressed meshes to workers over Zenoh.

One queryable on ``keys.ASSETS`` (``bofarm/v1/asset/*``). A get on ``keys.asset(sha256)`` is
answered with the raw bytes of that asset, or with an error reply carrying a
:class:`shared.protocol.AssetMissing`. The resolver (``sha256 -> bytes | None``; the service
passes one reading the memory's assets table or the built-in catalogue) may be slow, so it runs
on a small thread pool, never on Zenoh's callback thread. The server re-hashes what the resolver
returns and refuses to serve bytes whose hash is not the one asked for.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

from shared import keys
from shared.errors import ProtocolError
from shared.protocol import AssetMissing

if TYPE_CHECKING:  # pragma: no cover
    import zenoh

log = logging.getLogger(__name__)

Resolver = Callable[[str], "bytes | None"]


class AssetServer:
    """Answers asset gets from ``resolver``; close it before closing the session."""

    def __init__(self, session: zenoh.Session, resolver: Resolver, threads: int = 2) -> None:
        self.session = session
        self.resolver = resolver
        self._pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="bofarm-assets")
        self.served = 0
        self.missing = 0
        self._queryable = session.declare_queryable(keys.ASSETS, self._on_query)

    def _on_query(self, query: Any) -> None:
        self._pool.submit(self._serve, query)

    def _serve(self, query: Any) -> None:
        with query:
            key = str(query.key_expr)
            try:
                sha = keys.parse_asset(key)
            except ProtocolError as e:
                query.reply_err(AssetMissing(sha256=key, reason=str(e)).encode())
                return
            try:
                data = self.resolver(sha)
            except Exception as e:  # the resolver's own failure is reported, not raised here
                log.exception("asset resolver failed for %s", sha)
                self.missing += 1
                query.reply_err(AssetMissing(sha256=sha, reason=f"resolver error: {e}").encode())
                return
            if data is None:
                self.missing += 1
                query.reply_err(AssetMissing(sha256=sha, reason="unknown asset").encode())
                return
            actual = hashlib.sha256(data).hexdigest()
            if actual != sha:
                self.missing += 1
                log.error("asset store returned bytes with hash %s for %s", actual, sha)
                query.reply_err(
                    AssetMissing(sha256=sha, reason=f"stored bytes hash to {actual}; store corrupt").encode()
                )
                return
            query.reply(key, data)
            self.served += 1

    def close(self) -> None:
        try:
            self._queryable.undeclare()
        except Exception as e:  # session already closed
            log.debug("asset queryable undeclare: %s", e)
        self._pool.shutdown(wait=True, cancel_futures=True)


def dict_resolver(assets: Mapping[str, bytes]) -> Resolver:
    """Resolver over an in-memory ``{sha256: bytes}`` mapping."""
    return lambda sha: assets.get(sha)


def dir_resolver(root: Path) -> Resolver:
    """Resolver over files named by their sha256 (optionally with a suffix) in ``root``."""
    root = Path(root)

    def resolve(sha: str) -> bytes | None:
        for p in root.glob(sha + "*"):
            if p.is_file():
                return p.read_bytes()
        return None

    return resolve
