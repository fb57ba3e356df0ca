"""The farm's dispatcher or worker node in a network namespace, over mutual TLS + access control.

``python -m tests.netns.farmproc coordinator --listen tls/10.213.0.1:7447 --pki DIR --jobs N``
runs a router session with a real :class:`coordinator.dispatch.Dispatcher`; it prints every
dispatcher event as one JSON line and submits N jobs when it reads ``go`` on stdin.
``... worker --connect ... --pki DIR --worker w1`` runs a real :class:`worker.node.WorkerNode`
(one slot, the ``trivial:SLEEP`` evaluator). Security reaches the farm's transport through the
two-line merge proposed for shared/transport.py (``tests.security.zhelpers``). Times are
``time.monotonic()``. Stand-in for ``farm coordinator`` / ``farm worker --security`` until they
exist (issue 8's campaign test then replaces the dispatcher by the coordinator service).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import queue
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from shared.security import AccessControlSettings, SecurityConfig, TlsSettings, identity
from tests.security.zhelpers import secure_transport_class


def emit(**ev: Any) -> None:
    ev["t"] = time.monotonic()
    sys.stdout.write(json.dumps(ev, default=str) + "\n")
    sys.stdout.flush()


def coordinator(a: argparse.Namespace, stc: Any) -> None:
    from coordinator.dispatch import DispatchConfig, Dispatcher, JobSpec
    from shared.evaluation import EvalRequest, SimSettings
    from shared.transport import open_session

    me = identity("coordinator")
    sec = SecurityConfig(
        tls=TlsSettings(root_ca=a.pki / "ca.pem", cert=a.pki / f"{me}.pem", key=a.pki / f"{me}.key", mtls=True),
        access_control=AccessControlSettings(workers=tuple(a.workers.split(",")), operators=("alice",)),
    )
    session = open_session(stc.router(a.listen, security=sec, lease_s=a.lease))
    disp = Dispatcher(session, DispatchConfig(max_attempts=3, late_reply_grace_s=2.0))
    disp.start()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    def pump() -> None:
        while not stop.is_set():
            try:
                ev = disp.events.get(timeout=0.2)
            except queue.Empty:
                continue
            d = {k: v for k, v in dataclasses.asdict(ev).items() if k != "outcome"}
            if hasattr(ev, "outcome"):
                d["score"] = ev.outcome.score
            emit(ev=type(ev).__name__, **d)

    threading.Thread(target=pump, daemon=True).start()

    def commands() -> None:
        for line in sys.stdin:
            if line.strip() == "go":
                for i in range(a.jobs):
                    params = {f"p{k}": round(0.1 * k + 0.01 * i, 6) for k in range(1, 10)}
                    req = EvalRequest(object_name="box", params=params, seed=i, settings=SimSettings(time_limit_s=10.0))
                    disp.submit(JobSpec(job_id=f"r/{i}", campaign_id="c", run_id="r", iteration=i, request=req, timeout_s=20.0))
                emit(ev="submitted", n=a.jobs)
        stop.set()

    threading.Thread(target=commands, daemon=True).start()
    emit(ev="ready", role="coordinator")
    try:
        while not stop.wait(0.2):
            pass
    finally:
        disp.close()
        session.close()


def worker(a: argparse.Namespace, stc: Any) -> None:
    from worker.node import WorkerConfig, WorkerNode, install_signal_handlers

    me = identity("worker", a.worker)
    sec = SecurityConfig(tls=TlsSettings(root_ca=a.pki / "ca.pem", cert=a.pki / f"{me}.pem", key=a.pki / f"{me}.key", mtls=True))
    transport = stc.client(a.connect, security=sec, lease_s=a.lease, connect_timeout_s=30.0)
    node = WorkerNode(WorkerConfig(transport=transport, slots=1, evaluator=a.evaluator, worker_id=a.worker,
                                   cache_dir=a.cache, drain_s=0.0))
    install_signal_handlers(node)
    threading.Thread(target=lambda: (node.ready.wait(), emit(ev="ready", role="worker", worker=a.worker)), daemon=True).start()
    node.run()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=["coordinator", "worker"])
    ap.add_argument("--listen", default="")
    ap.add_argument("--connect", default="")
    ap.add_argument("--pki", type=Path, required=True)
    ap.add_argument("--workers", default="w1,w2")
    ap.add_argument("--worker", default="w1")
    ap.add_argument("--jobs", type=int, default=6)
    ap.add_argument("--evaluator", default="trivial:1.5")
    ap.add_argument("--lease", type=float, default=3.0)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/bofarm-netns-cache"))
    a = ap.parse_args(argv)
    stc = secure_transport_class()
    if a.role == "coordinator":
        coordinator(a, stc)
    else:
        worker(a, stc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
