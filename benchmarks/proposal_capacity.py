"""Infill-phase slot utilisation of a real farm with the real BO engine (issue 18, item 4).

For each farm shape (``SLOTSxSLEEP``: one ``farm worker --slots SLOTS --evaluator trivial:SLEEP``,
whose slots use no CPU) and each number of proposal processes, it starts a real
``farm coordinator --proposal-procs P`` (Zenoh on loopback, DuckDB file), submits a campaign with
one run per slot (``OBJECTS`` catalogue objects x runs, condition ``none``, batch size 1, the
real ``coordinator.bo.BORun``), waits until it is done and reads the evaluations back from the
memory. Printed per case:

- infill-phase slot utilisation: busy slot-seconds / (slots x window), over the window in which
  every run is in its infill phase (from the last run's first infill evaluation to the first
  run's last one); an evaluation is busy from ``created_at - wall_s`` to ``created_at``;
- infill evaluations/s over the whole infill span (what issue 18 quoted: 7.3/s on main);
- CPU: the coordinator process per evaluation, the proposal processes per infill proposal;
- the 1-minute load average during the run (the machine is shared: other load shows here);
- the ratio of utilisation between the proposal-process counts, per farm shape.

    python benchmarks/proposal_capacity.py                       # 40x0.8 and 100x2, procs 1 and 2
    python benchmarks/proposal_capacity.py --farms 40x0.8 --procs 1,2,4 --budget 10,15,5
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coordinator.demo import start_worker, stop_process, subprocess_env  # noqa: E402
from memory import MemoryStore  # noqa: E402
from shared.errors import TransportError  # noqa: E402
from shared.protocol_control import ControlClient, ListRequest, StatusRequest, SubmitRequest  # noqa: E402
from shared.transport import free_tcp_endpoint  # noqa: E402

OBJECTS = ["elbow_large", "elbow_small", "pipe_long", "pipe_short", "bracket_wide", "bracket_narrow",
           "hammer_large", "hammer_small", "bottle_round", "bottle_flat", "box_large", "box_small",
           "ring_large", "ring_small"]
TICK = os.sysconf("SC_CLK_TCK")


@dataclass
class Case:
    slots: int
    sleep_s: float
    procs: int
    budget: tuple[int, int, int]
    util: float = 0.0
    window_s: float = 0.0
    infill_rate: float = 0.0
    n_evals: int = 0
    wall_s: float = 0.0
    coord_cpu_s: float = 0.0
    prop_cpu_s: float = 0.0  # CPU of the asks in the proposal processes (their own count)
    prop_total_cpu_s: float = 0.0  # CPU of the proposal processes, start-up included (/proc)
    n_asks: int = 0
    worker_cpu_s: float = 0.0
    n_infill: int = 0
    load: float = 0.0
    load_before: float = 0.0


def cpu_of(pid: int) -> tuple[float, float]:
    """(CPU s of ``pid`` itself, CPU s of its live children) from /proc."""
    def one(p: int) -> float:
        f = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / TICK
    kids: set[int] = set()
    for t in Path(f"/proc/{pid}/task").iterdir():
        kids.update(int(k) for k in (t / "children").read_text().split())
    total_kids = 0.0
    for k in kids:
        try:
            total_kids += one(k)
        except (FileNotFoundError, ProcessLookupError):
            pass
    return one(pid), total_kids


def wait_for(fn, timeout_s: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            out = fn()
        except TransportError:
            out = None
        if out:
            return out
        time.sleep(0.2)
    raise SystemExit(f"timed out waiting for {what}")


def campaign_text(runs: int, budget: tuple[int, int, int], seed: int) -> str:
    n_obj = min(len(OBJECTS), max(1, runs // 10 if runs >= 50 else runs // 5))
    while runs % n_obj:
        n_obj -= 1
    objs = OBJECTS[:n_obj]
    return (f"name: capacity\nobjects: [{', '.join(objs)}]\nruns: {runs // n_obj}\nconditions: [none]\n"
            f"budget: {{n_init: {budget[0]}, n_infill: {budget[1]}, n_final: {budget[2]}}}\n"
            f"batch_size: 1\nsim: {{time_limit_s: 60}}\nseed: {seed}\n")


def infill_utilisation(rows: list[tuple[str, str, float, float | None]], slots: int, sleep_s: float) -> tuple[float, float, float]:
    """``(utilisation, window_s, infill evaluations/s)`` from episodic rows ``(run_id, phase,
    recorded at (epoch s), wall_s)``: busy slot-seconds / (slots x window) over the window in
    which every run is in its infill phase (the last run's first infill evaluation starts it,
    the first run's last one ends it; the whole infill span if that window is under 5 evaluation
    times); an evaluation is busy from ``recorded - wall_s`` to ``recorded``."""
    ev = [(r, ph, float(t) - float(w or 0.0), float(t)) for r, ph, t, w in rows]
    inf = [e for e in ev if e[1] == "infill"]
    if not inf:
        raise ValueError("no infill evaluations: give the campaign an infill budget")
    by_run: dict[str, list[tuple[float, float]]] = {}
    for r, _, a, b in inf:
        by_run.setdefault(r, []).append((a, b))
    t_a = max(min(a for a, _ in v) for v in by_run.values())
    t_b = min(max(b for _, b in v) for v in by_run.values())
    if t_b - t_a < 5 * sleep_s:  # the runs never were all in infill at once: the whole span
        t_a, t_b = min(e[2] for e in inf), max(e[3] for e in inf)
    busy = sum(max(0.0, min(b, t_b) - max(a, t_a)) for _, _, a, b in ev)
    rate = len(inf) / (max(e[3] for e in inf) - min(e[2] for e in inf))
    return busy / (slots * (t_b - t_a)), t_b - t_a, rate


def run_case(case: Case, seed: int, workdir: Path) -> Case:
    db, ep = workdir / f"cap-{case.slots}-{case.procs}.duckdb", free_tcp_endpoint()
    log = open(workdir / f"coordinator-{case.slots}-{case.procs}.log", "ab")  # noqa: SIM115
    coord = subprocess.Popen(  # noqa: S603 - our own interpreter and module
        [sys.executable, "-m", "bofarm", "-v", "coordinator", "--db", str(db), "--listen", ep,
         "--proposal-procs", str(case.procs)],
        stdout=log, stderr=subprocess.STDOUT, env=subprocess_env())
    worker = None
    loads = []

    def ping() -> bool:
        with ControlClient(ep, timeout_s=5, connect_timeout_s=0.5) as c:
            return c.request(ListRequest()).ok

    try:
        wait_for(ping, 600, "the coordinator")
        worker = start_worker(ep, workdir / f"worker-{case.slots}-{case.procs}.log", slots=case.slots,
                              evaluator=f"trivial:{case.sleep_s:g}", worker_id="bench-w", cache_dir=workdir / "assets",
                              extra=["--connect-timeout-s", "-1"])
        with ControlClient(ep, timeout_s=30, connect_timeout_s=1.0) as c:
            wait_for(lambda: len(c.request(StatusRequest()).workers) == 1, 600, "the worker")
            case.load_before = os.getloadavg()[0]
            cpu0 = cpu_of(coord.pid)[0]  # the coordinator's start (imports, Zenoh) is not counted
            w0 = cpu_of(worker.pid)[0]
            t0 = time.monotonic()
            cid = c.request(SubmitRequest(text=campaign_text(case.slots, case.budget, seed))).campaign_id
            while True:
                time.sleep(1.0)
                loads.append(os.getloadavg()[0])
                st = c.request(StatusRequest(campaign_id=cid)).campaigns[0]
                if st.state in ("done", "cancelled"):
                    break
                if time.monotonic() - t0 > 1800:
                    raise SystemExit("the campaign did not finish in 30 min")
            case.wall_s = time.monotonic() - t0
        case.coord_cpu_s, case.prop_total_cpu_s = cpu_of(coord.pid)
        case.coord_cpu_s -= cpu0
        case.worker_cpu_s = cpu_of(worker.pid)[0] - w0
        coord.send_signal(signal.SIGTERM)
        coord.wait(timeout=60)
    finally:
        for p in (worker, coord):
            if p is not None:
                stop_process(p)
        log.close()
    m = re.search(r"proposal processes: (\d+) asks answered, ([0-9.]+) s CPU", (workdir / f"coordinator-{case.slots}-{case.procs}.log").read_text())
    if m:
        case.n_asks, case.prop_cpu_s = int(m.group(1)), float(m.group(2))
    case.load = sum(loads) / max(1, len(loads))
    with MemoryStore.open(db, read_only=True) as store:
        _, rows, _ = store.query(
            "SELECT run_id, phase, epoch(created_at) AS t, wall_s FROM episodic ORDER BY created_at", 1_000_000)
    case.n_evals = len(rows)
    case.n_infill = sum(1 for r in rows if r[1] == "infill")
    case.util, case.window_s, case.infill_rate = infill_utilisation(rows, case.slots, case.sleep_s)
    return case


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--farms", default="40x0.8,100x2", help="SLOTSxSLEEP_S,... (one run per slot)")
    ap.add_argument("--procs", default="1,2", help="proposal-process counts to compare")
    ap.add_argument("--budget", default="10,15,5", help="n_init,n_infill,n_final per run")
    ap.add_argument("--budget-large", default="10,8,2", help="the budget of farms with more than 50 slots")
    ap.add_argument("--seed", type=int, default=18)
    args = ap.parse_args()
    farms = [(int(s), float(t)) for s, t in (f.split("x") for f in args.farms.split(","))]
    procs = [int(p) for p in args.procs.split(",")]
    cases: list[Case] = []
    print(f"cores {os.cpu_count()}, load average at start {os.getloadavg()[0]:.2f}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bofarm-cap-") as d:
        for slots, sleep_s in farms:
            b = args.budget_large if slots > 50 else args.budget
            budget = tuple(int(x) for x in b.split(","))
            for p in procs:
                case = run_case(Case(slots, sleep_s, p, budget), args.seed, Path(d))  # type: ignore[arg-type]
                cases.append(case)
                print(f"{slots} slots x trivial:{sleep_s:g}, budget {'+'.join(map(str, budget))}, proposal procs {p}: "
                      f"infill utilisation {100 * case.util:.0f} % (window {case.window_s:.1f} s), "
                      f"infill {case.infill_rate:.1f} evaluations/s, {case.n_evals} evaluations in {case.wall_s:.0f} s; "
                      f"CPU: coordinator {1e3 * case.coord_cpu_s / case.n_evals:.1f} ms/evaluation, "
                      f"asks {1e3 * case.prop_cpu_s / max(1, case.n_asks):.0f} ms each ({case.n_asks} asks; "
                      f"{1e3 * case.prop_cpu_s / max(1, case.n_infill):.0f} ms per infill evaluation; proposal processes "
                      f"{case.prop_total_cpu_s:.1f} s in all, start-up included); "
                      f"cores used by the farm {(case.coord_cpu_s + case.prop_total_cpu_s + case.worker_cpu_s) / case.wall_s:.2f}; "
                      f"load average {case.load:.2f} (before {case.load_before:.2f})", flush=True)
    for slots, sleep_s in farms:
        same = [c for c in cases if c.slots == slots and c.sleep_s == sleep_s]
        base = same[0]
        for c in same[1:]:
            print(f"{slots} x trivial:{sleep_s:g}: procs {c.procs} / procs {base.procs}: utilisation x{c.util / base.util:.2f}, "
                  f"infill evaluations/s x{c.infill_rate / base.infill_rate:.2f}")


if __name__ == "__main__":
    main()
