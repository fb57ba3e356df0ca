"""Get/reply round-trip latency on loopback: plain TCP vs TLS vs mutual TLS (+ access control).

A router (the coordinator) serves a queryable; a client (a worker/CLI) in the same process sends
``get`` requests one after the other and waits for each reply. Payloads: a 300-byte request and
a 2 KiB reply (about an EvalRequest / EvalOutcome). Also times opening a client session.

    nice -n 10 /tmp/venv/bin/python benchmarks/transport_tls.py [--n 2000]

Prints, per setup, the median and p99 round trip (ms) and the session-open time; ratios are
against plain TCP measured in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared.security import (  # noqa: E402
    AccessControlSettings,
    SecurityConfig,
    TlsSettings,
    create_certificates,
    identity,
)
from tests.security.zhelpers import free_port, open_client, open_router  # noqa: E402


def setups(pki: Path) -> dict[str, tuple[str, SecurityConfig | None, SecurityConfig | None]]:
    ca, c, w = pki / "ca.pem", identity("coordinator"), identity("operator", "alice")
    srv = dict(root_ca=ca, cert=pki / f"{c}.pem", key=pki / f"{c}.key")
    cli = dict(root_ca=ca, cert=pki / f"{w}.pem", key=pki / f"{w}.key")
    acl = AccessControlSettings(workers=("w1",), operators=("alice",))
    return {
        "tcp": ("tcp", None, None),
        "tls": ("tls", SecurityConfig(tls=TlsSettings(**srv)), SecurityConfig(tls=TlsSettings(root_ca=ca))),
        "mtls": ("tls", SecurityConfig(tls=TlsSettings(**srv, mtls=True)), SecurityConfig(tls=TlsSettings(**cli, mtls=True))),
        "mtls+acl": ("tls", SecurityConfig(tls=TlsSettings(**srv, mtls=True), access_control=acl),
                     SecurityConfig(tls=TlsSettings(**cli, mtls=True))),
    }


def bench(proto: str, rsec: SecurityConfig | None, csec: SecurityConfig | None, n: int) -> dict[str, float]:
    ep = f"{proto}/127.0.0.1:{free_port()}"
    key = "bofarm/v1/control/status"
    reply = b"r" * 2048
    router = open_router(ep, rsec)
    q = router.declare_queryable(key, lambda query: query.reply(query.key_expr, reply))
    try:
        opens = []
        for _ in range(5):
            t = time.perf_counter()
            c = open_client(ep, csec)
            opens.append(time.perf_counter() - t)
            c.close()
        client = open_client(ep, csec)
        try:
            req = b"q" * 300
            for _ in range(50):  # warm-up (and wait for the queryable declaration)
                list(client.get(key, payload=req, timeout=2.0))
            rtt = []
            for _ in range(n):
                t = time.perf_counter()
                got = [r for r in client.get(key, payload=req, timeout=2.0) if r.ok]
                rtt.append(time.perf_counter() - t)
                if len(got) != 1:
                    raise RuntimeError(f"{proto}: expected one reply, got {len(got)}")
        finally:
            client.close()
    finally:
        q.undeclare()
        router.close()
    rtt.sort()
    return {
        "median_ms": 1e3 * statistics.median(rtt),
        "p99_ms": 1e3 * rtt[int(0.99 * (len(rtt) - 1))],
        "open_ms": 1e3 * statistics.median(opens),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="round trips per setup")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        pki = Path(tmp)
        create_certificates(pki, coordinator_hosts=["127.0.0.1"], workers=["w1"], operators=["alice"])
        results = {name: bench(proto, r, c, a.n) for name, (proto, r, c) in setups(pki).items()}
    base = results["tcp"]
    print(f"get/reply round trip on loopback, {a.n} requests each (300 B request, 2 KiB reply)")
    print(f"{'setup':10} {'median ms':>10} {'p99 ms':>8} {'x tcp':>6} {'open ms':>8}")
    for name, r in results.items():
        print(f"{name:10} {r['median_ms']:10.3f} {r['p99_ms']:8.3f} {r['median_ms'] / base['median_ms']:6.2f} {r['open_ms']:8.1f}")


if __name__ == "__main__":
    main()
