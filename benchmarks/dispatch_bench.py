"""Dispatch benchmarks: per-job overhead, throughput, and coordinator capacity.

Run from the repository root (2 shared cores: use nice)::

    nice -n 10 /tmp/venv/bin/python benchmarks/dispatch_bench.py            # all three
    nice -n 10 /tmp/venv/bin/python benchmarks/dispatch_bench.py latency throughput
    nice -n 10 /tmp/venv/bin/python benchmarks/dispatch_bench.py capacity --jobs 2000 --slots-per-worker 30

The coordinator side is this process: a Zenoh router session owning a real
:class:`coordinator.dispatch.Dispatcher` (as the coordinator service does).

- ``floor``: a raw Zenoh get answered inline by another Python process (no bofarm code): the
  transport's own round trip on this machine, for comparison.
- ``ladder``: where the time between ``floor`` and ``latency`` goes. The same raw get, carrying
  a real ``Job``, answered by an echo process in three ways, interleaved over ``--rounds``:
  ``raw`` (a fixed reply: the floor), ``work`` (what a slot does per job, on Zenoh's callback
  thread: decode and validate the Job, ``run_evaluation`` of the trivial evaluator, encode the
  result) and ``work+handoff`` (the same on the main thread after a queue hand-off, as a slot
  does). The coordinator side decodes nothing: the rest of ``latency`` is the dispatcher's.
- ``latency``: 3 real ``farm worker`` processes (trivial evaluator, no sleep); one job at a
  time; round trip submit -> JobDone, and the dispatch overhead = round trip - the evaluation's
  own wall time (reported by the slot process). Median and p99. (The ``JobSpec`` is built
  before the clock starts.)
- ``throughput``: the same 3 workers (``--slots`` each), ``--jobs`` submitted at once; jobs/s,
  and CPU milliseconds per job in the coordinator and in the workers (parents + slot processes).
  (The ``JobSpec`` s are built before the clock starts; the coordinator's CPU includes this
  benchmark's own event loop.)
- ``failover``: SIGKILL of a worker -> ``WorkerLost`` latency; coordinator router closed and
  reopened on the same endpoint -> the worker's slots are back (connect retry 0.5 s).
- ``capacity``: ``--jobs`` (>= 1000) jobs of distinct runs queued at once onto >= 100 slots
  served by *synthetic* worker processes (one Zenoh session each, replying after ``--eval-ms``
  from a timer thread instead of running slot processes — a 100-process worker fleet does not
  fit on 2 cores; the coordinator sees exactly the same protocol). Reports completion, FIFO
  fairness (no starvation), latency percentiles, slot utilisation and coordinator memory.
"""

from __future__ import annotations

import argparse
import heapq
import os
import queue
import resource
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from coordinator.dispatch import DispatchConfig, Dispatcher, JobDone, JobSpec, WorkerJoined  # noqa: E402
from shared import keys  # noqa: E402
from shared.evaluation import EvalOutcome, EvalRequest, EvalStatus, SimSettings  # noqa: E402
from shared.protocol import Job, JobResult, decode_as  # noqa: E402
from shared.transport import TransportConfig, free_tcp_endpoint, open_session  # noqa: E402
from worker.evaluators import trivial_score  # noqa: E402
from worker.node import launch  # noqa: E402

SETTINGS = SimSettings(time_limit_s=5.0)


def spec(i: int, run: str = "r") -> JobSpec:
    params = {f"p{k}": 0.1 * k + 1e-4 * i for k in range(1, 10)}
    req = EvalRequest(object_name="box", params=params, seed=i, settings=SETTINGS)
    return JobSpec(job_id=f"{run}/{i}", campaign_id="bench", run_id=run, iteration=i, request=req, timeout_s=10.0)


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


def cpu_of_tree(pid: int) -> float:
    """CPU seconds (user+sys) of a process and its direct children (the slot processes)."""
    tick = os.sysconf("SC_CLK_TCK")
    pids = [pid]
    try:
        for t in os.listdir(f"/proc/{pid}/task"):
            pids += [int(x) for x in open(f"/proc/{pid}/task/{t}/children").read().split()]
    except OSError:
        pass
    total = 0.0
    for p in pids:
        try:
            f = open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()
            total += (int(f[11]) + int(f[12])) / tick
        except OSError:
            pass
    return total


