"""The proposal process: answers BO asks from snapshots, one JSON line in, one out.

Started by :class:`coordinator.service.proposals.ProposalPool` as
``python -m coordinator.proposer --restore module:qualname``. It writes a ``ready`` line, then for
each request ``{"v", "id", "n", "state"}`` on stdin restores the engine from ``state`` (the
function named by ``--restore``), calls ``ask(n)`` and writes ``{"v", "id", "ok": true,
"iterations", "state", "cpu_s"}`` (the engine's snapshot after the ask), or ``{"v", "id", "ok":
false, "error", "cpu_s"}`` when the engine raised. It exits at the end of its stdin (the
coordinator closed it or died); SIGINT and SIGTERM are ignored (they are meant for the
coordinator), SIGKILL ends it. Kept apart from ``coordinator.service`` so that the child imports
only the engine.
"""

from __future__ import annotations

import importlib
import json
import os
import signal
import sys
import time
from collections.abc import Callable
from typing import Any

WIRE_VERSION = 1


def resolve_ref(ref: str) -> Any:
    """The object that ``"module:qualname"`` names."""
    mod, _, qual = ref.partition(":")
    obj: Any = importlib.import_module(mod)
    for part in qual.split("."):
        obj = getattr(obj, part)
    return obj


def serve(restore: Callable[[dict[str, Any]], Any], rfile: Any, wfile: Any) -> None:
    """Answer requests from ``rfile`` (binary, JSON lines) on ``wfile`` until end of file."""
    for raw in rfile:
        t0 = time.process_time()
        rid = None
        try:
            req = json.loads(raw)
            rid = req.get("id")
            if req.get("v") != WIRE_VERSION:
                raise ValueError(f"request version {req.get('v')!r}, this process speaks {WIRE_VERSION}")
            engine = restore(req["state"])
            props = engine.ask(int(req["n"]))
            rep: dict[str, Any] = {"v": WIRE_VERSION, "id": rid, "ok": True,
                                   "iterations": [int(p.iteration) for p in props], "state": engine.to_state()}
        except Exception as e:  # noqa: BLE001 - the engine's failure is the answer
            rep = {"v": WIRE_VERSION, "id": rid, "ok": False, "error": f"{type(e).__name__}: {e}"}
        rep["cpu_s"] = time.process_time() - t0
        wfile.write((json.dumps(rep, separators=(",", ":"), allow_nan=False) + "\n").encode())
        wfile.flush()


def main(argv: list[str] | None = None) -> int:
    """``python -m coordinator.proposer --restore module:qualname`` (started by the pool)."""
    import argparse

    ap = argparse.ArgumentParser(description="bofarm proposal process (started by the coordinator)")
    ap.add_argument("--restore", required=True, help="module:qualname of the BO snapshot restore function")
    args = ap.parse_args(argv)
    # Ctrl-C (the terminal's process group) and systemd's SIGTERM (the unit's cgroup) are meant for
    # the coordinator, which then closes our stdin: we exit at its end of file
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    wire = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything printed goes to stderr, never onto the wire
    sys.stdout = sys.stderr
    restore = resolve_ref(args.restore)
    import coordinator.bo  # noqa: F401 - import the engine before the first ask

    try:
        wire.write((json.dumps({"v": WIRE_VERSION, "ready": True, "pid": os.getpid()}) + "\n").encode())
        wire.flush()
        serve(restore, sys.stdin.buffer, wire)
    except BrokenPipeError:  # the coordinator went away
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
