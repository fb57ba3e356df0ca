"""A ``command:`` evaluator for the multi-host campaign test: a deterministic score, slowly.

``python tests/netns/slow_eval.py LOG SLEEP_S``: reads the job JSON on stdin (worker/evaluators.py
``to_command_input``), appends ``start JOB_ID ATTEMPT T`` to LOG (so the test knows a job is in
flight on this host; T is ``time.monotonic()``, comparable across the test's processes on one
machine), sleeps SLEEP_S and prints ``{"score": S}`` with S a smooth function of the parameters.
"""

from __future__ import annotations

import json
import math
import sys
import time


def main() -> int:
    log, sleep_s = sys.argv[1], float(sys.argv[2])
    job = json.load(sys.stdin)
    with open(log, "a") as f:
        f.write(f"start {job['job_id']} {job['attempt_id']} {time.monotonic():.3f}\n")
    time.sleep(sleep_s)
    xs = list(job["params"].values())
    score = 50.0 + 40.0 * math.sin(sum(xs))
    print(json.dumps({"score": round(min(100.0, max(0.0, score)), 3)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
