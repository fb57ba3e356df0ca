"""Speed-up of 2 worker slots over 1 on real PyBullet simulations, through the farm.

    nice -n 10 /tmp/venv/bin/python benchmarks/dispatch_speedup.py [--jobs 8] [--attempts 2] [--instances 3]

The coordinator side is this process (router session + Dispatcher + AssetServer serving the
catalogue mesh); the workers are real ``farm worker --evaluator pybullet`` processes. It runs the
same ``--jobs`` evaluations (distinct seeds) first on 1 worker x 1 slot, then on 2 workers x 1
slot, and prints wall times and the ratio (target in issue 6: >= 1.8x on 2 idle cores). The
figure depends on the machine's load: it prints the load average with it.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from coordinator.assets import AssetServer  # noqa: E402
from coordinator.dispatch import DispatchConfig, Dispatcher, JobDone, JobSpec  # noqa: E402
from shared import catalogue  # noqa: E402
from shared.evaluation import EvalRequest, EvalStatus, SimSettings  # noqa: E402
from shared.transport import TransportConfig, free_tcp_endpoint, open_session  # noqa: E402
from worker.node import launch  # noqa: E402
from worker.sim import DEFAULT_POINT  # noqa: E402


def run(n_workers: int, args: argparse.Namespace, tag: str) -> float:
    name = catalogue.names()[0]
    spec = catalogue.get(name)
    ep = free_tcp_endpoint()
    session = open_session(TransportConfig.router(ep))
    server = AssetServer(session, lambda sha: catalogue.mesh_bytes(name) if sha == spec.mesh_sha256 else None)
    d = Dispatcher(session, DispatchConfig(max_attempts=1))
    d.start()
    procs = [
        launch(ep, 1, "pybullet", worker_id=f"{tag}{i}", cwd=ROOT, extra_args=("--cache-dir", f"/tmp/bofarm-speedup-{tag}{i}"),
               env={**os.environ, "PYTHONPATH": str(ROOT)})
        for i in range(n_workers)
    ]
    try:
        while d.free_slots() < n_workers:
            time.sleep(0.05)
        settings = SimSettings(attempts=args.attempts, n_instances=args.instances, time_limit_s=900)

        def submit(i: int, run: str) -> None:
            req = EvalRequest(object_name=name, object_hash=spec.mesh_sha256, params=dict(DEFAULT_POINT), seed=i, settings=settings)
            d.submit(JobSpec(f"{run}/{i}", "speedup", run, i, req, timeout_s=1000, obj=spec))

        # warm-up, untimed: one job per slot (imports pybullet in each slot process, fetches the mesh)
        for i in range(n_workers):
            submit(1000 + i, f"{tag}-warm")
        n = 0
        while n < n_workers:
            if isinstance(d.events.get(timeout=1200), JobDone):
                n += 1
        t0 = time.perf_counter()
        for i in range(args.jobs):
            submit(i, tag)
        n = 0
        while n < args.jobs:
            ev = d.events.get(timeout=1200)
            if isinstance(ev, JobDone):
                n += 1
                if ev.outcome.status is not EvalStatus.OK:
                    print("  not OK:", ev.outcome.failure_reason)
        return time.perf_counter() - t0
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)
        d.close()
        server.close()
        session.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", type=int, default=8)
    ap.add_argument("--attempts", type=int, default=2)
    ap.add_argument("--instances", type=int, default=3)
    args = ap.parse_args()
    print(f"bofarm speed-up benchmark — {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    t1 = run(1, args, "one")
    print(f"  1 worker  x 1 slot : {args.jobs} simulations in {t1:.1f} s")
    t2 = run(2, args, "two")
    print(f"  2 workers x 1 slot : {args.jobs} simulations in {t2:.1f} s")
    print(f"  speed-up: {t1 / t2:.2f}x (load average now {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
