"""`RUST_LOG` turns on Zenoh's own log in every farm process (bofarm.logsetup): real session."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PROG = (
    "from bofarm.logsetup import setup_logging; setup_logging(); "
    "from shared.transport import TransportConfig, free_tcp_endpoint, open_session; "
    "open_session(TransportConfig.router(free_tcp_endpoint())).close()"
)


def _run(rust_log: str | None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"}
    env["PYTHONPATH"] = str(ROOT)
    if rust_log is not None:
        env["RUST_LOG"] = rust_log
    res = subprocess.run([sys.executable, "-c", PROG], capture_output=True, text=True, env=env, timeout=60, cwd=ROOT)  # noqa: S603
    assert res.returncode == 0, res.stderr
    return res.stdout + res.stderr  # Zenoh's log goes to stdout


def test_rust_log_env_turns_on_zenoh_log() -> None:
    assert "zenoh::net::runtime" in _run("zenoh=info")
    assert "zenoh::" not in _run(None)
