"""Where the time of one job goes: timestamps at every hop, coordinator -> worker -> coordinator.

Run from the repository root::

    nice -n 10 /tmp/venv/bin/python benchmarks/dispatch_profile.py --jobs 500

One coordinator (this process: router session + real :class:`coordinator.dispatch.Dispatcher`)
and one real worker with one slot (trivial evaluator), jobs one at a time. The code under test is
not changed: this script wraps its functions (monkeypatching, in each process) to record
``time.perf_counter_ns()`` — CLOCK_MONOTONIC on Linux, so stamps of different processes compare
— and prints the median and p90 of each hop over all jobs. The worker side is traced in its
parent process and in its slot process(es) (``--worker`` / the spawn target below), whichever
design the worker has: the tracer patches what exists.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

now = time.perf_counter_ns


class Trace:
    """Events (name, t_ns) of this process, written to ``path`` as JSON lines on flush()."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.ev: list[tuple[str, int]] = []
        self.lock = threading.Lock()

    def __call__(self, name: str) -> None:
        self.ev.append((name, now()))

    def flush(self) -> None:
        with self.lock:
            ev, self.ev = self.ev, []
        if ev:
            with open(self.path, "a") as f:
                f.write("".join(json.dumps(e) + "\n" for e in ev))


class _QueryProxy:
    """Wraps a Zenoh query so its reply() is timed."""

    def __init__(self, q: Any, tr: Trace) -> None:
        self._q, self._tr = q, tr

    def __getattr__(self, name: str) -> Any:
        return getattr(self._q, name)

    def reply(self, *a: Any, **kw: Any) -> Any:
        self._tr("reply_call")
        r = self._q.reply(*a, **kw)
        self._tr("reply_ret")
        return r


# --- worker side ------------------------------------------------------------------------------
def patch_worker(tr: Trace) -> None:
    import worker.node as node

    if hasattr(node, "_SlotRunner"):  # design 1: parent session + slot process behind a pipe
        orig_route = node.WorkerNode._route

        def _route(self: Any, query: Any) -> None:
            tr("w.callback")
            return orig_route(self, _QueryProxy(query, tr))

        node.WorkerNode._route = _route  # type: ignore[method-assign]
        orig_send = node._SlotRunner.try_send_now

        def try_send_now(self: Any, job: Any, raw: bytes) -> bool:
            tr("w.decoded")
            r = orig_send(self, job, raw)
            tr("w.pipe_sent")
            return r

        node._SlotRunner.try_send_now = try_send_now  # type: ignore[method-assign]
        orig_exec = node._SlotRunner._execute

        def _execute(self: Any, *a: Any) -> Any:
            r = orig_exec(self, *a)
            tr("w.runner_got")
            return r

        node._SlotRunner._execute = _execute  # type: ignore[method-assign]
        orig_enc = node._RawResult.encode

        def encode(self: Any) -> bytes:
            r = orig_enc(self)
            tr("w.encoded")
            return r

        node._RawResult.encode = encode  # type: ignore[method-assign]
        orig_run = node._SlotRunner._run

        def _run(self: Any) -> None:
            try:
                orig_run(self)
            finally:
                tr.flush()

        node._SlotRunner._run = _run  # type: ignore[method-assign]
        node.slot_main = traced_slot_main  # spawn pickles it by reference: the child imports this file
    patch_slot_side(tr)


def patch_slot_side(tr: Trace) -> None:
    """Design 2 (the slot process owns its Zenoh session): trace inside the slot process."""
    import worker.node as node

    if hasattr(node, "_Slot"):
        node.slot_main = traced_slot_main_v2


def traced_slot_main_v2(conn: Any, spec: Any, busy_until: Any) -> None:
    import worker.node as node

    tr = Trace(os.environ["BOFARM_PROFILE_DIR"] + f"/slot-{os.getpid()}.jsonl")
    orig_on_query, orig_run = node._Slot.on_query, node._Slot._run
    orig_eval, orig_bytes = node.run_evaluation, node.done_result_bytes

    def on_query(self: Any, query: Any) -> None:
        tr("s.callback")
        orig_on_query(self, _QueryProxy(query, tr))
        tr("s.enqueued")

    def _run(self: Any, query: Any, job: Any) -> None:
        tr("s.main_thread")
        orig_run(self, query, job)
        tr.flush()

    def run_evaluation(*a: Any) -> Any:
        r = orig_eval(*a)
        tr("s.evaluated")
        return r

    def done_result_bytes(*a: Any) -> bytes:
        r = orig_bytes(*a)
        tr("s.encoded")
        return r

    node._Slot.on_query, node._Slot._run = on_query, _run  # type: ignore[method-assign]
    node.run_evaluation, node.done_result_bytes = run_evaluation, done_result_bytes
    node.slot_main(conn, spec, busy_until)