def self_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def rss_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class Coordinator:
    def __init__(self) -> None:
        self.endpoint = free_tcp_endpoint()
        self.session = open_session(TransportConfig.router(self.endpoint))
        self.dispatcher = Dispatcher(self.session, DispatchConfig(late_reply_grace_s=5.0))
        self.dispatcher.start()
        self.procs: list[subprocess.Popen[bytes]] = []

    def wait_slots(self, n: int, timeout: float = 120) -> None:
        end = time.monotonic() + timeout
        while self.dispatcher.free_slots() < n:
            if time.monotonic() > end:
                raise SystemExit(f"only {self.dispatcher.free_slots()} of {n} slots joined")
            time.sleep(0.05)
        while True:  # drop the join events
            try:
                self.dispatcher.events.get_nowait()
            except queue.Empty:
                break

    def close(self) -> None:
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        self.dispatcher.close()
        self.session.close()


def wait_done(d: Dispatcher, n: int, timeout: float = 300) -> list[tuple[float, JobDone]]:
    out = []
    end = time.monotonic() + timeout
    while len(out) < n:
        ev = d.events.get(timeout=max(0.1, end - time.monotonic()))
        if isinstance(ev, JobDone):
            out.append((time.perf_counter(), ev))
        elif not isinstance(ev, WorkerJoined):
            print("  event:", ev)
    return out


# --- latency and throughput with real worker processes ----------------------------------------------
#: ``ZENOH_RUNTIME`` of the worker processes (``--worker-zenoh-runtime``); None: as this process
WORKER_RUNTIME: str | None = None


def real_workers(c: Coordinator, n: int, slots: int, settle_s: float = 1.0) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    if WORKER_RUNTIME is not None:
        env["ZENOH_RUNTIME"] = WORKER_RUNTIME
    for i in range(n):
        c.procs.append(
            launch(c.endpoint, slots, "trivial", worker_id=f"bench{i}", cwd=ROOT,
                   extra_args=("--cache-dir", "/tmp/bofarm-bench-cache"), env=env)
        )
    c.wait_slots(n * slots)
    time.sleep(settle_s)


def bench_latency(args: argparse.Namespace) -> dict[str, float]:
    c = Coordinator()
    try:
        real_workers(c, args.latency_workers, 1)
        d = c.dispatcher
        for i in range(50):  # warm-up
            d.submit(spec(i, "warm"))
            wait_done(d, 1)
        rtt, over = [], []
        for i in range(args.latency_jobs):
            job = spec(i, "lat")  # built before the clock starts: not dispatch overhead
            t0 = time.perf_counter()
            d.submit(job)
            (t1, ev), = wait_done(d, 1)
            rtt.append((t1 - t0) * 1e3)
            over.append((t1 - t0 - ev.outcome.wall_s) * 1e3)
        res = {
            "rtt_median_ms": statistics.median(rtt), "rtt_p99_ms": pct(rtt, 99),
            "overhead_median_ms": statistics.median(over), "overhead_p99_ms": pct(over, 99),
        }
        print(f"latency  ({args.latency_jobs} sequential jobs, {args.latency_workers} workers x 1 slot, trivial evaluator)")
        print(f"  round trip submit->JobDone : median {res['rtt_median_ms']:.3f} ms   p99 {res['rtt_p99_ms']:.3f} ms")
        print(f"  dispatch overhead (- eval) : median {res['overhead_median_ms']:.3f} ms   p99 {res['overhead_p99_ms']:.3f} ms")
        return res
    finally:
        c.close()


