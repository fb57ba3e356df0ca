"""Memory writes: evaluations recorded per second, each with its run's BO snapshot (issue 18, item 3).

What the coordinator's ``Recorder`` does per loop step, on a real DuckDB file: one
``MemoryStore.record_evaluations`` transaction holding a batch of evaluations (episodic rows with
six attempts each, as PyBullet reports them) and, for each, the run's ``BORun.to_state()`` after
its tell (a real snapshot: 9 parameters, ``--obs`` observations). The evaluations are spread over
``--runs`` runs. It also times the loop-side costs per evaluation that come with a record:
``BORun.tell`` + ``to_state()`` and building the ``EvaluationRecord``.

    python benchmarks/record_rate.py [--runs 200] [--evals 4000] [--batches 1,16,64,256] [--obs 30]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coordinator.bo import BOConfig, BORun  # noqa: E402
from memory import EvalPhase, EvaluationRecord, MemoryStore, RunRecord  # noqa: E402
from shared.evaluation import AttemptOutcome, AttemptStatus, EvalOutcome, EvalStatus, SimSettings  # noqa: E402
from shared.space import DEFAULT_SPACE  # noqa: E402
from tests.farm.fakes import trivial_score  # noqa: E402


def snapshot_run(n_obs: int, seed: int) -> BORun:
    """A real BORun with ``n_obs`` told observations (an all-initial design: no GP fit needed)."""
    run = BORun(DEFAULT_SPACE, BOConfig(n_init=n_obs + 1, n_infill=10, n_final=5), seed=seed)
    for p in run.ask(n_obs + 1)[:n_obs]:
        run.tell(p.iteration, trivial_score(p.params, seed))
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--evals", type=int, default=4000, help="evaluations recorded per batch size")
    ap.add_argument("--batches", default="1,16,64,256")
    ap.add_argument("--obs", type=int, default=30, help="observations in each snapshot")
    args = ap.parse_args()
    base = snapshot_run(args.obs, 0)
    state = base.to_state()
    print(f"cores {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}; snapshot of {args.obs} observations: "
          f"{len(json.dumps(state)) / 1024:.1f} KiB of JSON", flush=True)

    # loop-side costs per evaluation: tell + snapshot, and the record object
    run = snapshot_run(args.obs, 1)
    n = 200
    t0 = time.perf_counter()
    for _ in range(n):
        run.to_state()
    t_state = (time.perf_counter() - t0) / n
    settings = SimSettings()
    outcome = EvalOutcome(status=EvalStatus.OK, score=50.0, cpu_s=1.0, wall_s=1.0, evaluator="bench",
                          attempts=[AttemptOutcome(index=i, status=AttemptStatus.DELIVERED, sim_time_s=2.0, wall_s=0.1)
                                    for i in range(6)])
    params = {k: float(v) for k, v in zip(DEFAULT_SPACE.names, DEFAULT_SPACE.from_unit([0.5] * 9))}

    def record(i: int, run_id: str) -> EvaluationRecord:
        return EvaluationRecord(campaign_id="bench", run_id=run_id, object_name="elbow_small", condition="none",
                                phase=EvalPhase.INFILL, iteration=i, attempt_id=0, params=params, outcome=outcome,
                                seed=i, sim_settings=settings, worker_id="w1/0")

    t0 = time.perf_counter()
    for i in range(n):
        record(i, "r")
    t_rec = (time.perf_counter() - t0) / n
    print(f"loop side per evaluation: to_state() {1e3 * t_state:.2f} ms, EvaluationRecord {1e3 * t_rec:.2f} ms", flush=True)

    for b in (int(x) for x in args.batches.split(",")):
        with tempfile.TemporaryDirectory() as d:
            store = MemoryStore.open(Path(d) / "rate.duckdb")
            run_ids = [f"bench/r{i:04d}" for i in range(args.runs)]
            store.put_runs([RunRecord(run_id=r, campaign_id=None, object_name="elbow_small", condition="none", seed=i,
                                      status="running", bo_state=state) for i, r in enumerate(run_ids)])
            items = [(record(i // args.runs, run_ids[i % args.runs]), state) for i in range(args.evals)]
            t0 = time.perf_counter()
            c0 = time.process_time()
            for k in range(0, len(items), b):
                store.record_evaluations(items[k:k + b])
            wall = time.perf_counter() - t0
            cpu = time.process_time() - c0
            n_rows = store.query("SELECT count(*) FROM episodic", 1)[1][0][0]
            store.close()
        assert n_rows == args.evals, n_rows
        print(f"batch {b:4d}: {args.evals / wall:7.0f} evaluations/s recorded with their snapshot "
              f"({1e3 * wall / args.evals:.2f} ms wall, {1e3 * cpu / args.evals:.2f} ms CPU per evaluation); "
              f"load average {os.getloadavg()[0]:.2f}", flush=True)


if __name__ == "__main__":
    main()
