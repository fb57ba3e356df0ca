"""Issue 21, item 5: `farm status` / `farm list` / `farm demo` / `farm query` tables readable at 80
columns: no key cell cut to an ellipsis, no line wider than the terminal; --wide shows full run
ids and every column."""

from __future__ import annotations

import io

from rich.console import Console

from bofarm.commands.farm import render_campaigns, render_query, render_status
from shared.protocol_control import CampaignInfo, RunInfo, StatusReply, WorkerInfo

CID = "elbow-transfer-3fa2c1"
RUNS = [("elbow_small", "none", None), ("elbow_small", "none", None), ("elbow_large", "none", None),
        ("elbow_large", "bounds", "elbow_small"), ("elbow_large", "transfer", "elbow_small")]
WORKERS = ["workstation-07.lab.example.org-123456", "local-w1"]


def reply(priority: int = 0) -> StatusReply:
    runs = [RunInfo(run_id=f"{CID}/{obj}/{cond}/{i}", object_name=obj, condition=cond, run_index=i,
                    state="running" if i > 2 else "done", phase="infill" if i > 2 else "done",
                    iteration=12 if i > 2 else 35, total=35, pending=2 if i > 2 else 0, best=87.5,
                    final_mean=None if i > 2 else 83.33, source=src)
            for i, (obj, cond, src) in enumerate(RUNS)]
    camp = CampaignInfo(campaign_id=CID, name="elbow transfer with meta-learning", state="running",
                        priority=priority, created_at=1.7e9, n_runs=5, n_done=3, evaluations=129,
                        planned_evaluations=175, runs=runs)
    ws = [WorkerInfo(worker_id=WORKERS[0], slots=16, busy=3, done=1200, failures=1, last_seen_s=0.4),
          WorkerInfo(worker_id=WORKERS[1], slots=1, busy=1, done=40, failures=0, last_seen_s=1.2)]
    return StatusReply(ok=True, campaigns=[camp], workers=ws, queued_jobs=3, security="loopback")


def text_of(renderable: object, width: int) -> str:
    con = Console(width=width, file=io.StringIO(), force_terminal=False, color_system=None, record=True)
    con.print(renderable)
    return con.export_text()


def lines_with(text: str, value: str) -> list[str]:
    return [ln for ln in text.splitlines() if value in ln]


def test_status_at_80_columns_cuts_no_key_cell() -> None:
    text = text_of(render_status(reply()), 80)
    assert "…" not in text, text
    assert max(map(len, text.splitlines())) <= 80
    for key in [CID, *WORKERS, "elbow_small", "elbow_large", "transfer", "bounds", "infill", "12/35 +2",
                "129/175", "83.3", "87.5"]:
        assert lines_with(text, key), f"{key!r} is not whole on any line:\n{text}"
    # the bounds run's row has its object, condition and source whole on one line
    assert [ln for ln in text.splitlines() if "bounds" in ln and "elbow_large" in ln and "elbow_small" in ln]


def test_status_at_80_columns_drops_low_value_columns_and_shows_priority_when_set() -> None:
    text = text_of(render_status(reply()), 80)
    assert "prio" not in text and "progress" not in text and "━" not in text
    assert "73%" in text  # 129/175 of the evaluations (rounded down), instead of the bar
    assert "prio" in text_of(render_campaigns(reply(priority=5).campaigns), 80)


def test_wide_shows_full_run_ids_and_every_column() -> None:
    text = text_of(render_status(reply(), wide=True), 200)
    for i, (obj, cond, _) in enumerate(RUNS):
        assert lines_with(text, f"{CID}/{obj}/{cond}/{i}"), text
    assert "prio" in text and "progress" in text and "submitted" in text
    narrow_wide = text_of(render_status(reply(), wide=True), 80)  # folded, never cut
    assert "…" not in narrow_wide and max(map(len, narrow_wide.splitlines())) <= 80


def test_demo_results_and_query_tables_at_80_columns() -> None:
    cols = ["object", "condition", "runs", "final_mean", "min", "max", "source"]
    rows = [["elbow_large", "transfer", 10, 55.04, 50.0, 60.0, "elbow_small"],
            ["elbow_large", "none", 10, 45.0, 40.0, 50.0, None]]
    text = text_of(render_query(cols, rows, "table", False), 80)
    assert "…" not in text, text
    for key in [*cols, "elbow_large", "elbow_small", "transfer", "55.04", "NULL"]:
        assert lines_with(text, key), f"{key!r} not whole:\n{text}"
    reason = "physics blew up: " + "the gripper went through the heap " * 6
    long = text_of(render_query(["run_id", "failure_reason"], [[f"{CID}/elbow_large/none/0", reason]], "table", False), 80)
    assert "…" not in long and max(map(len, long.splitlines())) <= 80
    assert lines_with(long, f"{CID}/elbow_large/none/0")  # the id is whole; the long reason is folded
    assert "".join(long.split()).count("".join(reason.split())) == 1  # all of it is there