def bench_throughput(args: argparse.Namespace) -> dict[str, float]:
    c = Coordinator()
    try:
        real_workers(c, 3, args.slots)
        d = c.dispatcher
        for i in range(200):
            d.submit(spec(i, "warm"))
        wait_done(d, 200)
        best: dict[str, float] = {}
        for rnd in range(args.rounds):
            jobs = [spec(i, f"tp{rnd}") for i in range(args.jobs)]  # built before the clock starts
            c0, w0 = self_cpu(), sum(cpu_of_tree(p.pid) for p in c.procs)
            t0 = time.perf_counter()
            for job in jobs:
                d.submit(job)
            done = wait_done(d, args.jobs)
            dt = done[-1][0] - t0
            c1, w1 = self_cpu(), sum(cpu_of_tree(p.pid) for p in c.procs)
            r = {
                "jobs_per_s": args.jobs / dt,
                "coord_cpu_ms_per_job": (c1 - c0) / args.jobs * 1e3,
                "worker_cpu_ms_per_job": (w1 - w0) / args.jobs * 1e3,
            }
            print(
                f"throughput round {rnd}: {args.jobs} jobs, 3 workers x {args.slots} slots: {r['jobs_per_s']:.0f} jobs/s "
                f"(coordinator {r['coord_cpu_ms_per_job']:.2f} ms CPU/job, workers {r['worker_cpu_ms_per_job']:.2f} ms CPU/job)"
            )
            if r["jobs_per_s"] > best.get("jobs_per_s", 0):
                best = r
        return best
    finally:
        c.close()


# --- the transport floor ------------------------------------------------------------------------
def echo_server(endpoint: str, mode: str = "raw") -> None:
    """A Zenoh client answering gets on bench/echo: ``raw`` replies a fixed payload inline (no
    bofarm code at all); ``work`` does a slot's per-job work inline, ``work+handoff`` on the
    main thread after a queue hand-off (see ``ladder``)."""
    import zenoh

    from worker.evaluators import EvalContext, load_evaluator, run_evaluation
    from worker.node import done_result_bytes

    session = open_session(TransportConfig.client(endpoint))
    evaluator = load_evaluator("trivial")
    handoff: queue.SimpleQueue[Any] = queue.SimpleQueue()

    def work(q: Any) -> None:
        job = decode_as(q.payload.to_bytes(), Job)
        ctx = EvalContext(request=job.request, obj=job.obj, mesh_file=None, time_limit_s=job.request.settings.time_limit_s,
                          job_id=job.job_id, attempt_id=job.attempt_id)
        out = run_evaluation(evaluator, ctx)
        q.reply(q.key_expr, done_result_bytes(job, "echo", 0, out.model_dump_json().encode()))
        q.drop()

    def on_query(q: Any) -> None:
        if mode == "raw":
            q.reply(q.key_expr, b"x" * 300)
            q.drop()
        elif mode == "work":
            work(q)
        else:
            handoff.put(q)

    qbl = session.declare_queryable("bench/echo", zenoh.handlers.Callback(on_query, indirect=False))
    try:
        if mode == "work+handoff":
            threading.Thread(target=lambda: (sys.stdin.read(), handoff.put(None)), daemon=True).start()
            while (q := handoff.get()) is not None:
                work(q)
        else:
            sys.stdin.read()
    finally:
        qbl.undeclare()
        session.close()


