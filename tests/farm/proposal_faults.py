"""BO snapshot restore functions that misbehave once, for the proposal-process fault tests.

They run inside real proposal processes (``python -m coordinator.service.proposals --restore
tests.farm.proposal_faults:NAME``). ``BOFARM_TEST_FAULT_DIR`` names a directory; the first call
of a process-wide fault creates ``fault.marker`` there (holding the process id) and misbehaves;
once the marker exists every call restores normally, so the recomputed ask succeeds.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

from coordinator.service.setup import default_bo_restore


def _first_time() -> bool:
    marker = Path(os.environ["BOFARM_TEST_FAULT_DIR"]) / "fault.marker"
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return False
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    return True


def restore_block_once(state: dict[str, Any]) -> Any:
    """The first ask blocks (the test then SIGKILLs or SIGSTOPs this process)."""
    if _first_time():
        while True:  # a stuck ask: only a signal ends it
            time.sleep(0.05)
    return default_bo_restore(state)


def restore_die_once(state: dict[str, Any]) -> Any:
    """The first ask kills its own process (a crash in native code, the OOM killer)."""
    if _first_time():
        os.kill(os.getpid(), signal.SIGKILL)
    return default_bo_restore(state)


class _Garbage:
    """An engine whose snapshot after the ask claims an iteration it never proposed."""

    def __init__(self, engine: Any) -> None:
        self.engine = engine

    def ask(self, n: int = 1) -> list[Any]:
        return self.engine.ask(n)

    def to_state(self) -> dict[str, Any]:
        st = self.engine.to_state()
        st["pending"] = [*st["pending"], [999, st["pending"][0][1]]]
        return st


def restore_garbage_once(state: dict[str, Any]) -> Any:
    """The first answer's snapshot is wrong (pending iterations that were not proposed)."""
    if _first_time():
        return _Garbage(default_bo_restore(state))
    return default_bo_restore(state)


def restore_always_die(state: dict[str, Any]) -> Any:
    """Every ask kills its process (a snapshot that crashes whatever process computes it)."""
    os.kill(os.getpid(), signal.SIGKILL)
    raise AssertionError("unreachable")
