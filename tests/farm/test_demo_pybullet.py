"""`farm demo` with the real PyBullet evaluator, as a user runs it: a separate process, a tiny
budget, exit code 0 and the summary table printed (issue 6: it used to abort at exit with
"terminate called without an active exception", exit code 134, after finishing every run)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(240)
def test_pybullet_demo_exits_zero_and_prints_the_summary(tmp_path: Path) -> None:
    db = tmp_path / "demo.duckdb"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200", "PYTHONFAULTHANDLER": "1"}
    # 6 initial evaluations x 2 runs of the known object = the 12 scored iterations the bounds
    # reducer needs; 1 grasp attempt on a heap of 1 object: seconds per evaluation
    cmd = [sys.executable, "-m", "bofarm", "demo", "--workers", "2", "--db", str(db), "--n-init", "6",
           "--n-infill", "0", "--n-final", "1", "--attempts", "1", "--instances", "1"]
    p = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=220)  # noqa: S603
    out = p.stdout + p.stderr
    assert p.returncode == 0, out[-4000:]
    assert "terminate called" not in out
    assert "done in" in p.stdout  # the summary line
    # the summary table: the known object, its sibling without and with meta-learning
    lines = [ln for ln in p.stdout.splitlines() if "elbow_" in ln and ("none" in ln or "bounds" in ln)]
    table = lines[-3:]
    assert any("elbow_small" in ln and "none" in ln for ln in table), p.stdout[-3000:]
    assert any("elbow_large" in ln and "bounds" in ln and ln.count("elbow_small") == 1 for ln in table), p.stdout[-3000:]
    from memory import MemoryStore

    with MemoryStore.open(db, read_only=True) as store:
        assert len(store.evaluations()) == 4 * 7  # 4 runs x (6 + 0 + 1)
        assert store.latest_reduced_bounds("elbow_small") is not None
        assert sorted(r.condition for r in store.run_results()) == ["bounds", "none", "none", "none"]
