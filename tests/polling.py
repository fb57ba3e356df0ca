"""One way for a test to wait for a condition: poll it, never sleep a fixed time."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def wait_for(fn: Callable[[], T | None], timeout_s: float, what: str, poll_s: float = 0.1,
             retry_on: tuple[type[BaseException], ...] = ()) -> T:
    """Poll ``fn`` until it returns something truthy, and return that. An exception of
    ``retry_on`` (a peer not answering yet, a page being replaced) counts as not yet. Fails with
    ``what`` and the last value seen after ``timeout_s``."""
    t0, last = time.monotonic(), None
    while True:
        try:
            v = fn()
            if v:
                return v
            last = repr(v)
        except retry_on as e:
            last = f"{type(e).__name__}: {e}"
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"not within {timeout_s:g} s: {what} (last seen: {last})")
        time.sleep(poll_s)
