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
    """Turn on Zenoh's own (Rust) log when ``RUST_LOG`` is set (e.g. ``RUST_LOG=zenoh=info``), on
    **stderr** like every other log line of bofarm.

    Zenoh writes its log to file descriptor 1 (not through :mod:`logging`; zenoh-python 1.10
    offers no other sink), which would corrupt a command's ``--json`` output or a ``farm query``
    table read by a script. So, before turning it on, this process's stdout moves to a new
    descriptor that ``sys.stdout`` now writes to, and descriptor 1 becomes a copy of stderr: Zenoh
    (and any child process, which inherits descriptor 1) log to stderr, Python's output goes to
    the real stdout. That is where a refused TLS handshake, a wrong password or an access-control
    denial shows on the coordinator. Without ``RUST_LOG`` nothing is done (and zenoh is not even
    imported). Returns whether it was turned on.
    """
    if not os.environ.get("RUST_LOG"):
        return False
    _stdout_off_fd1()
    import zenoh

    zenoh.try_init_log_from_env()  # a no-op if a logger is already installed
    return True


_moved = False


def _stdout_off_fd1() -> None:
    """Point ``sys.stdout`` at a duplicate of descriptor 1, then make descriptor 1 stderr (once)."""
    global _moved
    if _moved:
        return
    try:
        sys.stdout.flush()
        fd1 = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # stdout replaced (pytest capture, ...): leave it
        return
    if fd1 != 1:
        return
    keep = os.dup(1)
    os.dup2(sys.stderr.fileno(), 1)
    encoding = getattr(sys.stdout, "encoding", None) or "utf-8"
    sys.stdout = open(keep, "w", encoding=encoding, buffering=1, closefd=True)  # noqa: SIM115 (lives as long as the process)
    _moved = True
