"""A CLI whose identity access control denies gets a clear error, not a bare timeout: real
`farm coordinator --security` (mutual TLS + access control) on loopback, real CLI processes.
Zenoh drops denied requests silently; the CLI sees the coordinator's hello answer / liveliness
token and says that access control most probably denied this identity."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.environment import need_openssl
import yaml

from coordinator.demo import stop_process, subprocess_env
from shared.security import create_certificates
from shared.transport import free_tcp_endpoint

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(120)


@pytest.fixture(autouse=True)
def _openssl() -> None:
    need_openssl()


def _tls(pki: Path, me: str) -> dict:
    return {"root_ca": str(pki / "ca.pem"), "cert": str(pki / f"{me}.pem"), "key": str(pki / f"{me}.key"), "mtls": True}


def farm(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "bofarm", *args], capture_output=True, text=True,  # noqa: S603
                          timeout=60, env=subprocess_env(), cwd=ROOT)


def test_worker_identity_cannot_use_the_cli_and_is_told_why(tmp_path: Path) -> None:
    pki = tmp_path / "pki"
    create_certificates(pki, coordinator_hosts=["127.0.0.1"], workers=["w1"], operators=["alice"])
    sec = {}
    for name, doc in {
        "coordinator": {"tls": _tls(pki, "coordinator"), "access_control": {"workers": ["w1"], "operators": ["alice"]}},
        "alice": {"tls": _tls(pki, "operator.alice")},
        "w1": {"tls": _tls(pki, "worker.w1")},
    }.items():
        sec[name] = tmp_path / f"{name}.yaml"
        sec[name].write_text(yaml.safe_dump({"security": doc}))
    ep = free_tcp_endpoint().replace("tcp/", "tls/")
    logf = tmp_path / "coordinator.log"
    log = open(logf, "ab")  # noqa: SIM115
    proc = subprocess.Popen(  # noqa: S603
        [sys.executable, "-m", "bofarm", "coordinator", "--db", str(tmp_path / "f.duckdb"), "--listen", ep, "--security", str(sec["coordinator"])],
        stdout=log, stderr=subprocess.STDOUT, env=subprocess_env(), cwd=ROOT,
    )
    try:
        t0 = time.monotonic()
        while (ok := farm("list", "--connect", ep, "--security", str(sec["alice"]), "--json")).returncode != 0:
            assert proc.poll() is None and time.monotonic() - t0 < 60, logf.read_text() + ok.stderr
            time.sleep(0.3)
        res = farm("list", "--connect", ep, "--security", str(sec["w1"]), "--timeout", "1")
        msg = " ".join(res.stderr.split())
        assert res.returncode == 2, res.stderr
        assert "no reply from the coordinator" in msg and "bofarm/v1/control/list" in msg, msg
        assert "access control most probably denied this identity (worker.w1)" in msg, msg
    finally:
        stop_process(proc)
        log.close()
