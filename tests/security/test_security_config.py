"""SecurityConfig -> Zenoh entries, refusals of insecure combinations, the ACL policy, the
explanation of a missing reply, and the certificate recipe (openssl, real files)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bofarm.cli import app
from shared.errors import ConfigError
from shared.security import (
    AccessControlSettings,
    PasswordAuth,
    SecurityConfig,
    TlsSettings,
    explain_no_reply,
    farm_acl_policy,
    identity,
    inspect_certificate,
)
from tests.security.conftest import Certs

TLS_EP = ["tls/0.0.0.0:7447"]
TO_COORD = ["tls/coord.lan:7447"]


def coord_tls(certs: Certs, **kw: object) -> TlsSettings:
    return TlsSettings(root_ca=certs.ca, cert=certs.pem("coordinator"), key=certs.key("coordinator"), **kw)  # type: ignore[arg-type]


def test_plain_lan_sets_nothing() -> None:
    assert SecurityConfig().to_json5("router", ["tcp/0.0.0.0:7447"]) == {}
    assert SecurityConfig().describe() == "no transport security (plain LAN)"


def test_tls_router_and_client_entries(certs: Certs) -> None:
    r = SecurityConfig(tls=coord_tls(certs, mtls=True)).to_json5("router", TLS_EP)
    assert r == {
        "transport/link/tls/root_ca_certificate": str(certs.ca.resolve()),
        "transport/link/tls/enable_mtls": True,
        "transport/link/tls/listen_certificate": str(certs.pem("coordinator").resolve()),
        "transport/link/tls/listen_private_key": str(certs.key("coordinator").resolve()),
        "transport/link/protocols": ["tls", "quic"],
    }
    w = "worker.w1"
    c = SecurityConfig(tls=TlsSettings(root_ca=certs.ca, cert=certs.pem(w), key=certs.key(w), mtls=True))
    e = c.to_json5("client", (), TO_COORD)
    assert e["transport/link/tls/connect_certificate"].endswith("worker.w1.pem")
    assert e["transport/link/tls/connect_private_key"].endswith("worker.w1.key")
    assert e["transport/link/tls/verify_name_on_connect"] is True
    assert "transport/link/tls/listen_certificate" not in e


def test_mode_enum_like_values_are_accepted(certs: Certs) -> None:
    class Mode:  # shared.transport.Mode is a str Enum with .value
        value = "client"

    e = SecurityConfig(tls=TlsSettings(root_ca=certs.ca)).to_json5(Mode(), (), TO_COORD)
    assert e["transport/link/tls/enable_mtls"] is False


@pytest.mark.parametrize(
    ("build", "mode", "listen", "connect", "needle"),
    [
        # user/password alone does not encrypt
        (lambda c, t: SecurityConfig(auth=PasswordAuth(user="u", password="p")), "client", [], ["tcp/h:7447"], "unencrypted"),
        # TLS settings but a plain endpoint
        (lambda c, t: SecurityConfig(tls=TlsSettings(root_ca=c.ca)), "client", [], ["tcp/h:7447"], "not TLS"),
        # a tls/ endpoint without TLS settings
        (lambda c, t: SecurityConfig(), "client", [], ["tls/h:7447"], "no `tls` settings"),
        # a TLS router needs its own certificate
        (lambda c, t: SecurityConfig(tls=TlsSettings(root_ca=c.ca)), "router", TLS_EP, [], "needs its own certificate"),
        # mTLS client without a certificate
        (lambda c, t: SecurityConfig(tls=TlsSettings(root_ca=c.ca, mtls=True)), "client", [], TO_COORD, "must present a certificate"),
        # cert without key
        (lambda c, t: SecurityConfig(tls=TlsSettings(root_ca=c.ca, cert=c.pem("coordinator"))), "router", TLS_EP, [], "go together"),
        # missing files
        (lambda c, t: SecurityConfig(tls=TlsSettings(root_ca=t / "nope.pem")), "client", [], TO_COORD, "does not exist"),
        # ACL on a client
        (lambda c, t: SecurityConfig(tls=coord_tls(c, mtls=True), access_control=AccessControlSettings(workers=("w1",))),
         "client", [], TO_COORD, "enforced by the router"),
        # ACL by certificate without mTLS
        (lambda c, t: SecurityConfig(tls=coord_tls(c), access_control=AccessControlSettings(workers=("w1",))),
         "router", TLS_EP, [], "needs mutual TLS"),
        # ACL by user name without a dictionary
        (lambda c, t: SecurityConfig(tls=coord_tls(c), access_control=AccessControlSettings(identify_by="username", workers=("w1",))),
         "router", TLS_EP, [], "needs user/password"),
        # ACL listing nobody
        (lambda c, t: SecurityConfig(tls=coord_tls(c, mtls=True), access_control=AccessControlSettings()),
         "router", TLS_EP, [], "nobody"),
        # router with user/password but no dictionary admits anybody
        (lambda c, t: SecurityConfig(tls=coord_tls(c), auth=PasswordAuth(user="u", password="p")), "router", TLS_EP, [], "dictionary_file"),
        # client: exactly one of password / password_file
        (lambda c, t: SecurityConfig(tls=TlsSettings(root_ca=c.ca), auth=PasswordAuth(user="u")), "client", [], TO_COORD, "exactly one"),
        (lambda c, t: SecurityConfig(tls=TlsSettings(root_ca=c.ca), auth=PasswordAuth(password="p")), "client", [], TO_COORD, "auth.user"),
        (lambda c, t: SecurityConfig(), "satellite", [], [], "unknown Zenoh mode"),
    ],
)
def test_insecure_or_inconsistent_combinations_are_refused(
    certs: Certs, tmp_path: Path, build, mode: str, listen: list[str], connect: list[str], needle: str  # type: ignore[no-untyped-def]
) -> None:
    with pytest.raises(ConfigError, match=needle):
        build(certs, tmp_path).to_json5(mode, listen, connect)


def test_plaintext_auth_only_when_explicitly_allowed(tmp_path: Path) -> None:
    pw = tmp_path / "pw"
    pw.write_text("s3cret\n")
    pw.chmod(0o600)
    sec = SecurityConfig(auth=PasswordAuth(user="worker.w1", password_file=pw), allow_plaintext_auth=True)
    assert sec.to_json5("client", (), ["tcp/h:7447"]) == {
        "transport/auth/usrpwd/user": "worker.w1",
        "transport/auth/usrpwd/password": "s3cret",
    }


def test_world_readable_secrets_are_refused(certs: Certs, tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("a:b\n")
    users.chmod(0o644)
    sec = SecurityConfig(tls=coord_tls(certs), auth=PasswordAuth(dictionary_file=users))
    with pytest.raises(ConfigError, match="chmod o-rwx"):
        sec.to_json5("router", TLS_EP)
    relaxed = SecurityConfig(tls=coord_tls(certs), auth=PasswordAuth(dictionary_file=users), check_permissions=False)
    assert relaxed.to_json5("router", TLS_EP)["transport/auth/usrpwd/dictionary_file"] == str(users.resolve())


def test_acl_policy_follows_issue_8() -> None:
    acl = farm_acl_policy(AccessControlSettings(workers=("w1", "w2"), operators=("alice", "bob")))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert all(r["permission"] == "allow" for r in acl["rules"])
    assert rules["worker-w1-serve-in"]["key_exprs"] == ["bofarm/v1/worker/w1/**"]
    assert rules["worker-w1-serve-in"]["messages"] == ["declare_queryable", "reply"]
    assert rules["worker-w2-liveliness"]["key_exprs"] == ["bofarm/v1/liveliness/worker/w2/**"]
    assert rules["assets-in"]["key_exprs"] == ["bofarm/v1/asset/*"]
    assert rules["control-in"] == {
        "id": "control-in", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
        "key_exprs": [f"bofarm/v1/control/{n}" for n in ("submit", "cancel", "status", "list", "query")],
    }
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["worker-w1"]["cert_common_names"] == ["worker.w1"]
    assert subjects["operators"]["cert_common_names"] == ["operator.alice", "operator.bob"]
    pol = {p["id"]: p for p in acl["policies"]}
    # no worker policy grants anything on the control keys
    worker_rules = {r for p in acl["policies"] if any(s.startswith("worker") for s in p["subjects"]) for r in p["rules"]}
    assert not any("control" in k for r in worker_rules for k in rules[r]["key_exprs"])
    assert pol["policy-operators"]["rules"] == ["control-in", "control-out"]
    # user names instead of certificate CNs
    by_user = farm_acl_policy(AccessControlSettings(identify_by="username", workers=("w1",)))
    assert {"id": "worker-w1", "usernames": ["worker.w1"]} in by_user["subjects"]
    # ids must be unique (zenoh refuses duplicates)
    assert len(rules) == len(acl["rules"]) and len(pol) == len(acl["policies"])


def test_acl_patterns_include_every_key_of_shared_keys() -> None:
    """Contract with shared.keys: each concrete farm key is inside the grant meant for it, and
    outside the grants of other identities (checked with Zenoh's own inclusion)."""
    import zenoh
    from shared import keys
    from shared.security import DEFAULT_KEYS as L

    inc = lambda pat, key: zenoh.KeyExpr(pat).includes(zenoh.KeyExpr(key))  # noqa: E731
    w1_jobs, w1_live = L.for_worker(L.worker_jobs, "w1"), L.for_worker(L.worker_liveliness, "w1")
    for key in (keys.slot_job("w1", 0), keys.slot_job("w1", 31), keys.worker_slot_jobs("w1"),
                keys.slot_fate("w1", 0), keys.worker_slot_fates("w1")):
        assert inc(w1_jobs, key)
        assert not inc(L.for_worker(L.worker_jobs, "w2"), key)
    assert inc(w1_live, keys.worker_liveliness("w1", 4))
    assert not inc(w1_live, keys.worker_liveliness("w10", 4))
    assert inc(L.assets, keys.asset("ab" * 32))
    assert [c for c in L.control if c == keys.control("submit")]
    assert set(L.control) == {keys.control(n) for n in keys.CONTROL_NAMES}
    # a wider declaration is not inside a worker's grant, so the ACL denies it
    assert not inc(w1_jobs, f"{keys.PREFIX}/worker/**")
    assert not inc(w1_live, keys.LIVELINESS_WORKERS)


def test_bad_names_are_refused() -> None:
    with pytest.raises(ConfigError, match="not allowed"):
        identity("worker", "w/1")
    with pytest.raises(ValueError, match="not a valid"):
        AccessControlSettings(workers=("ok", "no*wild"))


def test_from_file_reports_fields(tmp_path: Path) -> None:
    f = tmp_path / "sec.yaml"
    f.write_text("security:\n  tls:\n    root_ca: /x/ca.pem\n    mtls: maybe\n  bogus: 1\n")
    with pytest.raises(ConfigError) as ei:
        SecurityConfig.from_file(f)
    assert "tls.mtls" in str(ei.value) and "bogus" in str(ei.value)
    f.write_text("tls:\n  root_ca: /x/ca.pem\n  mtls: true\n")
    assert SecurityConfig.from_file(f).tls.mtls is True  # type: ignore[union-attr]


def test_explain_no_reply_messages() -> None:
    key = "bofarm/v1/control/submit"
    plain = explain_no_reply(key, "worker.w1", timeout_s=5)
    assert plain.startswith(
        "no reply from the coordinator on bofarm/v1/control/submit within 5 s: either it is not "
        "running, or access control denied this identity (worker.w1)"
    )
    assert "docs/operations.md" in plain
    assert "most probably denied" in explain_no_reply(key, "worker.w1", coordinator_alive=True)
    assert "not visible either" in explain_no_reply(key, None, coordinator_alive=False)
    assert "unknown identity" in explain_no_reply(key, None)


# --------------------------------------------------------------------------------------------
def test_certificates_from_the_cli(tmp_path: Path) -> None:
    out = tmp_path / "pki"
    res = CliRunner().invoke(app, [
        "certs", "create", "--out", str(out), "--coordinator-host", "coord.lan,10.213.0.1",
        "--workers", "w1,w2", "--operators", "alice",
    ])
    assert res.exit_code == 0, res.output
    for name in ["ca", "coordinator", "worker.w1", "worker.w2", "operator.alice"]:
        assert (out / f"{name}.pem").is_file()
        assert (out / f"{name}.key").stat().st_mode & 0o077 == 0
    info = inspect_certificate(out / "coordinator.pem", out / "ca.pem")
    assert info.subject_cn == "coordinator" and info.verified_by_ca is True
    assert set(info.sans) == {"DNS:coord.lan", "IP Address:10.213.0.1"}
    w1 = inspect_certificate(out / "worker.w1.pem", out / "ca.pem")
    assert w1.subject_cn == "worker.w1" and w1.issuer_cn == "bofarm farm CA"
    # openssl agrees: chain and purposes
    for name, purpose in [("coordinator", "sslserver"), ("worker.w1", "sslclient")]:
        v = subprocess.run(["openssl", "verify", "-CAfile", str(out / "ca.pem"), "-purpose", purpose,
                            str(out / f"{name}.pem")], capture_output=True, text=True)
        assert v.returncode == 0, v.stderr
    # running again adds a worker, keeps the CA and the others
    before = (out / "worker.w1.pem").read_bytes(), (out / "ca.pem").read_bytes()
    res = CliRunner().invoke(app, ["certs", "create", "--out", str(out), "--coordinator-host", "coord.lan", "--workers", "w1,w3"])
    assert res.exit_code == 0, res.output
    assert ((out / "worker.w1.pem").read_bytes(), (out / "ca.pem").read_bytes()) == before
    assert inspect_certificate(out / "worker.w3.pem", out / "ca.pem").verified_by_ca is True
    # show
    res = CliRunner().invoke(app, ["certs", "show", str(out / "worker.w3.pem"), "--ca", str(out / "ca.pem")])
    assert res.exit_code == 0 and "worker.w3" in res.output and "signed by CA:  yes" in res.output


def test_documented_openssl_recipe_runs(tmp_path: Path) -> None:
    """The shell recipe in docs/security.md, run as written, yields certificates Zenoh accepts."""
    import re

    doc = (Path(__file__).resolve().parents[2] / "docs" / "security.md").read_text()
    m = re.search(r"<!-- recipe:begin -->\n```sh\n(.*?)```\n<!-- recipe:end -->", doc, re.S)
    assert m, "the recipe block is missing from docs/security.md"
    res = subprocess.run(["bash", "-euo", "pipefail", "-c", m.group(1)], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    info = inspect_certificate(tmp_path / "pki" / "coordinator.pem", tmp_path / "pki" / "ca.pem")
    assert info.subject_cn == "coordinator" and info.verified_by_ca
    assert inspect_certificate(tmp_path / "pki" / "worker.w1.pem", tmp_path / "pki" / "ca.pem").subject_cn == "worker.w1"
    # and those files pass the SecurityConfig checks
    d = tmp_path / "pki"
    SecurityConfig(tls=TlsSettings(root_ca=d / "ca.pem", cert=d / "coordinator.pem", key=d / "coordinator.key", mtls=True)).to_json5("router", TLS_EP)


def test_security_check_cli(certs: Certs, tmp_path: Path) -> None:
    f = tmp_path / "coord.yaml"
    f.write_text(
        f"security:\n  tls:\n    root_ca: {certs.ca}\n    cert: {certs.pem('coordinator')}\n"
        f"    key: {certs.key('coordinator')}\n    mtls: true\n  access_control:\n    workers: [w1]\n"
    )
    res = CliRunner().invoke(app, ["security", "check", str(f), "--listen", "tls/0.0.0.0:7447", "--show"])
    assert res.exit_code == 0, res.output
    assert "mTLS, access control by cert_common_name" in res.output and '"enable_mtls": true' in res.output
    res = CliRunner().invoke(app, ["security", "check", str(f), "--listen", "tcp/0.0.0.0:7447"])
    assert res.exit_code != 0 and isinstance(res.exception, ConfigError)
