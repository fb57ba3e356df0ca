"""`farm coordinator --security` and the CLI's `--security` over mutual TLS with access control:
an operator with a certificate submits and watches a campaign; a client without one gets the
clear "no coordinator answered" message. Real coordinator process, real TLS."""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import sys
import time

import pytest

from tests.environment import need_openssl
import yaml
from typer.testing import CliRunner

from bofarm.cli import app
from coordinator.demo import stop_process, subprocess_env
from shared.errors import TransportError
from shared.transport import free_tcp_endpoint

@pytest.fixture(autouse=True)
def _openssl() -> None:
    need_openssl()


def cli(*args):
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        return CliRunner().invoke(app, [str(a) for a in args])
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)


def test_control_over_mutual_tls(tmp_path):
    from shared.security import create_certificates

    pki = tmp_path / "pki"
    create_certificates(pki, coordinator_hosts=["127.0.0.1"], workers=["w1"], operators=["alice"])
    coord_sec = tmp_path / "coordinator.yaml"
    coord_sec.write_text(yaml.safe_dump({"security": {
        "tls": {"root_ca": str(pki / "ca.pem"), "cert": str(pki / "coordinator.pem"), "key": str(pki / "coordinator.key"), "mtls": True},
        "access_control": {"workers": ["w1"], "operators": ["alice"]},
    }}))
    alice_sec = tmp_path / "alice.yaml"
    alice_sec.write_text(yaml.safe_dump({"security": {
        "tls": {"root_ca": str(pki / "ca.pem"), "cert": str(pki / "operator.alice.pem"), "key": str(pki / "operator.alice.key"), "mtls": True},
    }}))
    ep = free_tcp_endpoint().replace("tcp/", "tls/")
    log = open(tmp_path / "coordinator.log", "ab")  # noqa: SIM115
    proc = subprocess.Popen(  # noqa: S603
        [sys.executable, "-m", "bofarm", "coordinator", "--db", str(tmp_path / "f.duckdb"), "--listen", ep, "--security", str(coord_sec)],
        stdout=log, stderr=subprocess.STDOUT, env=subprocess_env(),
    )
    try:
        t0 = time.monotonic()
        while (res := cli("list", "--connect", ep, "--security", alice_sec, "--json")).exit_code != 0:
            assert proc.poll() is None and time.monotonic() - t0 < 60, (tmp_path / "coordinator.log").read_text()
            time.sleep(0.3)
        camp = tmp_path / "c.yaml"
        camp.write_text("name: tls\nobjects: [ball]\n")
        res = cli("submit", camp, "--connect", ep, "--security", alice_sec)
        assert res.exit_code == 0, res.output
        cid = res.stdout.strip()
        res = cli("status", cid, "--connect", ep, "--security", alice_sec, "--json")
        assert res.exit_code == 0 and json.loads(res.stdout)["campaigns"][0]["campaign_id"] == cid
        # no certificate: refused by TLS / access control, and said so
        res = cli("status", "--connect", ep)
        assert isinstance(res.exception, TransportError) and "no coordinator answered" in str(res.exception)
        # a broken security file is a clear configuration error
        res = cli("status", "--connect", ep, "--security", tmp_path / "missing.yaml")
        assert "does not exist" in str(res.exception)
    finally:
        proc.send_signal(signal.SIGTERM)
        stop_process(proc)
        log.close()
    assert proc.returncode == 0
