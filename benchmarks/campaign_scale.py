"""Submit and cancel of the largest allowed campaign (issue 17, finding 6): a real `farm
coordinator` process, no workers; prints the round-trip time of the submit and of the cancel,
then SIGKILLs the coordinator right after the cancel reply, restarts it on the same file and
prints what it holds (the cancel must be durable).

    python benchmarks/campaign_scale.py [--runs 10000]

Measured on the 2-core shared machine (2026-12-21, loaded by other sessions): 10,000 runs:
submit 2.3 s, cancel 2.0 s; before the fix cancelling 3,000 runs took 104 s in-process (a
write per run and an O(runs^2) scan), 10,000 about 1.8 h (issue 17).
"""

from __future__ import annotations

import argparse
import signal
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coordinator.campaign import MAX_RUNS, parse_campaign  # noqa: E402
from shared import catalogue  # noqa: E402
from shared.protocol_control import CancelRequest, ControlClient, StatusRequest, SubmitRequest  # noqa: E402
from tests.security.attack import coordinator_process  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=MAX_RUNS, help="runs of the campaign (multiple of 10)")
    args = ap.parse_args()
    objs = catalogue.names()[:10]
    text = (f"name: scale\nobjects: [{', '.join(objs)}]\nruns: {args.runs // 10}\n"
            "budget: {n_init: 2, n_infill: 0, n_final: 1}\n")
    n = parse_campaign(text).n_runs
    tmp = Path(tempfile.mkdtemp(prefix="campaign-scale-"))
    db = tmp / "farm.duckdb"
    with coordinator_process(tmp, db=db) as (ep, p, _log), ControlClient(ep, timeout_s=600) as c:
        t0 = time.monotonic()
        rep = c.request(SubmitRequest(text=text))
        t_submit = time.monotonic() - t0
        time.sleep(2.0)
        t0 = time.monotonic()
        can = c.request(CancelRequest(campaign_id=rep.campaign_id))
        t_cancel = time.monotonic() - t0
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    print(f"runs {n}: submit {t_submit:.2f} s, cancel {t_cancel:.2f} s ({can.cancelled_runs} runs cancelled)")
    with coordinator_process(tmp, db=db) as (ep, _p, _log), ControlClient(ep, timeout_s=60) as c:
        info = c.request(StatusRequest(campaign_id=rep.campaign_id)).campaigns[0]
    print(f"after SIGKILL + restart: state {info.state}, {info.n_done}/{info.n_runs} runs finished")


if __name__ == "__main__":
    main()
