"""Every file in deploy/ is valid: the example process configs load into the real
TransportConfig and SecurityConfig and produce Zenoh settings zenoh accepts; the access-control
example works end to end on loopback; the systemd units have what operations.md promises."""

from __future__ import annotations

import configparser
import json
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from shared.security import SecurityConfig
from shared.transport import TransportConfig
from tests.security.conftest import Certs
from tests.security.zhelpers import free_port

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / "deploy" / "config").rglob("*.yaml"))
UNITS = sorted((ROOT / "deploy" / "systemd").glob("*.service"))


def localise(path: Path, certs: Certs, etc: Path, endpoint: str | None = None) -> dict:  # type: ignore[type-arg]
    """The example with /etc/bofarm/pki -> the test PKI, other /etc/bofarm files -> ``etc``
    (created 0600), and optionally every endpoint replaced by ``endpoint``."""
    text = path.read_text().replace("/etc/bofarm/pki/", f"{certs.dir}/").replace("/etc/bofarm/", f"{etc}/")
    doc = yaml.safe_load(text)
    for f in _strings(doc):
        p = Path(f)
        if p.parent == etc and not p.exists():  # a secret file the example names
            p.write_text("operator.alice:pw\n" if p.name == "users.txt" else "pw\n")
            p.chmod(0o600)
    if endpoint is not None:
        t = doc["transport"]
        for k in ("listen", "connect"):
            if t.get(k):
                t[k] = [endpoint]
    return doc


def _strings(x: object) -> list[str]:
    if isinstance(x, dict):
        return [s for v in x.values() for s in _strings(v)]
    if isinstance(x, list):
        return [s for v in x for s in _strings(v)]
    return [x] if isinstance(x, str) else []


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_example_configs_are_valid(path: Path, certs: Certs, tmp_path: Path) -> None:
    import zenoh
    doc = localise(path, certs, tmp_path)
    assert set(doc) == {"transport", "security"}, "an example has a transport: and a security: section"
    transport = TransportConfig(**doc["transport"])
    sec = SecurityConfig.parse(doc["security"], source=str(path))
    entries = {**transport.to_json5(), **sec.to_json5(transport.mode, transport.listen, transport.connect)}
    conf = zenoh.Config()
    for k, v in entries.items():
        conf.insert_json5(k, json.dumps(v))
    # the file loads the same way through from_file (security: section)
    assert SecurityConfig.from_file(path).model_dump().keys() == sec.model_dump().keys()
    # the comments' promises
    setup = path.parent.name
    if setup == "plain-lan":
        assert entries.get("transport/link/tls/root_ca_certificate") is None
    else:
        assert all(e.startswith("tls/") for e in (*transport.listen, *transport.connect))
    if setup in ("mtls", "access-control"):
        assert entries["transport/link/tls/enable_mtls"] is True
    if setup == "access-control" and transport.mode.value == "router":
        assert entries["access_control"]["default_permission"] == "deny"


def test_access_control_example_end_to_end(certs: Certs, tmp_path: Path) -> None:
    """deploy/config/access-control as written (paths and host localised to loopback)."""
    from shared import keys
    from shared.errors import NoReplyError
    from shared.security import get_or_explain
    from shared.transport import open_session

    ep = f"tls/127.0.0.1:{free_port()}"
    d = ROOT / "deploy" / "config" / "access-control"

    def session(name: str):  # type: ignore[no-untyped-def]
        doc = localise(d / name, certs, tmp_path, ep)
        t = TransportConfig(**doc["transport"], **({"connect_timeout_s": 2.0} if doc["transport"]["mode"] == "client" else {}))
        sec = SecurityConfig.parse(doc["security"])
        from shared.transport import Mode

        class _T(TransportConfig):  # the proposed two-line merge
            security: SecurityConfig = SecurityConfig()

            def to_json5(self):  # type: ignore[no-untyped-def]
                out = super().to_json5()
                out.update(self.security.to_json5(self.mode, self.listen, self.connect))
                return out

        assert t.mode in (Mode.ROUTER, Mode.CLIENT)
        return open_session(_T(**t.model_dump(), security=sec))

    coord = session("coordinator.yaml")
    try:
        token = coord.liveliness().declare_token("bofarm/v1/liveliness/coordinator")
        q = coord.declare_queryable(keys.control("status"), lambda query: query.reply(query.key_expr, b"ok"))
        op, w1 = session("operator-alice.yaml"), session("worker-w1.yaml")
        try:
            got: list[bytes] = []
            for _ in range(20):
                got = [r.ok.payload.to_bytes() for r in op.get(keys.control("status"), timeout=1.0) if r.ok]
                if got:
                    break
            assert got == [b"ok"]
            with pytest.raises(NoReplyError, match=r"denied this identity \(worker.w1\)"):
                get_or_explain(w1, keys.control("status"), timeout_s=1.0, identity_name="worker.w1")
        finally:
            op.close()
            w1.close()
        q.undeclare()
        token.undeclare()
    finally:
        coord.close()


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_systemd_units(unit: Path) -> None:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_string(unit.read_text())
    svc = cp["Service"]
    assert svc["User"] == "bofarm" and svc["Group"] == "bofarm"
    assert svc["Restart"] in ("on-failure", "always") and float(svc["RestartSec"]) > 0
    assert "EnvironmentFile" in svc and svc["KillSignal"] == "SIGTERM"
    assert "--security ${BOFARM_SECURITY}" in svc["ExecStart"]
    assert cp["Install"]["WantedBy"] == "multi-user.target"
    if shutil.which("systemd-analyze"):
        res = subprocess.run(["systemd-analyze", "verify", "--man=no", str(unit)], capture_output=True, text=True, timeout=60)
        problems = [line for line in (res.stdout + res.stderr).splitlines()
                    if line.strip() and "is not executable" not in line and "/opt/bofarm" not in line]
        assert problems == [], problems
