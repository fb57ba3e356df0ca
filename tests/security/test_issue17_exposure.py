"""Issue 17, finding 7: closed by default. `farm coordinator` listens on loopback unless told
otherwise; listening on the network without client authentication is refused unless
``--insecure`` (which warns on every start)."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest

from coordinator.demo import stop_process, subprocess_env
from shared.errors import ConfigError
from shared.security import SecurityConfig, TlsSettings, check_exposure, is_loopback_endpoint
from shared.transport import free_tcp_endpoint
from tests.security.attack import farm_cmd

pytestmark = pytest.mark.timeout(120)


def _port() -> str:
    return free_tcp_endpoint().rsplit(":", 1)[1]


def test_listening_on_all_interfaces_without_security_is_refused(tmp_path: Path) -> None:
    ep = f"tcp/0.0.0.0:{_port()}"
    p = subprocess.run(farm_cmd("coordinator", "--db", str(tmp_path / "f.duckdb"), "--listen", ep),
                       capture_output=True, text=True, timeout=60, env=subprocess_env())
    assert p.returncode != 0, p.stdout + p.stderr
    text = p.stdout + p.stderr
    assert "refusing to listen on" in text and "--insecure" in text and "Traceback" not in text, text
    assert not (tmp_path / "f.duckdb").exists()  # refused before anything was created


def test_insecure_flag_starts_and_warns(tmp_path: Path) -> None:
    ep = f"tcp/0.0.0.0:{_port()}"
    log = tmp_path / "c.log"
    with open(log, "wb") as f:
        p = subprocess.Popen(farm_cmd("coordinator", "--db", str(tmp_path / "f.duckdb"), "--listen", ep, "--insecure"),
                             stdout=f, stderr=subprocess.STDOUT, env=subprocess_env())
    try:
        end = time.monotonic() + 60
        while "coordinator on" not in log.read_text() and time.monotonic() < end and p.poll() is None:
            time.sleep(0.2)
        text = log.read_text()
        assert p.poll() is None, text
        assert "INSECURE" in text and "forge results" in text, text
    finally:
        stop_process(p)


@pytest.mark.parametrize(("ep", "local"), [
    ("tcp/127.0.0.1:7447", True), ("tcp/127.1.2.3:1", True), ("tcp/[::1]:7447", True),
    ("tls/localhost:7447", True), ("tcp/0.0.0.0:7447", False), ("tcp/[::]:7447", False),
    ("tcp/10.0.0.5:7447", False), ("tls/coord.lan:7447", False),
])
def test_loopback_endpoints(ep: str, local: bool) -> None:
    assert is_loopback_endpoint(ep) is local


def test_exposure_rules(tmp_path: Path) -> None:
    net = ["tcp/0.0.0.0:7447"]
    assert check_exposure(["tcp/127.0.0.1:7447"], None, False) is None
    with pytest.raises(ConfigError, match="without client authentication"):
        check_exposure(net, None, False)
    with pytest.raises(ConfigError):
        check_exposure(net, SecurityConfig(), False)  # an empty config is no protection
    tls_only = SecurityConfig.model_construct(tls=TlsSettings.model_construct(mtls=False), auth=None)
    with pytest.raises(ConfigError, match="admits any client"):
        check_exposure(["tls/0.0.0.0:7447"], tls_only, False)
    mtls = SecurityConfig.model_construct(tls=TlsSettings.model_construct(mtls=True), auth=None)
    assert check_exposure(["tls/0.0.0.0:7447"], mtls, False) is None
    warn = check_exposure(net, None, True)
    assert warn is not None and "INSECURE" in warn
