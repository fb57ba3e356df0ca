"""bofarm's Zenoh farm beside Ray on the same machine, in the same run: start-up, per-task round
trip of a trivial task, throughput.

Ray is an optional benchmark dependency (``pip install -e '.[benchmarks]'``, ``ray==2.60.0``);
the farm itself never uses it. Run from the repository root (2 shared cores: use nice)::

    nice -n 10 /tmp/venv/bin/python benchmarks/ray_compare.py
    nice -n 10 /tmp/venv/bin/python benchmarks/ray_compare.py --jobs 3000 --latency-jobs 1000

What is compared (the same trivial work on both sides: ``worker.evaluators.trivial_score`` of a
9-parameter dict):

- **start-up**: bofarm = router session + Dispatcher + 3 ``farm worker`` processes (1 slot each)
  until the first job's result is back; Ray = ``ray.init`` (local cluster: GCS, raylet, workers)
  until the first remote task's result is back (``ray.init`` alone is printed too);
- **round trip**: one task at a time, submit -> result (bofarm: ``Dispatcher.submit`` ->
  ``JobDone``, ``dispatch_bench.py latency``; Ray: ``ray.get(f.remote(params))``), median and p99;
- **throughput**: ``--jobs`` tasks at once (bofarm: 3 workers x 2 slots; Ray: ``num_cpus=6`` so
  that 6 tasks run at a time, as on the farm's 6 slots), tasks/s.

The bofarm figures come from ``benchmarks/dispatch_bench.py``'s functions, unchanged.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import dispatch_bench as db  # noqa: E402
from worker.evaluators import trivial_score  # noqa: E402


def params(i: int) -> dict[str, float]:
    return {f"p{k}": 0.1 * k + 1e-4 * i for k in range(1, 10)}


def bench_ray(args: argparse.Namespace) -> dict[str, float]:
    try:
        import ray
    except ImportError:
        raise SystemExit("Ray is not installed: pip install 'ray==2.60.0' (the benchmarks extra)") from None
    t0 = time.perf_counter()
    ray.init(num_cpus=6, include_dashboard=False, object_store_memory=100 * 1024 * 1024,
             logging_level="ERROR", log_to_driver=False)
    t_init = time.perf_counter() - t0

    @ray.remote
    def evaluate(p: dict[str, float], seed: int) -> float:
        return trivial_score(p, seed)

    try:
        ray.get(evaluate.remote(params(0), 0))
        t_first = time.perf_counter() - t0
        for i in range(50):  # warm-up
            ray.get(evaluate.remote(params(i), i))
        rtt = []
        for i in range(args.latency_jobs):
            p = params(i)
            t1 = time.perf_counter()
            ray.get(evaluate.remote(p, i))
            rtt.append((time.perf_counter() - t1) * 1e3)
        best = 0.0
        for _ in range(args.rounds):
            ps = [params(i) for i in range(args.jobs)]
            t1 = time.perf_counter()
            ray.get([evaluate.remote(p, i) for i, p in enumerate(ps)])
            best = max(best, args.jobs / (time.perf_counter() - t1))
        res = {"init_s": t_init, "first_result_s": t_first, "rtt_median_ms": statistics.median(rtt),
               "rtt_p99_ms": db.pct(rtt, 99), "tasks_per_s": best}
    finally:
        ray.shutdown()
    return res


def bench_bofarm(args: argparse.Namespace) -> dict[str, float]:
    t0 = time.perf_counter()
    c = db.Coordinator()
    try:
        db.real_workers(c, 3, 1, settle_s=0.0)
        c.dispatcher.submit(db.spec(0, "first"))
        db.wait_done(c.dispatcher, 1)
        t_first = time.perf_counter() - t0
    finally:
        c.close()
    lat = db.bench_latency(args)
    tp = db.bench_throughput(args)
    return {"first_result_s": t_first, "rtt_median_ms": lat["rtt_median_ms"], "rtt_p99_ms": lat["rtt_p99_ms"],
            "overhead_median_ms": lat["overhead_median_ms"], "tasks_per_s": tp["jobs_per_s"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--latency-jobs", type=int, default=1000)
    ap.add_argument("--jobs", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--slots", type=int, default=2, help="slots per bofarm worker (throughput)")
    ap.add_argument("--only", choices=("bofarm", "ray"), default=None)
    args = ap.parse_args()
    print(f"bofarm vs Ray — {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start")
    b = bench_bofarm(args) if args.only != "ray" else None
    r = bench_ray(args) if args.only != "bofarm" else None
    print(f"\nsummary (load average {os.getloadavg()[0]:.1f} at the end)")
    print(f"  {'':34s} {'bofarm (Zenoh)':>16s} {'Ray 2.60':>12s}")
    def row(name: str, kb: str, kr: str, fmt: str) -> None:
        vb = fmt.format(b[kb]) if b and kb in b else "-"
        vr = fmt.format(r[kr]) if r and kr in r else "-"
        print(f"  {name:34s} {vb:>16s} {vr:>12s}")
    row("start-up to first result (s)", "first_result_s", "first_result_s", "{:.2f}")
    row("  ray.init alone (s)", "", "init_s", "{:.2f}")
    row("round trip, median (ms)", "rtt_median_ms", "rtt_median_ms", "{:.3f}")
    row("round trip, p99 (ms)", "rtt_p99_ms", "rtt_p99_ms", "{:.3f}")
    row("throughput, best round (tasks/s)", "tasks_per_s", "tasks_per_s", "{:.0f}")


if __name__ == "__main__":
    main()