def traced_slot_main(conn: Any, evaluator_spec: str, index: int) -> None:
    """worker.node.slot_main of design 1, with timestamps (same code otherwise)."""
    import signal

    import worker.node as node
    from shared.protocol import Job, decode_as
    from worker.evaluators import EvalContext, load_evaluator, run_evaluation

    tr = Trace(os.environ["BOFARM_PROFILE_DIR"] + f"/slot-{os.getpid()}.jsonl")
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    node._die_with_parent()
    evaluator = load_evaluator(evaluator_spec)
    conn.send_bytes(b"ready")
    while True:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return
        tr("s.recv")
        mesh_b, _, job_b = data.partition(b"\n")
        job = decode_as(job_b, Job)
        tr("s.decoded")
        mesh = mesh_b.decode()
        ctx = EvalContext(request=job.request, obj=job.obj, mesh_file=Path(mesh) if mesh else None,
                          time_limit_s=job.time_limit_s, job_id=job.job_id, attempt_id=job.attempt_id)
        out = run_evaluation(evaluator, ctx)
        tr("s.evaluated")
        b = out.model_dump_json().encode()
        tr("s.encoded")
        conn.send_bytes(b)
        tr("s.sent")
        tr.flush()


def worker_main(endpoint: str, out_dir: str) -> None:
    os.environ["BOFARM_PROFILE_DIR"] = out_dir
    tr = Trace(out_dir + f"/worker-{os.getpid()}.jsonl")
    patch_worker(tr)
    from shared.transport import TransportConfig
    from worker.node import WorkerConfig, WorkerNode, install_signal_handlers

    node = WorkerNode(WorkerConfig(transport=TransportConfig.client(endpoint), slots=1, evaluator="trivial",
                                   worker_id="prof0", cache_dir=Path(out_dir) / "cache"))
    install_signal_handlers(node)
    try:
        node.run()
    finally:
        tr.flush()


# --- coordinator side -------------------------------------------------------------------------
class _SessionProxy:
    def __init__(self, s: Any, tr: Trace) -> None:
        self._s, self._tr = s, tr

    def __getattr__(self, name: str) -> Any:
        return getattr(self._s, name)

    def get(self, key: Any, handler: Any, **kw: Any) -> Any:
        self._tr("c.get_call")
        r = self._s.get(key, handler, **kw)
        self._tr("c.get_ret")
        return r


