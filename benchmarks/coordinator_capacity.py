"""Coordinator capacity: >= 1,000 concurrent runs on >= 100 worker slots (issue 6, Benchmarks).

Measures the service loop itself (scheduling, run machines, DuckDB writes with the BO snapshot,
status replies) with a simulated pool of worker slots that completes every dispatched job
instantly with a trivial deterministic score, and a fake BO engine that proposes random points
(so no GP fit hides the loop's cost; the BO engine's own proposal time is benchmarked by the
bo area). Prints: wall time, evaluations/s, per-evaluation loop cost, starvation (spread of
progress across runs when half the evaluations are done), status-reply latency, memory.
With the real BO engine, real worker slots and proposal processes: benchmarks/proposal_capacity.py;
the memory writes with real BO snapshots alone: benchmarks/record_rate.py.

    python benchmarks/coordinator_capacity.py [--runs 1000] [--slots 100] [--budget 3,2,1] [--snapshot-kib 12]

``--snapshot-kib K`` pads the fake engine's snapshot to about K KiB of JSON (a real BORun's is
12.6 KiB at 30 observations), so the memory writes cost what they cost with the real engine.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coordinator.service import Coordinator, ObjectResolver  # noqa: E402
from memory import MemoryStore  # noqa: E402
from shared.objects import ObjectSpec  # noqa: E402
from shared.protocol_control import StatusRequest  # noqa: E402
from tests.farm.fakes import FakeBO, FakeDispatcher  # noqa: E402


class PaddedFakeBO(FakeBO):
    """FakeBO whose snapshot carries ``pad`` extra floats (the size of a real BORun snapshot)."""

    pad = 0

    def to_state(self) -> dict:
        st = super().to_state()
        if self.pad:
            st["pad"] = [0.123456789012345] * self.pad
        return st

    @classmethod
    def from_state(cls, state: dict) -> PaddedFakeBO:
        st = {k: v for k, v in state.items() if k != "pad"}
        return super().from_state(st)  # type: ignore[return-value]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--slots", type=int, default=100)
    ap.add_argument("--budget", default="3,2,1", help="n_init,n_infill,n_final per run")
    ap.add_argument("--snapshot-kib", type=float, default=0.0, help="pad each BO snapshot to about this size")
    args = ap.parse_args()
    PaddedFakeBO.pad = int(args.snapshot_kib * 1024 / 18)  # ~18 bytes of JSON per float
    n_init, n_infill, n_final = (int(x) for x in args.budget.split(","))
    per_run = n_init + n_infill + n_final
    objs = [ObjectSpec(name=f"obj{i}", mass_kg=0.1, friction=0.5, mesh_sha256=f"{i:064x}") for i in range(10)]
    with tempfile.TemporaryDirectory() as d:
        store = MemoryStore.open(Path(d) / "cap.duckdb")
        disp = FakeDispatcher(slots=args.slots)
        c = Coordinator(
            store,
            disp,
            resolver=ObjectResolver(store, use_catalogue=False, extra=objs),
            bo_factory=lambda spec, space, sp: PaddedFakeBO(n_init, n_infill, n_final, seed=spec.bo_seed),
            bo_restore=PaddedFakeBO.from_state,
        )
        runs_per_obj = args.runs // len(objs)
        text = (
            f"name: capacity\nobjects: [{', '.join(o.name for o in objs)}]\nruns: {runs_per_obj}\n"
            f"budget: {{n_init: {n_init}, n_infill: {n_infill}, n_final: {n_final}}}\n"
        )
        t0 = time.perf_counter()
        cid, n_runs = c.submit(text)
        t_submit = time.perf_counter() - t0
        total = n_runs * per_run
        done = 0
        spread = None
        status_lat = []
        t0 = time.perf_counter()
        loop_s = 0.0
        while not c.is_idle():
            ts = time.perf_counter()
            c.step(0.001)
            loop_s += time.perf_counter() - ts
            done += disp.work()
            c.drain_dispatcher()
            if spread is None and done >= total // 2:
                told = [m.told for m in c.machines.values()]
                spread = (min(told), max(told))
            if len(status_lat) < 20 and done >= (len(status_lat) + 1) * total // 21:
                ts = time.perf_counter()
                rep = c.answer(StatusRequest(campaign_id=cid))
                status_lat.append(time.perf_counter() - ts)
                assert len(rep.campaigns[0].runs) == n_runs
        wall = time.perf_counter() - t0
        n_rows = store.query("SELECT count(*) FROM episodic", 1)[1][0][0]
        snap_kib = store.query("SELECT max(length(CAST(bo_state AS VARCHAR))) FROM runs", 1)[1][0][0] / 1024
        c.close()
        store.close()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"runs {n_runs}, slots {args.slots}, evaluations {total} ({per_run} per run), cores {os.cpu_count()}, "
          f"snapshot {snap_kib:.1f} KiB, load average {os.getloadavg()[0]:.2f}")
    print(f"submit (validate + store {n_runs} runs): {t_submit:.2f} s")
    print(f"campaign wall time: {wall:.1f} s -> {total / wall:.0f} evaluations/s")
    print(f"service loop time per evaluation (incl. DuckDB write + BO snapshot): {1e3 * loop_s / total:.2f} ms")
    print(f"episodic rows written: {n_rows} (expected {total})")
    print(f"starvation check at 50% of evaluations: told per run min {spread[0]}, max {spread[1]} (of {per_run})")
    lat = sorted(status_lat)
    print(f"status reply with {n_runs} runs: median {1e3 * lat[len(lat) // 2]:.1f} ms, max {1e3 * lat[-1]:.1f} ms")
    print(f"peak RSS: {rss:.0f} MiB")


if __name__ == "__main__":
    main()
