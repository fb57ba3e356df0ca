"""`farm demo` end to end (trivial evaluator: seconds instead of minutes) and clean exit."""

from __future__ import annotations

import json
import logging
import os
import threading
from pathlib import Path

from typer.testing import CliRunner

from bofarm.cli import app


def _children_running_workers() -> list[str]:
    me = str(os.getpid())
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        ppid = stat.rsplit(")", 1)[1].split()[1]
        if ppid == me and "worker" in cmd:
            out.append(cmd)
    return out


def test_demo_runs_the_meta_learning_campaign_and_exits_cleanly(tmp_path):
    db = tmp_path / "demo.duckdb"
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        res = CliRunner().invoke(app, ["demo", "--evaluator", "trivial", "--db", str(db), "--json"])
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    rows = {(r[0], r[1]): r for r in out["rows"]}
    assert set(rows) == {("elbow_small", "none"), ("elbow_large", "none"), ("elbow_large", "bounds")}
    assert rows[("elbow_small", "none")][2] == 2  # two runs of the known object
    assert rows[("elbow_large", "bounds")][6] == "elbow_small"  # the source it learned from
    assert "Small budget for a quick demo" in res.output
    assert _children_running_workers() == []
    # every thread of the farm was joined: none is left to end during interpreter exit (the pump
    # thread once dropped the last reference to the PointNet model there and aborted `farm demo`)
    assert [t.name for t in threading.enumerate() if t.name.startswith("bofarm-")] == []
    # the memory was kept (given --db) and holds every evaluation: 4 runs x (8 + 8 + 3)
    from memory import MemoryStore

    with MemoryStore.open(db, read_only=True) as store:
        assert len(store.evaluations()) == 76
        assert store.latest_reduced_bounds("elbow_small") is not None
