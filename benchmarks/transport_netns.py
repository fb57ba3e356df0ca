"""Silent-host detection and reconnection times across network namespaces (needs root).

A coordinator-like router (mutual TLS + the farm's access control) in one namespace, a
worker-like client in another (tests/netns: NetLab + zproc). Per lease value, repeated cycles:
cut the worker's link silently -> time until the router drops its liveliness token; restore ->
time until the token is back; kill and restart the router -> time from the new router being
ready until the worker's token is back (connect retry 0.5 s).

    nice -n 10 /tmp/venv/bin/python benchmarks/transport_netns.py --leases 3,5,10 --cycles 5
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shared import keys  # noqa: E402
from shared.security import create_certificates  # noqa: E402
from tests.netns.netlab import NetLab, unavailable_reason  # noqa: E402


def spawn(lab: NetLab, host, role: str, pki: Path, lease: float, *extra: str):  # type: ignore[no-untyped-def]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return lab.spawn(host, [sys.executable, "-m", "tests.netns.zproc", role, "--pki", str(pki), "--lease", str(lease), *extra],
                     name=role, env=env, cwd=ROOT)


def measure(lease: float, cycles: int, pki: Path) -> dict[str, list[float]]:
    tok = keys.worker_liveliness("w1", 1)
    is_tok = lambda kind: (lambda e: e.get("ev") == "token" and e.get("key") == tok and e.get("kind") == kind)  # noqa: E731
    out: dict[str, list[float]] = {"detect": [], "relink": [], "restart": []}
    lab = NetLab()
    try:
        coord, wk = lab.add_host("coord"), lab.add_host("w1")
        ep = f"tls/{coord.addr}:7447"
        router = spawn(lab, coord, "router", pki, lease, "--listen", ep)
        if not router.wait_for(lambda e: e.get("ev") == "ready", 30):
            raise RuntimeError(router.diagnostics())
        client = spawn(lab, wk, "client", pki, lease, "--connect", ep, "--worker", "w1")
        if not router.wait_for(is_tok("PUT"), 30):
            raise RuntimeError(router.diagnostics() + client.diagnostics())
        for _ in range(cycles):
            time.sleep(0.5)
            t = time.monotonic()
            lab.cut(wk)
            ev = router.wait_for(is_tok("DELETE"), lease + 10)
            if ev is None:
                raise RuntimeError("no detection\n" + router.diagnostics())
            out["detect"].append(ev["t"] - t)
            time.sleep(1.0)
            t = time.monotonic()
            lab.restore(wk)
            ev = router.wait_for(is_tok("PUT"), 30)
            if ev is None:
                raise RuntimeError("no reconnection\n" + router.diagnostics() + client.diagnostics())
            out["relink"].append(ev["t"] - t)
        for _ in range(cycles):
            router.stop()
            router = spawn(lab, coord, "router", pki, lease, "--listen", ep)
            ready = router.wait_for(lambda e: e.get("ev") == "ready", 30)
            ev = router.wait_for(is_tok("PUT"), 30) if ready else None
            if ready is None or ev is None:
                raise RuntimeError("no rejoin\n" + router.diagnostics() + client.diagnostics())
            out["restart"].append(ev["t"] - ready["t"])
    finally:
        lab.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--leases", default="3,5,10", help="lease values in seconds, comma separated")
    ap.add_argument("--cycles", type=int, default=5)
    a = ap.parse_args()
    reason = unavailable_reason()
    if reason:
        print(f"skipped: {reason}")
        return
    with tempfile.TemporaryDirectory() as tmp:
        pki = Path(tmp)
        create_certificates(pki, coordinator_hosts=["10.213.0.1"], workers=["w1"], operators=["alice"])
        print(f"netns, mutual TLS + access control, connect retry 0.5 s, {a.cycles} cycles per lease (seconds: min / median / max)")
        print(f"{'lease s':>7}  {'silent host detected':>22}  {'reconnect after link up':>24}  {'rejoin after restart':>21}")
        for lease in (float(x) for x in a.leases.split(",")):
            r = measure(lease, a.cycles, pki)
            f = lambda xs: f"{min(xs):.2f} / {statistics.median(xs):.2f} / {max(xs):.2f}"  # noqa: E731
            print(f"{lease:7g}  {f(r['detect']):>22}  {f(r['relink']):>24}  {f(r['restart']):>21}")


if __name__ == "__main__":
    main()
