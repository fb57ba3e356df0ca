"""A writer killed with SIGKILL mid-stream loses no committed row and leaves a file that opens."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

from memory import MemoryStore

ROOT = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent(
    """
    import sys
    from memory import MemoryStore, RunRecord, EvaluationRecord, EvalPhase
    from shared.evaluation import EvalOutcome, EvalStatus
    params = {f"p{i}": 1.0 + i for i in range(1, 10)}
    with MemoryStore.open(sys.argv[1]) as m:
        m.put_run(RunRecord(run_id="r", object_name="o", condition="c", seed=0))
        print("ready", flush=True)
        i = 0
        while True:
            rec = EvaluationRecord(run_id="r", object_name="o", condition="c", phase=EvalPhase.INFILL,
                                   iteration=i, params=params, seed=i,
                                   outcome=EvalOutcome(status=EvalStatus.OK, score=float(i % 101)))
            m.record_evaluation(rec, run_state={"last": i, "pad": "x" * 2000})
            print(i, flush=True)   # printed only after the commit returned
            i += 1
    """
)


def test_sigkill_during_writes_loses_no_committed_row(tmp_path: Path) -> None:
    path = tmp_path / "m.duckdb"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE,
                             text=True, cwd=ROOT, env=env)
    committed: list[int] = []
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "ready"
        while len(committed) < 100:
            line = child.stdout.readline()
            assert line, f"child died early with code {child.poll()}"
            committed.append(int(line))
        os.kill(child.pid, signal.SIGKILL)  # mid-stream: it is writing the next rows now
    finally:
        if child.poll() is None:
            child.kill()
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL
    # lines the child printed but we had not read yet are committed too
    assert child.stdout is not None
    committed += [int(x) for x in child.stdout.read().split()]
    with MemoryStore.open(path) as m:  # the file opens (the WAL is replayed)
        stored = [it for (it,) in m.query("SELECT iteration FROM episodic ORDER BY 1", limit=10**6)[1]]
        last_state = m.get_run("r").bo_state
    assert set(committed) <= set(stored)
    assert stored == list(range(len(stored)))  # no gaps, no half rows
    assert len(stored) - len(committed) <= 1  # at most the row whose print was cut off
    assert last_state["last"] == stored[-1]  # row and state committed together
