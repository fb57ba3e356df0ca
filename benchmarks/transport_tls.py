"""Get/reply round-trip latency on loopback: plain TCP vs TLS vs mutual TLS (+ access control).

A router (the coordinator) serves a queryable; a client (a worker/CLI) in the same process sends
``get`` requests one after the other and waits for each reply. Payloads: a 300-byte request and
a 2 KiB reply (about an EvalRequest / EvalOutcome). Also times opening a client session.

    nice -n 10 /tmp/venv/bin/python benchmarks/transport_tls.py [--n 2000]

Prints, per setup, the median and p99 round trip (ms) for small and large replies and the
session-open time; ratios are against plain TCP measured in the same run, with the setups
interleaved in rounds so that load from other processes hits them alike.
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


class Pair:
    """A router serving two control queryables (2 KiB and 256 KiB replies, like `farm status` and
    `farm query`) and an operator client connected to it."""

    SMALL, LARGE = "bofarm/v1/control/status", "bofarm/v1/control/query"  # operator-allowed keys

    def __init__(self, proto: str, rsec: SecurityConfig | None, csec: SecurityConfig | None) -> None:
        ep = f"{proto}/127.0.0.1:{free_port()}"
        self.router = open_router(ep, rsec)
        self.qs = [
            self.router.declare_queryable(self.SMALL, lambda q: q.reply(q.key_expr, b"r" * 2048)),
            self.router.declare_queryable(self.LARGE, lambda q: q.reply(q.key_expr, b"m" * 262144)),
        ]
        self.opens = []
        for _ in range(5):
            t = time.perf_counter()
            c = open_client(ep, csec)
            self.opens.append(time.perf_counter() - t)
            c.close()
        self.client = open_client(ep, csec)
        self.rtt: dict[str, list[float]] = {self.SMALL: [], self.LARGE: []}
        for _ in range(50):  # warm-up (and wait for the queryable declarations)
            self.once(self.SMALL, record=False)

    def once(self, key: str, record: bool = True) -> None:
        t = time.perf_counter()
        got = [r for r in self.client.get(key, payload=b"q" * 300, timeout=2.0) if r.ok]
        dt = time.perf_counter() - t
        if record:
            if len(got) != 1:
                raise RuntimeError(f"{key}: expected one reply, got {len(got)}")
            self.rtt[key].append(dt)

    def close(self) -> None:
        self.client.close()
        for q in self.qs:
            q.undeclare()
        self.router.close()


def stats(xs: list[float]) -> tuple[float, float]:
    xs = sorted(xs)
    return 1e3 * statistics.median(xs), 1e3 * xs[int(0.99 * (len(xs) - 1))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="small round trips per setup")
    ap.add_argument("--rounds", type=int, default=20, help="interleaved rounds (setups alternate, so load hits all alike)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        pki = Path(tmp)
        create_certificates(pki, coordinator_hosts=["127.0.0.1"], workers=["w1"], operators=["alice"])
        pairs = {name: Pair(proto, r, c) for name, (proto, r, c) in setups(pki).items()}
        try:
            per_round = max(1, a.n // a.rounds)
            for _ in range(a.rounds):
                for p in pairs.values():
                    for _ in range(per_round):
                        p.once(Pair.SMALL)
                    for _ in range(max(1, per_round // 20)):
                        p.once(Pair.LARGE)
        finally:
            for p in pairs.values():
                p.close()
    base_small = stats(pairs["tcp"].rtt[Pair.SMALL])[0]
    base_large = stats(pairs["tcp"].rtt[Pair.LARGE])[0]
    n_small, n_large = len(pairs["tcp"].rtt[Pair.SMALL]), len(pairs["tcp"].rtt[Pair.LARGE])
    print(f"get/reply round trip on loopback, setups interleaved over {a.rounds} rounds")
    print(f"small: 300 B request, 2 KiB reply, {n_small} each; large: 256 KiB reply, {n_large} each")
    print(f"{'setup':10} {'small med':>9} {'p99':>7} {'x tcp':>6} {'large med':>9} {'p99':>7} {'x tcp':>6} {'open ms':>8}")
    for name, p in pairs.items():
        sm, sp = stats(p.rtt[Pair.SMALL])
        lm, lp = stats(p.rtt[Pair.LARGE])
        print(f"{name:10} {sm:9.3f} {sp:7.3f} {sm / base_small:6.2f} {lm:9.3f} {lp:7.3f} {lm / base_large:6.2f} "
              f"{1e3 * statistics.median(p.opens):8.1f}")
    print("(times in ms)")


if __name__ == "__main__":
    main()
