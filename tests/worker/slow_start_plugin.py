"""A Python evaluator whose module import stalls for 2 s while the file named by
$BOFARM_TEST_SLOW_START_FILE exists: a slot process restarted then is not ready for 2 s (tests
use it to hold the slot-down window open, e.g. for the parent's fallback queryable)."""

from __future__ import annotations

import os
import time

_MARK = os.environ.get("BOFARM_TEST_SLOW_START_FILE")
if _MARK and os.path.exists(_MARK):
    time.sleep(2.0)


def score(ctx: object) -> float:
    return 7.0
