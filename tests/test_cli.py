import json
import logging
import subprocess
import sys

from typer.testing import CliRunner

from bofarm.cli import app
from bofarm.logsetup import JsonFormatter


def test_help_lists_commands() -> None:
    res = CliRunner().invoke(app, ["--help"])
    assert res.exit_code == 0
    assert "info" in res.output


def test_version() -> None:
    res = CliRunner().invoke(app, ["--version"])
    assert res.exit_code == 0 and "bofarm" in res.output


def test_console_script_runs_in_a_fresh_interpreter() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "bofarm", "--help"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert "Usage" in out.stdout


def test_json_log_formatter() -> None:
    rec = logging.LogRecord("bofarm.x", logging.INFO, __file__, 1, "hello %s", ("w",), None)
    doc = json.loads(JsonFormatter().format(rec))
    assert doc["msg"] == "hello w" and doc["level"] == "INFO" and doc["logger"] == "bofarm.x"
