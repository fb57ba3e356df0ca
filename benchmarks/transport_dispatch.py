"""Dispatch overhead with plain TCP vs TLS vs mutual TLS + access control, on loopback.

The real farm path: a router session with a :class:`coordinator.dispatch.Dispatcher`, and a
:class:`worker.node.WorkerNode` (2 slot processes, the instant ``trivial`` evaluator) whose
transport carries the security settings through the two-line merge proposed for
``shared/transport.py`` (docs/security.md). Jobs are submitted in bursts; the figures are the
throughput and the per-job latency (submit -> JobDone) of each setup, setups interleaved.

    nice -n 10 /tmp/venv/bin/python benchmarks/transport_dispatch.py [--jobs 200] [--rounds 3]
"""

from __future__ import annotations

import argparse
import queue
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coordinator.dispatch import DispatchConfig, Dispatcher, JobDone, JobSpec  # noqa: E402
from shared.evaluation import EvalRequest, SimSettings  # noqa: E402
from shared.security import (  # noqa: E402
    AccessControlSettings,
    SecurityConfig,
    TlsSettings,
    create_certificates,
    identity,
)
from shared.transport import open_session  # noqa: E402
from tests.security.zhelpers import free_port, secure_transport_class  # noqa: E402
from worker.node import WorkerConfig, WorkerNode  # noqa: E402

SecureTransportConfig: Any = secure_transport_class()


def setups(pki: Path) -> dict[str, tuple[str, SecurityConfig, SecurityConfig]]:
    ca, c, w = pki / "ca.pem", identity("coordinator"), identity("worker", "w1")
    srv = dict(root_ca=ca, cert=pki / f"{c}.pem", key=pki / f"{c}.key")
    cli = dict(root_ca=ca, cert=pki / f"{w}.pem", key=pki / f"{w}.key")
    acl = AccessControlSettings(workers=("w1",), operators=("alice",))
    return {
        "tcp": ("tcp", SecurityConfig(), SecurityConfig()),
        "tls": ("tls", SecurityConfig(tls=TlsSettings(**srv)), SecurityConfig(tls=TlsSettings(root_ca=ca))),
        "mtls+acl": ("tls", SecurityConfig(tls=TlsSettings(**srv, mtls=True), access_control=acl),
                     SecurityConfig(tls=TlsSettings(**cli, mtls=True))),
    }


def job(i: int, tag: str) -> JobSpec:
    params = {f"p{k}": round(0.1 * k + 0.001 * (i % 100), 6) for k in range(1, 10)}
    req = EvalRequest(object_name="box", params=params, seed=i, settings=SimSettings(time_limit_s=5.0))
    return JobSpec(job_id=f"{tag}/{i}", campaign_id="bench", run_id=tag, iteration=i, request=req, timeout_s=10.0)


class Setup:
    def __init__(self, name: str, proto: str, rsec: SecurityConfig, wsec: SecurityConfig, cache: Path) -> None:
        self.name = name
        ep = f"{proto}/127.0.0.1:{free_port()}"
        self.session = open_session(SecureTransportConfig.router(ep, security=rsec))
        self.dispatcher = Dispatcher(self.session, DispatchConfig())
        self.dispatcher.start()
        wt = SecureTransportConfig.client(ep, security=wsec)
        self.node = WorkerNode(WorkerConfig(transport=wt, slots=2, evaluator="trivial", worker_id="w1", cache_dir=cache))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.node.run, args=(self.stop,), daemon=True)
        self.thread.start()
        if not self.node.ready.wait(60):
            raise RuntimeError(f"{name}: worker not ready")
        end = time.monotonic() + 30
        while not self.dispatcher.workers():
            if time.monotonic() > end:
                raise RuntimeError(f"{name}: the worker never joined (denied?)")
            time.sleep(0.01)
        self.latencies: list[float] = []
        self.rates: list[float] = []
        self.n = 0

    def burst(self, n: int) -> None:
        sent: dict[str, float] = {}
        t0 = time.perf_counter()
        for _ in range(n):
            j = job(self.n, self.name)
            self.n += 1
            sent[j.job_id] = time.perf_counter()
            self.dispatcher.submit(j)
        done = 0
        while done < n:
            try:
                ev = self.dispatcher.events.get(timeout=30)
            except queue.Empty:
                raise RuntimeError(f"{self.name}: stalled after {done}/{n} jobs") from None
            if isinstance(ev, JobDone):
                self.latencies.append(time.perf_counter() - sent[ev.job_id])
                done += 1
        self.rates.append(n / (time.perf_counter() - t0))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(30)
        self.dispatcher.close()
        self.session.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=200, help="jobs per burst")
    ap.add_argument("--rounds", type=int, default=3, help="bursts per setup, setups interleaved")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        pki = Path(tmp) / "pki"
        create_certificates(pki, coordinator_hosts=["127.0.0.1"], workers=["w1"], operators=["alice"])
        running = {n: Setup(n, p, r, w, Path(tmp) / f"cache-{n}") for n, (p, r, w) in setups(pki).items()}
        try:
            for s in running.values():  # warm-up
                s.burst(20)
                s.latencies.clear()
                s.rates.clear()
            for _ in range(a.rounds):
                for s in running.values():
                    s.burst(a.jobs)
        finally:
            for s in running.values():
                s.close()
    base = statistics.median(running["tcp"].rates)
    print(f"dispatch on loopback: 1 worker x 2 slots, trivial evaluator, {a.rounds} bursts of {a.jobs} jobs per setup")
    print(f"{'setup':10} {'jobs/s':>8} {'x tcp':>6} {'latency med ms':>15} {'p99 ms':>8}")
    for s in running.values():
        lat = sorted(s.latencies)
        rate = statistics.median(s.rates)
        print(f"{s.name:10} {rate:8.1f} {rate / base:6.2f} {1e3 * statistics.median(lat):15.1f} "
              f"{1e3 * lat[int(0.99 * (len(lat) - 1))]:8.1f}")


if __name__ == "__main__":
    main()
