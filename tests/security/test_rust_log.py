"""`RUST_LOG` turns on Zenoh's own log in every farm process (bofarm.logsetup), on stderr: real
sessions, real ``farm`` processes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PROG = (
    "from bofarm.logsetup import setup_logging; setup_logging(); "
    "from shared.transport import TransportConfig, free_tcp_endpoint, open_session; "
    "open_session(TransportConfig.router(free_tcp_endpoint())).close(); print('python stdout')"
)


def _env(rust_log: str | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"}
    env["PYTHONPATH"] = str(ROOT)
    if rust_log is not None:
        env["RUST_LOG"] = rust_log
    return env


def _run(rust_log: str | None) -> subprocess.CompletedProcess[str]:
    res = subprocess.run([sys.executable, "-c", PROG], capture_output=True, text=True, env=_env(rust_log), timeout=60, cwd=ROOT)  # noqa: S603
    assert res.returncode == 0, res.stderr
    return res


def test_rust_log_env_turns_on_zenoh_log_on_stderr() -> None:
    on = _run("zenoh=info")
    assert "zenoh::net::runtime" in on.stderr
    assert on.stdout == "python stdout\n"  # Zenoh's log left stdout to Python
    off = _run(None)
    assert "zenoh::" not in off.stdout + off.stderr and off.stdout == "python stdout\n"


def test_json_output_stays_parseable_with_rust_log(tmp_path: Path) -> None:
    """A script reading ``farm query --format json`` is not broken by Zenoh's debug log (the CLI first
    asks a coordinator over Zenoh, then reads the file itself)."""
    import json

    from memory import MemoryStore

    db = tmp_path / "m.duckdb"
    MemoryStore.open(db).close()
    farm = [sys.executable, "-m", "bofarm"]
    res = subprocess.run(  # noqa: S603
        [*farm, "query", "SELECT 7 AS x", "--db", str(db), "--format", "json", "--connect", "tcp/127.0.0.1:9"],
        capture_output=True, text=True, env=_env("zenoh=debug"), timeout=120, cwd=ROOT,
    )
    assert res.returncode == 0, res.stderr
    assert "zenoh" in res.stderr  # the debug log was on ...
    assert json.loads(res.stdout) == [{"x": 7}]  # ... and stdout is only the JSON
