"""The live copy (memory.live, issue 21): what a snapshot costs, and whether it slows recording.

Run from the repository root (2 shared cores: use nice)::

    nice -n 15 .venv/bin/python benchmarks/live_copy.py                 # both parts, ~3 min CPU
    nice -n 15 .venv/bin/python benchmarks/live_copy.py recording --evals 20000 --rounds 4 --block-s 10

- ``snapshot``: the time of one full snapshot (``write_snapshot``: one read-only transaction, a
  fresh memory file, atomic rename; what ``farm memory backup`` does when no coordinator holds the
  memory) and of the live copy's refresh after 100 new evaluations (``LiveCopy.refresh``: only
  the new rows of the append-only tables, the small tables whole, a file copy, atomic rename) of
  memories of growing size, the file sizes, and, for comparison,
  the same tables written as Parquet files (DuckDB ``EXPORT DATABASE`` from an unsandboxed
  connection of the copy: the other layout considered).
- ``recording``: the coordinator's write path, in this process as in the coordinator: batches of
  4 evaluations with their runs' BO snapshots (``record_evaluations``, ~3 KB of state each) on a
  memory pre-filled with ``--evals`` evaluations, for ``--block-s`` seconds per block, under
  three conditions per round, in a seeded random order within each round (paired): ``off`` (no
  live copy), ``on`` (``LiveCopy`` at the default 2 s, load cap 0.2) and ``stress`` (0.25 s,
  load cap 1: a snapshot as often as it can). A block with a live copy starts after its first
  copy (steady state, as in a running farm). Per block: batches/s and the median / p95 batch latency; per
  round the ratio to ``off`` of the same round.

- ``dashboard`` (not in the default run): recording with the live copy on, paired without and
  with ``farm dashboard`` (its own process) serving another process that fetches its pages,
  as fast as it can or every ``--page-period`` seconds (a browser tab refreshes every 5 s).

Writes benchmarks/results/live_copy.json (``--out``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from memory import CampaignRecord, EvalPhase, EvaluationRecord, MemoryStore, RunRecord  # noqa: E402
from memory.live import LiveCopy, make_template, write_snapshot  # noqa: E402
from shared.space import DEFAULT_SPACE  # noqa: E402
from tests.memory.synthetic import add_object, outcome  # noqa: E402

RUN_EVALS = 35


def state_of(i: int) -> dict:
    """A BO snapshot the size of a real one after ``i`` tells (~100 B per observation)."""
    return {"version": 3, "next_iteration": i, "observations": [[k, [0.123456789] * 9, 50.0, False] for k in range(i)],
            "rng": {"state": "x" * 400}}


class Filler:
    """Appends evaluations to runs of one campaign, RUN_EVALS per run, in batches."""

    def __init__(self, store: MemoryStore, seed: int) -> None:
        self.store, self.rng = store, np.random.default_rng(seed)
        self.run, self.i, self.runs = -1, RUN_EVALS, 0
        store.put_campaign(CampaignRecord(campaign_id="B", name="bench", status="running", config={}))

    def batch(self, n: int) -> list[tuple[EvaluationRecord, dict]]:
        out = []
        for _ in range(n):
            if self.i >= RUN_EVALS:
                self.run += 1
                self.i = 0
                self.store.put_run(RunRecord(run_id=f"B/src/none/{self.run}", campaign_id="B", object_name="src",
                                             condition="none", seed=self.run, status="running"))
            u = self.rng.random(DEFAULT_SPACE.dim)
            rec = EvaluationRecord(
                campaign_id="B", run_id=f"B/src/none/{self.run}", object_name="src", condition="none",
                phase=EvalPhase.INITIAL if self.i < 10 else EvalPhase.INFILL, iteration=self.i, attempt_id=0,
                params=DEFAULT_SPACE.array_to_point(DEFAULT_SPACE.from_unit(u[None, :])[0]),
                outcome=outcome(float(100 * u[0])), seed=self.i, worker_id="w0")
            out.append((rec, state_of(self.i)))
            self.i += 1
        return out

    def fill(self, n: int) -> None:
        while n > 0:
            k = min(256, n)
            self.store.record_evaluations(self.batch(k))
            n -= k


def snapshot_part(sizes: list[int], tmp: Path) -> list[dict]:
    import duckdb

    out = []
    tpl = make_template(tmp)
    for n in sizes:
        db = tmp / f"m{n}.duckdb"
        with MemoryStore.open(db) as mem:
            add_object(mem, "src")
            filler = Filler(mem, 0)
            filler.fill(n)
            mem.sandbox()
            times = []
            for _ in range(3):
                info = write_snapshot(mem, tmp / f"m{n}.live.duckdb", template=tpl)
                times.append(info.seconds)
            lc = LiveCopy(mem, tmp / f"m{n}.inc.duckdb")
            first = lc.refresh(force=True)
            inc = []
            for _ in range(3):  # what the live copy does in a running farm: a refresh after some new results
                mem.record_evaluations(filler.batch(100))
                inc.append(lc.refresh().seconds)
            lc.close(final=False)
        pq = tmp / f"pq{n}"
        c = duckdb.connect(str(tmp / f"m{n}.live.duckdb"), read_only=True)
        t0 = time.perf_counter()
        c.execute(f"EXPORT DATABASE '{pq}' (FORMAT parquet)")
        t_pq = time.perf_counter() - t0
        c.close()
        row = {"evaluations": n, "snapshot_s_median": statistics.median(times), "snapshot_s": times,
               "live_first_s": first.seconds, "live_refresh_after_100_s_median": statistics.median(inc),
               "live_refresh_after_100_s": inc,
               "memory_mb": db.stat().st_size / 1e6, "copy_mb": (tmp / f"m{n}.live.duckdb").stat().st_size / 1e6,
               "parquet_export_s_from_copy": t_pq,
               "parquet_mb": sum(p.stat().st_size for p in pq.iterdir()) / 1e6}
        print(json.dumps(row), flush=True)
        out.append(row)
    return out


def block(store: MemoryStore, filler: Filler, seconds: float) -> dict:
    lat = []
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        b = filler.batch(4)
        t0 = time.perf_counter()
        store.record_evaluations(b)
        lat.append(time.perf_counter() - t0)
    return {"batches": len(lat), "batches_per_s": len(lat) / seconds,
            "median_ms": 1e3 * statistics.median(lat), "p95_ms": 1e3 * float(np.percentile(lat, 95))}


def recording_part(n_pre: int, rounds: int, block_s: float, seed: int, tmp: Path) -> dict:
    rng = np.random.default_rng(seed)
    db = tmp / "rec.duckdb"
    res: dict[str, list[dict]] = {"off": [], "on": [], "stress": []}
    with MemoryStore.open(db) as mem:
        add_object(mem, "src")
        filler = Filler(mem, seed)
        filler.fill(n_pre)
        mem.sandbox()
        for r in range(rounds):
            for cond in rng.permutation(["off", "on", "stress"]):
                lc = None
                if cond == "on":
                    lc = LiveCopy(mem, tmp / "rec.live.duckdb", interval_s=2.0)
                elif cond == "stress":
                    lc = LiveCopy(mem, tmp / "rec.live.duckdb", interval_s=0.25, max_load=1.0)
                if lc is not None:  # steady state: the block starts after the first copy, as in a running farm
                    lc.refresh(force=True)
                    lc.start()
                row = block(mem, filler, block_s)
                if lc is not None:
                    lc.close(final=False)
                    row["snapshots"] = lc.snapshots
                    row["snapshot_s_last"] = lc.last.seconds if lc.last else None
                row["round"] = r
                res[str(cond)].append(row)
                print(json.dumps({"cond": str(cond), **row}), flush=True)
        n_total = mem.query("SELECT count(*) FROM episodic", timeout_s=None)[1][0][0]
    summary = {}
    for cond in ("on", "stress"):
        ratios = [res[cond][r]["batches_per_s"] / res["off"][r]["batches_per_s"] for r in range(rounds)]
        med = [res[cond][r]["median_ms"] / res["off"][r]["median_ms"] for r in range(rounds)]
        summary[cond] = {"throughput_ratio_median": statistics.median(ratios), "throughput_ratios": ratios,
                         "median_latency_ratio_median": statistics.median(med)}
    return {"pre_filled": n_pre, "evaluations_at_end": n_total, "blocks": res, "paired_vs_off": summary}


FETCHER = """
import sys, time, urllib.request
base, n = sys.argv[1], 0
t_end = time.time() + float(sys.argv[2])
period = float(sys.argv[3])
while time.time() < t_end:
    t0 = time.time()
    for path in ("", "campaign/B", "run/B/src/none/0"):
        with urllib.request.urlopen(base + path, timeout=60) as r:
            r.read()
        n += 1
    time.sleep(max(0.0, period - (time.time() - t0)))
