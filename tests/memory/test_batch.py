"""`MemoryStore.record_evaluations`: several results in one transaction, with the guarantees of
`record_evaluation` (idempotent keys, row + BO snapshot together, all or nothing, crash safety)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from memory import EvalPhase, EvaluationRecord, MemoryStore, RunRecord
from shared.errors import MemoryStoreError
from shared.evaluation import EvalOutcome, EvalStatus

ROOT = Path(__file__).resolve().parents[2]
PARAMS = {f"p{i}": 1.0 + i for i in range(1, 10)}


def _rec(run: str, it: int, score: float = 50.0, attempt: int = 0) -> EvaluationRecord:
    return EvaluationRecord(run_id=run, object_name="o", condition="c", phase=EvalPhase.INFILL, iteration=it,
                            attempt_id=attempt, params=PARAMS, seed=it,
                            outcome=EvalOutcome(status=EvalStatus.OK, score=score))


def _open(tmp_path: Path, name: str = "m.duckdb") -> MemoryStore:
    m = MemoryStore.open(tmp_path / name)
    for r in ("a", "b"):
        m.put_run(RunRecord(run_id=r, object_name="o", condition="c", seed=0))
    return m


def _content(m: MemoryStore) -> tuple[list[tuple], dict[str, object]]:
    rows = m.query("SELECT run_id, iteration, attempt_id, score, seed FROM episodic ORDER BY 1, 2, 3", limit=10**6)[1]
    return [tuple(r) for r in rows], {r: m.get_run(r).bo_state for r in ("a", "b")}


def test_batch_equals_the_same_writes_one_by_one(tmp_path: Path) -> None:
    items = [(_rec("a", 0, 10.0), {"a": 0}), (_rec("b", 0, 20.0), {"b": 0}), (_rec("a", 1, 30.0), {"a": 1}),
             (_rec("a", 0, 99.0), {"a": "dup"}),  # duplicate of the first item: not stored, state untouched
             (_rec("b", 1, 40.0), None), (_rec("a", 1, 30.0, attempt=1), {"a": 2})]
    with _open(tmp_path, "one.duckdb") as m1:
        one = [m1.record_evaluation(r, s) for r, s in items]
        want = _content(m1)
    with _open(tmp_path, "batch.duckdb") as m2:
        got = m2.record_evaluations(items)
        assert got == one == [True, True, True, False, True, True]
        assert _content(m2) == want
        assert want[1] == {"a": {"a": 2}, "b": {"b": 0}}  # last inserted item with a state wins
        # a second batch of the same items stores nothing, not even a state
        assert m2.record_evaluations(items) == [False] * len(items)
        assert _content(m2) == want
        assert m2.record_evaluations([]) == []


def test_batch_is_all_or_nothing(tmp_path: Path) -> None:
    with _open(tmp_path) as m:
        m.record_evaluation(_rec("a", 0), {"v": 0})
        with pytest.raises(MemoryStoreError, match="unknown run 'zz'"):
            m.record_evaluations([(_rec("a", 1), {"v": 1}), (_rec("zz", 0), {"v": 2}), (_rec("b", 0), {"v": 3})])
        assert _content(m) == ([("a", 0, 0, 50.0, 0)], {"a": {"v": 0}, "b": None})
        # the store is still usable
        assert m.record_evaluations([(_rec("a", 1), {"v": 1})]) == [True]


def test_batch_larger_than_one_insert_statement(tmp_path: Path) -> None:
    with _open(tmp_path) as m:
        items = [(_rec("a" if i % 2 else "b", i), {"last": i}) for i in range(150)]  # > _INSERT_CHUNK rows
        assert m.record_evaluations(items) == [True] * 150
        rows, states = _content(m)
        assert len(rows) == 150
        assert states == {"a": {"last": 149}, "b": {"last": 148}}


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
            batch = []
            for _ in range(5):
                rec = EvaluationRecord(run_id="r", object_name="o", condition="c", phase=EvalPhase.INFILL,
                                       iteration=i, params=params, seed=i,
                                       outcome=EvalOutcome(status=EvalStatus.OK, score=float(i % 101)))
                batch.append((rec, {"last": i, "pad": "x" * 2000}))
                i += 1
            m.record_evaluations(batch)
            print(i, flush=True)   # printed only after the commit returned
    """
)


def test_sigkill_during_batched_writes_keeps_whole_batches(tmp_path: Path) -> None:
    path = tmp_path / "m.duckdb"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True,  # noqa: S603
                             cwd=ROOT, env=env)
    committed: list[int] = []
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "ready"
        while len(committed) < 30:
            line = child.stdout.readline()
            assert line, f"child died early with code {child.poll()}"
            committed.append(int(line))
        os.kill(child.pid, signal.SIGKILL)
    finally:
        if child.poll() is None:
            child.kill()
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL
    assert child.stdout is not None
    committed += [int(x) for x in child.stdout.read().split()]
    with MemoryStore.open(path) as m:
        stored = [it for (it,) in m.query("SELECT iteration FROM episodic ORDER BY 1", limit=10**6)[1]]
        last_state = m.get_run("r").bo_state
    assert stored == list(range(len(stored)))  # no gaps
    assert len(stored) % 5 == 0  # whole batches only
    assert committed[-1] <= len(stored) <= committed[-1] + 5  # at most the batch whose print was cut off
    assert last_state["last"] == stored[-1]  # rows and state committed together
