"""A separate reader of a running farm's live copy, as any DuckDB client would be (plain duckdb, no
bofarm import): ``python tests/farm/live_reader.py LIVE STOPFILE``. Until STOPFILE exists it opens
LIVE read-only again and again and prints one JSON line per snapshot it saw: the evaluation count
and the consistency violations found in that snapshot (a run ahead of its rows)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import duckdb

CHECKS = {
    # a run's BO snapshot counts exactly its told evaluations (the trivial evaluator never fails)
    "state_ahead_of_rows": """
        SELECT count(*) FROM runs r
        WHERE r.bo_state IS NOT NULL AND
              json_array_length(r.bo_state->'observations') + json_array_length(r.bo_state->'final_scores')
              <> (SELECT count(*) FROM episodic e WHERE e.run_id = r.run_id AND e.status = 'ok')""",
    # a result only after all its final evaluations
    "result_ahead_of_rows": """
        SELECT count(*) FROM run_results x
        WHERE len(x.final_scores) <> (SELECT count(*) FROM episodic e WHERE e.run_id = x.run_id AND e.phase = 'final')""",
    # a run done only with its result
    "done_without_result": """
        SELECT count(*) FROM runs r WHERE r.status = 'done' AND r.run_id NOT IN (SELECT run_id FROM run_results)""",
    # rows only of runs the copy knows
    "rows_without_run": "SELECT count(*) FROM episodic WHERE run_id NOT IN (SELECT run_id FROM runs)",
}


def main() -> None:
    live, stop = Path(sys.argv[1]), Path(sys.argv[2])
    last = None
    while not stop.exists():
        if live.exists():
            try:
                c = duckdb.connect(str(live), read_only=True)
            except duckdb.Error as e:  # must not happen: the copy is replaced whole
                print(json.dumps({"error": str(e)}), flush=True)
                continue
            try:
                n = c.execute("SELECT count(*) FROM episodic").fetchall()[0][0]
                key = (n, c.execute("SELECT count(*) FROM runs WHERE status = 'done'").fetchall()[0][0])
                if key != last:
                    bad = {k: c.execute(q).fetchall()[0][0] for k, q in CHECKS.items()}
                    print(json.dumps({"t": time.time(), "evaluations": n, "done": key[1], "bad": bad}), flush=True)
                    last = key
            finally:
                c.close()
        time.sleep(0.05)


if __name__ == "__main__":
    main()