print(n)
"""


def dashboard_part(n_pre: int, rounds: int, block_s: float, seed: int, tmp: Path, period_s: float) -> dict:
    """Recording with the live copy on, paired: without and with ``farm dashboard`` (its own
    process) serving another process that fetches its pages (home, campaign with figures, run)
    every ``period_s`` seconds (0: as fast as it can). A page never touches the coordinator's memory or lock: what this measures is the CPU
    the dashboard takes from the machine."""
    import re
    import subprocess

    rng = np.random.default_rng(seed)
    db = tmp / "dash.duckdb"
    res: dict[str, list[dict]] = {"copy": [], "copy+dashboard": []}
    root = Path(__file__).resolve().parents[1]
    with MemoryStore.open(db) as mem:
        add_object(mem, "src")
        filler = Filler(mem, seed)
        filler.fill(n_pre)
        mem.sandbox()
        lc = LiveCopy(mem)
        lc.refresh(force=True)
        lc.start()
        dash = subprocess.Popen([sys.executable, "-m", "bofarm", "dashboard", "--db", str(db), "--port", "0",  # noqa: S603
                                 "--connect", ""], stderr=subprocess.PIPE, text=True, cwd=root)
        try:
            assert dash.stderr is not None
            base = re.search(r"(http://127\.0\.0\.1:\d+/)", dash.stderr.readline()).group(1)
            for r in range(rounds):
                for cond in rng.permutation(list(res)):
                    fetch = None
                    if cond == "copy+dashboard":
                        fetch = subprocess.Popen([sys.executable, "-c", FETCHER, base, str(block_s), str(period_s)],  # noqa: S603
                                                 stdout=subprocess.PIPE, text=True)
                    row = block(mem, filler, block_s)
                    if fetch is not None:
                        row["pages"] = int(fetch.communicate(timeout=120)[0].strip() or 0)
                    row["round"] = r
                    res[str(cond)].append(row)
                    print(json.dumps({"cond": str(cond), **row}), flush=True)
        finally:
            dash.terminate()
            dash.wait(timeout=30)
            lc.close(final=False)
    ratios = [res["copy+dashboard"][r]["batches_per_s"] / res["copy"][r]["batches_per_s"] for r in range(rounds)]
    med = [res["copy+dashboard"][r]["median_ms"] / res["copy"][r]["median_ms"] for r in range(rounds)]
    return {"pre_filled": n_pre, "blocks": res, "paired": {
        "throughput_ratio_median": statistics.median(ratios), "throughput_ratios": ratios,
        "median_latency_ratio_median": statistics.median(med),
        "pages_per_s": [b["pages"] / block_s for b in res["copy+dashboard"]]}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("parts", nargs="*", default=["snapshot", "recording"])
    ap.add_argument("--sizes", default="1000,10000,50000", help="memory sizes (evaluations) of the snapshot part")
    ap.add_argument("--evals", type=int, default=20000, help="evaluations pre-filled in the recording part")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--block-s", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--page-period", type=float, default=0.0,
                    help="dashboard part: seconds between the fetcher's rounds of 3 pages (0: as fast as it can)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "live_copy.json"))
    a = ap.parse_args()
    out: dict = {"argv": sys.argv[1:]}
    with tempfile.TemporaryDirectory(prefix="bofarm-livebench-") as d:
        tmp = Path(d)
        if "snapshot" in a.parts:
            out["snapshot"] = snapshot_part([int(x) for x in a.sizes.split(",")], tmp)
        if "recording" in a.parts:
            out["recording"] = recording_part(a.evals, a.rounds, a.block_s, a.seed, tmp)
            print(json.dumps(out["recording"]["paired_vs_off"], indent=1))
        if "dashboard" in a.parts:
            out["dashboard"] = dashboard_part(a.evals, a.rounds, a.block_s, a.seed, tmp, a.page_period)
            print(json.dumps(out["dashboard"]["paired"], indent=1))
    Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
