"""The backup/restore recipe of docs/operations.md, run as written on a small DuckDB file."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_backup_and_restore_recipe(tmp_path: Path) -> None:
    import duckdb
    doc = (ROOT / "docs" / "operations.md").read_text()
    m = re.search(r"<!-- backup:begin -->\n```sh\n(.*?)```\n<!-- backup:end -->", doc, re.S)
    assert m, "the backup block is missing from docs/operations.md"
    con = duckdb.connect(str(tmp_path / "farm.duckdb"))
    con.execute("CREATE TABLE episodic (run_id VARCHAR, iteration INTEGER, score DOUBLE)")
    con.execute("INSERT INTO episodic VALUES ('r1', 0, 12.5), ('r1', 1, 80.0)")
    con.close()
    script = m.group(1).replace("python3 ", f"{sys.executable} ")
    res = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    for name in ("backup-farm.duckdb", "restored.duckdb", "restored-from-export.duckdb"):
        c = duckdb.connect(str(tmp_path / name), read_only=True)
        assert c.execute("SELECT run_id, iteration, score FROM episodic ORDER BY iteration").fetchall() == [
            ("r1", 0, 12.5), ("r1", 1, 80.0)]
        c.close()
    assert (tmp_path / "backup-export" / "schema.sql").is_file()
