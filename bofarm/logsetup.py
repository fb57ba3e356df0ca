"""Logging, configured once by the CLI (``--verbose``, ``--log-json``)."""

from __future__ import annotations

import json
import logging
import os
import sys
import time


class JsonFormatter(logging.Formatter):
    """One JSON object per line: ts, level, logger, msg (+ exc when present)."""

    def format(self, record: logging.LogRecord) -> str:
        doc = {
            "ts": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname,
            "logger": record.name,
            "msg": record.getMessage(),
        }
        if record.exc_info:
            doc["exc"] = self.formatException(record.exc_info)
        return json.dumps(doc)


def setup_logging(verbose: int = 0, log_json: bool = False) -> None:
    """Configure the root logger on stderr. ``verbose``: 0 warnings, 1 info, 2+ debug."""
    level = logging.WARNING if verbose <= 0 else logging.INFO if verbose == 1 else logging.DEBUG
    handler = logging.StreamHandler(sys.stderr)
    if log_json:
        handler.setFormatter(JsonFormatter())
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s"))
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(handler)
    root.setLevel(level)
    init_zenoh_log()


def init_zenoh_log() -> bool:
    """Turn on Zenoh's own (Rust) log when ``RUST_LOG`` is set (e.g. ``RUST_LOG=zenoh=info``).

    It goes straight to **stdout** in Zenoh's format (not through :mod:`logging`; measured with
    zenoh-python 1.10), so set it on services (journald keeps both streams), not on a CLI call
    whose ``--json`` output a script reads. That is where a refused TLS handshake, a wrong
    password or an access-control denial shows on the coordinator.
    Without ``RUST_LOG`` nothing is done (and zenoh is not even imported). Returns whether it
    was turned on.
    """
    if not os.environ.get("RUST_LOG"):
        return False
    import zenoh

    zenoh.try_init_log_from_env()  # a no-op if a logger is already installed
    return True
