"""Regenerate docs/img/report_*.png: a report of a SYNTHETIC paper-sized memory (not results).

7 targets x {none, bounds} x 6 runs, budget 10 + 20 + 5, scores drawn by tests/report/synthetic.py.
Run from the repository root: ``/tmp/venv/bin/python -m tests.report.make_screenshots``.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from coordinator.report import build_report
from memory import MemoryStore
from tests.report.synthetic import fill_campaign

PAIRS = {"elbow_large": "elbow_small", "pipe_long": "pipe_short", "bracket_wide": "bracket_narrow",
         "hammer_large": "hammer_small", "bottle_round": "bottle_flat", "box_large": "box_small",
         "ring_large": "ring_small"}
DIFFICULTY = {"elbow_large": 40, "pipe_long": 55, "bracket_wide": 35, "hammer_large": 60,
              "bottle_round": 50, "box_large": 62, "ring_large": 45}


def main(dest: Path = Path("docs/img")) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "synthetic.duckdb"
        with MemoryStore.open(db) as m:
            fill_campaign(m, cid="synthetic-000000", name="synthetic example (not results)", seed=2020, runs=6,
                          source=PAIRS, budget={"n_init": 10, "n_infill": 20, "n_final": 5},
                          difficulty=DIFFICULTY, gain=6.0)
        with MemoryStore.open(db, read_only=True) as m:
            rep = build_report(m, "synthetic-000000", Path(tmp) / "report")
        dest.mkdir(parents=True, exist_ok=True)
        for name in ("fig5_iterations.png", "fig6_final_boxplot.png", "fig7_paired_means.png"):
            shutil.copy(rep.files[name], dest / f"report_{name}")
        for name in ("results.md", "bounds.md", "tests.md"):
            print(rep.files[name].read_text())


if __name__ == "__main__":
    main()