def bench_ladder(args: argparse.Namespace) -> dict[str, list[float]]:
    """Raw get round trips with a real Job payload to the three echo modes, interleaved."""
    import zenoh

    sp = spec(1, "ladder")
    payload = Job(campaign_id=sp.campaign_id, run_id=sp.run_id, iteration=sp.iteration, job_id=sp.job_id, attempt_id=1,
                  request=sp.request, obj=sp.obj, deadline_s=sp.timeout_s).encode()
    modes = ("raw", "work", "work+handoff")
    res: dict[str, list[float]] = {m: [] for m in modes}
    n = max(200, args.latency_jobs // 2)
    for _ in range(args.rounds):
        for mode in modes:
            ep = free_tcp_endpoint()
            s = open_session(TransportConfig.router(ep))
            p = subprocess.Popen([sys.executable, __file__, "--echo-server", ep, mode], stdin=subprocess.PIPE, cwd=ROOT)
            try:
                time.sleep(2.0)
                got: queue.SimpleQueue[bytes] = queue.SimpleQueue()
                rtt = []
                for i in range(n + 50):
                    t0 = time.perf_counter()
                    s.get("bench/echo", zenoh.handlers.Callback(lambda r: got.put(r.ok.payload.to_bytes()), indirect=False),
                          payload=payload, timeout=5, consolidation=zenoh.ConsolidationMode.NONE)
                    got.get(timeout=5)
                    if i >= 50:
                        rtt.append((time.perf_counter() - t0) * 1e3)
                res[mode].append(statistics.median(rtt))
            finally:
                if p.stdin:
                    p.stdin.close()
                p.wait(timeout=10)
                s.close()
    print(f"ladder   (raw get with a {len(payload)}-byte Job, {n} gets x {args.rounds} rounds, interleaved; median per round, ms)")
    for mode in modes:
        print(f"  {mode:<13}: {'  '.join(f'{x:.3f}' for x in res[mode])}   median of rounds {statistics.median(res[mode]):.3f}")
    return res


def bench_floor(args: argparse.Namespace) -> dict[str, float]:
    """Raw Zenoh get round trip between two Python processes (what any get-based design pays)."""
    import zenoh

    ep = free_tcp_endpoint()
    s = open_session(TransportConfig.router(ep))
    p = subprocess.Popen([sys.executable, __file__, "--echo-server", ep], stdin=subprocess.PIPE, cwd=ROOT)
    try:
        time.sleep(2.0)
        rtt = []
        for i in range(args.latency_jobs + 50):
            ev = threading.Event()
            t0 = time.perf_counter()
            s.get("bench/echo", zenoh.handlers.Callback(lambda r: None, ev.set, indirect=False), payload=b"y" * 700, timeout=5)
            ev.wait()
            if i >= 50:
                rtt.append((time.perf_counter() - t0) * 1e3)
        res = {"floor_median_ms": statistics.median(rtt), "floor_p99_ms": pct(rtt, 99)}
        print(f"floor    (raw Zenoh get -> inline reply, 2 Python processes, {args.latency_jobs} gets)")
        print(f"  round trip: median {res['floor_median_ms']:.3f} ms   p99 {res['floor_p99_ms']:.3f} ms")
        return res
    finally:
        if p.stdin:
            p.stdin.close()
        p.wait(timeout=10)
        s.close()


# --- failure detection --------------------------------------------------------------------------
def bench_failover(args: argparse.Namespace) -> dict[str, float]:
    """SIGKILL -> WorkerLost latency, and coordinator restart -> worker rejoin time."""
    import signal

    from coordinator.dispatch import WorkerLost

    kill_ms, rejoin_ms = [], []
    for trial in range(args.trials):
        c = Coordinator()
        try:
            real_workers(c, 1, 1)
            t0 = time.perf_counter()
            c.procs[0].send_signal(signal.SIGKILL)
            while True:
                ev = c.dispatcher.events.get(timeout=30)
                if isinstance(ev, WorkerLost):
                    kill_ms.append((time.perf_counter() - t0) * 1e3)
                    break
            c.procs = []
            # restart: a worker connected to a coordinator that goes away and comes back
            real_workers(c, 1, 1)
            c.dispatcher.close()
            c.session.close()
            time.sleep(0.3)
            t0 = time.perf_counter()
            c.session = open_session(TransportConfig.router(c.endpoint))
            c.dispatcher = Dispatcher(c.session, DispatchConfig())
            c.dispatcher.start()
            while c.dispatcher.free_slots() < 1:
                time.sleep(0.002)
            rejoin_ms.append((time.perf_counter() - t0) * 1e3)
        finally:
            c.close()
    res = {"kill_detect_median_ms": statistics.median(kill_ms), "kill_detect_max_ms": max(kill_ms),
           "rejoin_median_ms": statistics.median(rejoin_ms), "rejoin_max_ms": max(rejoin_ms)}
    print(f"failover ({args.trials} trials)")
    print(f"  SIGKILL -> WorkerLost         : median {res['kill_detect_median_ms']:.1f} ms, max {res['kill_detect_max_ms']:.1f} ms")
    print(f"  coordinator restart -> rejoin : median {res['rejoin_median_ms']:.0f} ms, max {res['rejoin_max_ms']:.0f} ms")
    return res


# --- capacity with synthetic workers ---------------------------------------------------------
def synthetic_worker(endpoint: str, worker_id: str, slots: int, eval_ms: float) -> None:
    """A worker process without slot processes: replies after eval_ms from one timer thread."""
    session = open_session(TransportConfig.client(endpoint))
    timers: list[tuple[float, int, Any, bytes]] = []
    cv = threading.Condition()
    seq = [0]

    def on_query(query: Any) -> None:
        job = decode_as(query.payload.to_bytes(), Job)
        _, slot = keys.parse_slot_job(str(query.key_expr))
        res = JobResult(
            campaign_id=job.campaign_id, run_id=job.run_id, iteration=job.iteration, job_id=job.job_id,
            attempt_id=job.attempt_id, worker_id=worker_id, slot=slot, params=job.request.params,
            outcome=EvalOutcome(status=EvalStatus.OK, score=trivial_score(job.request.params, job.request.seed),
                                wall_s=eval_ms / 1e3, evaluator="synthetic"),
        ).encode()
        with cv:
            seq[0] += 1
            heapq.heappush(timers, (time.monotonic() + eval_ms / 1e3, seq[0], query, res))
            cv.notify()

    def timer_loop() -> None:
        while True:
            with cv:
                while not timers or timers[0][0] > time.monotonic():
                    cv.wait(timeout=None if not timers else max(0.0, timers[0][0] - time.monotonic()))
                _, _, query, res = heapq.heappop(timers)
            query.reply(query.key_expr, res)
            query.drop()

    threading.Thread(target=timer_loop, daemon=True).start()
    qbl = session.declare_queryable(keys.worker_slot_jobs(worker_id), on_query)
    tok = session.liveliness().declare_token(keys.worker_liveliness(worker_id, slots))
    try:
        sys.stdin.read()  # until the benchmark closes our stdin
    finally:
        tok.undeclare()
        qbl.undeclare()
        session.close()


def bench_capacity(args: argparse.Namespace) -> dict[str, float]:
    c = Coordinator()
    try:
        n_slots = args.workers * args.slots_per_worker
        for i in range(args.workers):
            c.procs.append(subprocess.Popen(
                [sys.executable, __file__, "--synthetic-worker", c.endpoint, f"syn{i}", str(args.slots_per_worker), str(args.eval_ms)],
                stdin=subprocess.PIPE, cwd=ROOT,
            ))
        c.wait_slots(n_slots)
        d = c.dispatcher
        for i in range(n_slots):  # warm-up
            d.submit(spec(i, "warm"))
        wait_done(d, n_slots)
        rss0 = rss_mb()
        c0 = self_cpu()
        specs = [spec(0, f"run{i:05d}") for i in range(args.jobs)]  # one job per run: jobs of distinct runs
        t0 = time.perf_counter()
        submit_t = {}
        for s in specs:
            submit_t[s.job_id] = time.perf_counter()
            d.submit(s)
        t_sub = time.perf_counter() - t0
        peak_queue = d.queued()
        done = wait_done(d, args.jobs, timeout=600)
        makespan = done[-1][0] - t0
        rss1 = rss_mb()
        cpu = self_cpu() - c0
        order = {s.job_id: k for k, s in enumerate(specs)}
        lat = [(t - submit_t[ev.job_id]) * 1e3 for t, ev in done]
        # fairness: how far out of FIFO order did jobs complete? (in slot-waves of n_slots)
        displacement = [abs(k - order[ev.job_id]) for k, (_, ev) in enumerate(done)]
        ideal = -(-args.jobs // n_slots) * args.eval_ms / 1e3
        util = args.jobs * args.eval_ms / 1e3 / (n_slots * makespan)
        res = {
            "jobs": args.jobs, "slots": n_slots, "makespan_s": makespan, "ideal_makespan_s": ideal,
            "jobs_per_s": args.jobs / makespan, "slot_utilisation": util,
            "latency_p50_ms": pct(lat, 50), "latency_p99_ms": pct(lat, 99), "latency_max_ms": max(lat),
            "max_order_displacement": max(displacement), "submit_us_per_job": t_sub / args.jobs * 1e6,
            "coord_cpu_ms_per_job": cpu / args.jobs * 1e3, "rss_before_mb": rss0, "rss_after_mb": rss1,
            "peak_queued": peak_queue,
        }
        print(f"capacity ({args.jobs} jobs of {args.jobs} runs at once, {n_slots} slots on {args.workers} synthetic workers, {args.eval_ms:g} ms evaluations)")
        print(f"  all {len(done)} done, each exactly once: {len({e.job_id for _, e in done}) == args.jobs}")
        print(f"  makespan {makespan:.2f} s (ideal {ideal:.2f} s) -> {res['jobs_per_s']:.0f} jobs/s, slot utilisation {util:.0%}")
        print(f"  submit->done latency: p50 {res['latency_p50_ms']:.0f} ms, p99 {res['latency_p99_ms']:.0f} ms, max {res['latency_max_ms']:.0f} ms")
        print(f"  FIFO fairness: max completion-order displacement {res['max_order_displacement']} (slots {n_slots}); no starvation if ~<= slots")
        print(f"  submit() cost {res['submit_us_per_job']:.1f} us/job; coordinator CPU {res['coord_cpu_ms_per_job']:.2f} ms/job")
        print(f"  coordinator RSS {rss0:.0f} MB -> {rss1:.0f} MB ({(rss1 - rss0) / args.jobs * 1024:.1f} kB/job)")
        return res
    finally:
        for p in c.procs:
            if p.stdin:
                p.stdin.close()
        c.close()


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--echo-server":
        echo_server(sys.argv[2], sys.argv[3] if len(sys.argv) > 3 else "raw")
        return
    if len(sys.argv) > 1 and sys.argv[1] == "--synthetic-worker":
        ep, wid, slots, eval_ms = sys.argv[2], sys.argv[3], int(sys.argv[4]), float(sys.argv[5])
        synthetic_worker(ep, wid, slots, eval_ms)
        return
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("which", nargs="*", default=["floor", "latency", "throughput", "capacity", "failover"])
    ap.add_argument("--trials", type=int, default=5, help="failover trials")
    ap.add_argument("--latency-jobs", type=int, default=1000)
    ap.add_argument("--latency-workers", type=int, default=3, help="workers (1 slot each) of the latency benchmark")
    ap.add_argument("--jobs", type=int, default=None, help="jobs per throughput round / capacity run")
    ap.add_argument("--slots", type=int, default=2, help="slots per real worker (throughput)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=4, help="synthetic workers (capacity)")
    ap.add_argument("--slots-per-worker", type=int, default=30)
    ap.add_argument("--eval-ms", type=float, default=50.0)
    ap.add_argument("--zenoh-runtime", default=None,
                    help="ZENOH_RUNTIME of this process and (unless --worker-zenoh-runtime) the workers; "
                         "'()' = Zenoh's own thread pools; default: the environment, else bofarm's default")
    ap.add_argument("--worker-zenoh-runtime", default=None, help="ZENOH_RUNTIME of the worker processes only")
    args = ap.parse_args()
    global WORKER_RUNTIME
    if args.zenoh_runtime is not None:
        os.environ["ZENOH_RUNTIME"] = args.zenoh_runtime
    WORKER_RUNTIME = args.worker_zenoh_runtime
    from shared.transport import apply_runtime_default

    rt = apply_runtime_default()
    print(f"bofarm dispatch benchmark — {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    print(f"ZENOH_RUNTIME: coordinator {rt!r}, workers {WORKER_RUNTIME or rt!r}")
    for w in args.which:
        if w == "latency":
            bench_latency(args)
        elif w == "throughput":
            if args.jobs is None:
                args.jobs = 3000
            bench_throughput(args)
            args.jobs = None
        elif w == "floor":
            bench_floor(args)
        elif w == "ladder":
            bench_ladder(args)
        elif w == "failover":
            bench_failover(args)
        elif w == "capacity":
            if args.jobs is None:
                args.jobs = 2000
            bench_capacity(args)
        else:
            raise SystemExit(f"unknown benchmark {w!r}")


if __name__ == "__main__":
    main()
