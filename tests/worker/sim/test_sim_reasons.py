"""benchmarks/sim_reasons.py, the attempt-reason tally behind each simulator version, runs and
counts every attempt of every set (a real evaluation at full settings)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def test_sim_reasons_counts_every_attempt(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "sim_reasons.py"), "ball", "--k", "1", "--procs", "1",
                          "--top", "20"], capture_output=True, text=True, timeout=300, cwd=ROOT,
                         env={"BOFARM_CACHE_DIR": str(tmp_path), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr
    head = re.search(r"ball: mean ([\d.]+) % over 1 sets, [\d.]+ s CPU each; (\d+) attempts:", out.stdout)
    assert head, out.stdout
    counts = [int(m.group(1)) for m in re.finditer(r"^\s+(\d+)\s+(delivered|dropped|missed|no_candidate|physics_error)\s",
                                                     out.stdout, re.M)]
    assert int(head.group(2)) == 15 == sum(counts), out.stdout
    assert "#" in out.stdout  # the reasons' numbers are masked
