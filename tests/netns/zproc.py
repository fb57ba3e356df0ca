"""A Zenoh router or client for netns tests; prints one JSON event per line on stdout.

``python -m tests.netns.zproc router --listen tls/10.213.0.1:7447 --pki DIR`` runs the
coordinator side (mTLS + the farm's access control, as in production) and reports the workers'
liveliness tokens appearing and disappearing; ``... client --connect ... --pki DIR --worker w1``
runs a worker-like client that declares its liveliness token and reports the coordinator's.
Times are ``time.monotonic()`` (one clock for every namespace of the machine).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path

from shared import keys
from shared.security import DEFAULT_KEYS, AccessControlSettings, SecurityConfig, TlsSettings, identity
from tests.security.zhelpers import zenoh_config


def emit(**ev: object) -> None:
    ev["t"] = time.monotonic()
    sys.stdout.write(json.dumps(ev) + "\n")
    sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=["router", "client"])
    ap.add_argument("--listen", default="")
    ap.add_argument("--connect", default="")
    ap.add_argument("--pki", type=Path, required=True)
    ap.add_argument("--worker", default="w1")
    ap.add_argument("--workers", default="w1,w2")
    ap.add_argument("--lease", type=float, default=3.0)
    ap.add_argument("--retry", type=float, default=0.5)
    a = ap.parse_args(argv)

    import zenoh

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    ca = a.pki / "ca.pem"
    if a.role == "router":
        me = identity("coordinator")
        sec = SecurityConfig(
            tls=TlsSettings(root_ca=ca, cert=a.pki / f"{me}.pem", key=a.pki / f"{me}.key", mtls=True),
            access_control=AccessControlSettings(workers=tuple(a.workers.split(",")), operators=("alice",)),
        )
        conf = zenoh_config("router", [a.listen], (), sec, lease_s=a.lease, retry_s=a.retry)
    else:
        me = identity("worker", a.worker)
        sec = SecurityConfig(tls=TlsSettings(root_ca=ca, cert=a.pki / f"{me}.pem", key=a.pki / f"{me}.key", mtls=True))
        conf = zenoh_config("client", (), [a.connect], sec, lease_s=a.lease, retry_s=a.retry, connect_timeout_s=30)
    session = zenoh.open(conf)
    keep: list[object] = []
    if a.role == "router":
        keep.append(session.liveliness().declare_token(DEFAULT_KEYS.coordinator_liveliness))
        keep.append(session.liveliness().declare_subscriber(
            keys.LIVELINESS_WORKERS,
            lambda s: emit(ev="token", key=str(s.key_expr), kind=str(s.kind).rsplit(".", 1)[-1]), history=True))
    else:
        keep.append(session.liveliness().declare_token(keys.worker_liveliness(a.worker, 1)))
        keep.append(session.liveliness().declare_subscriber(
            DEFAULT_KEYS.coordinator_liveliness,
            lambda s: emit(ev="coordinator", kind=str(s.kind).rsplit(".", 1)[-1]), history=True))
    emit(ev="ready", role=a.role, identity=me)
    try:
        while not stop.wait(0.2):
            pass
    finally:
        for k in keep:
            k.undeclare()  # type: ignore[attr-defined]
        session.close()
        emit(ev="closed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