def patch_coordinator(tr: Trace) -> None:
    import coordinator.dispatch as dsp

    orig_submit = dsp.Dispatcher._on_submit

    def _on_submit(self: Any, spec: Any) -> None:
        tr("c.handle_submit")
        orig_submit(self, spec)

    dsp.Dispatcher._on_submit = _on_submit  # type: ignore[method-assign]
    if hasattr(dsp.Dispatcher, "_post"):  # stimuli posted, handled by whoever finds the state free
        orig_post = dsp.Dispatcher._post

        def _post(self: Any, item: Any, pair: bool) -> None:
            if item[0] == "reply":
                tr("c.reply_cb")
            orig_post(self, item, pair)

        dsp.Dispatcher._post = _post  # type: ignore[method-assign]
    else:  # the dispatch thread owns the state; callbacks put on self._inbox
        orig_handler = dsp.Dispatcher._make_handler

        def _make_handler(self: Any, *a: Any) -> Any:
            inbox = self._inbox

            class Tap:  # record the reply callback, then enqueue exactly what the dispatcher would
                def put(self_, item: Any) -> None:
                    if item[0] == "reply":
                        tr("c.reply_cb")
                    inbox.put(item)

            saved = self._inbox
            self._inbox = Tap()
            try:
                return orig_handler(self, *a)
            finally:
                self._inbox = saved

        dsp.Dispatcher._make_handler = _make_handler  # type: ignore[method-assign]
    orig_reply = dsp.Dispatcher._on_reply

    def _on_reply(self: Any, *a: Any) -> None:
        tr("c.handle_reply")
        orig_reply(self, *a)
        tr("c.emitted")

    dsp.Dispatcher._on_reply = _on_reply  # type: ignore[method-assign]


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        worker_main(sys.argv[2], sys.argv[3])
        return
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", type=int, default=500)
    ap.add_argument("--warmup", type=int, default=50)
    args = ap.parse_args()

    out_dir = tempfile.mkdtemp(prefix="bofarm-profile-")
    tr = Trace(out_dir + "/coordinator.jsonl")
    patch_coordinator(tr)
    from coordinator.dispatch import DispatchConfig, Dispatcher, JobDone
    from shared.transport import TransportConfig, free_tcp_endpoint, open_session

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from dispatch_bench import spec

    ep = free_tcp_endpoint()
    session = open_session(TransportConfig.router(ep))
    d = Dispatcher(_SessionProxy(session, tr), DispatchConfig(late_reply_grace_s=5.0))  # type: ignore[arg-type]
    d.start()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    w = subprocess.Popen([sys.executable, __file__, "--worker", ep, out_dir], cwd=ROOT, env=env)
    try:
        end = time.monotonic() + 120
        while d.free_slots() < 1:
            if time.monotonic() > end:
                raise SystemExit("worker did not join")
            time.sleep(0.05)
        time.sleep(1.0)
        n = args.warmup + args.jobs
        for i in range(n):
            job = spec(i, "prof")  # built before the first stamp
            tr("c.submit")
            d.submit(job)
            while True:
                ev = d.events.get(timeout=30)
                if isinstance(ev, JobDone):
                    tr("c.jobdone")
                    break
            time.sleep(0.002)  # let the get end before the next job (one slot)
    finally:
        w.terminate()
        w.wait(timeout=30)
        d.close()
        session.close()
        tr.flush()
    # per process, the k-th occurrence of an event belongs to job k (one job at a time)
    per: dict[str, list[int]] = {}
    for f in Path(out_dir).glob("*.jsonl"):
        for line in f.read_text().splitlines():
            name, t = json.loads(line)
            per.setdefault(name, []).append(t)
    for k in list(per):
        if k in ("c.end_cb",):
            continue
        if len(per[k]) < n:
            print(f"  (event {k}: {len(per[k])} of {n} jobs; ignored)")
            del per[k]
    # the job's path in order; side stamps (in parallel with the path) are printed apart
    chain = ["c.submit", "c.handle_submit", "c.get_call",
             "w.callback", "w.decoded", "s.recv", "s.decoded", "s.evaluated", "s.encoded", "s.sent",
             "w.runner_got", "w.encoded",
             "s.callback", "s.enqueued", "s.main_thread",
             "reply_call", "reply_ret", "c.reply_cb", "c.handle_reply", "c.emitted", "c.jobdone"]
    if "s.callback" in per:  # design 2: s.evaluated/s.encoded come after the main thread
        chain = [k for k in chain if k not in ("s.evaluated", "s.encoded")]
        i = chain.index("s.main_thread") + 1
        chain[i:i] = ["s.evaluated", "s.encoded"]
    side = {"c.get_ret": "c.get_call", "w.pipe_sent": "w.decoded"}
    names = [k for k in chain if k in per]
    print(f"hops of one job ({args.jobs} sequential jobs, 1 worker x 1 slot, trivial evaluator; "
          f"load average {os.getloadavg()[0]:.1f}); per-job delta from the previous stamp, in ms")
    print(f"  {'stamp':22s} {'median':>8s} {'p90':>8s}   {'cumulative median':>18s}")
    prev = None
    for k in names:
        if prev is None:
            prev = k
            print(f"  {k:22s} {'':8s} {'':8s}   {0.0:18.3f}")
            continue
        ds = [(per[k][j] - per[prev][j]) / 1e6 for j in range(args.warmup, n)]
        cum = [(per[k][j] - per["c.submit"][j]) / 1e6 for j in range(args.warmup, n)]
        print(f"  {k:22s} {statistics.median(ds):8.3f} {pct(ds, 90):8.3f}   {statistics.median(cum):18.3f}")
        prev = k
    for k, ref in side.items():
        if k in per and ref in per:
            ds = [(per[k][j] - per[ref][j]) / 1e6 for j in range(args.warmup, n)]
            print(f"  (side) {ref} -> {k}: median {statistics.median(ds):.3f} ms, p90 {pct(ds, 90):.3f} ms")
    total = [(per["c.jobdone"][j] - per["c.submit"][j]) / 1e6 for j in range(args.warmup, n)]
    print(f"  submit -> JobDone: median {statistics.median(total):.3f} ms, p99 {pct(total, 99):.3f} ms")


if __name__ == "__main__":
    main()
