"""Real Zenoh sessions on loopback (scouting off, explicit tcp/tls endpoints on free ports):
TLS, mutual TLS, server-name verification, user/password and the farm's access control."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

import zenoh

from shared import keys  # noqa: E402
from shared.errors import NoReplyError  # noqa: E402
from shared.security import (  # noqa: E402
    DEFAULT_KEYS,
    AccessControlSettings,
    PasswordAuth,
    SecurityConfig,
    TlsSettings,
    get_or_explain,
    identity,
)
from tests.security.conftest import Certs  # noqa: E402
from tests.security.zhelpers import free_port, open_client, open_router  # noqa: E402

CONNECT_S = 1.0  # refused connections fail after this long


def tls_ep() -> str:
    return f"tls/127.0.0.1:{free_port()}"


def router_tls(certs: Certs, mtls: bool = False, **kw: object) -> SecurityConfig:
    c = identity("coordinator")
    return SecurityConfig(tls=TlsSettings(root_ca=certs.ca, cert=certs.pem(c), key=certs.key(c), mtls=mtls), **kw)


def client_tls(certs: Certs, ident: str | None = None, mtls: bool = False, ca: Path | None = None,
               pki: Path | None = None, **kw: object) -> SecurityConfig:
    d = pki or certs.dir
    cert = d / f"{ident}.pem" if ident else None
    key = d / f"{ident}.key" if ident else None
    return SecurityConfig(tls=TlsSettings(root_ca=ca or certs.ca, cert=cert, key=key, mtls=mtls), **kw)


def roundtrip(router: object, client: object, key: str = "bofarm/v1/test/echo") -> bytes:
    q = router.declare_queryable(key, lambda query: query.reply(query.key_expr, b"pong"))  # type: ignore[attr-defined]
    try:
        for _ in range(20):  # the declaration reaches the client asynchronously
            replies = [r.ok.payload.to_bytes() for r in client.get(key, timeout=1.0) if r.ok]  # type: ignore[attr-defined]
            if replies:
                return replies[0]
            time.sleep(0.05)
        return b""
    finally:
        q.undeclare()


def refused(endpoint: str, sec: SecurityConfig | None) -> bool:
    try:
        s = open_client(endpoint, sec, connect_timeout_s=CONNECT_S)
    except zenoh.ZError:
        return True
    s.close()
    return False


# --------------------------------------------------------------------------------------------
def test_tls_roundtrip_and_plain_tcp_refused_on_tls_port(certs: Certs) -> None:
    ep = tls_ep()
    r = open_router(ep, router_tls(certs))
    try:
        c = open_client(ep, client_tls(certs))
        try:
            assert roundtrip(r, c) == b"pong"
        finally:
            c.close()
        # a plain-TCP client on the TLS port never completes a session
        assert refused(ep.replace("tls/", "tcp/"), None)
        # a client trusting another CA refuses the coordinator's certificate
        assert refused(ep, client_tls(certs, ca=certs.rogue_dir / "ca.pem"))
    finally:
        r.close()


def test_mtls_refuses_clients_without_a_valid_certificate(certs: Certs) -> None:
    ep = tls_ep()
    r = open_router(ep, router_tls(certs, mtls=True))
    try:
        ok = open_client(ep, client_tls(certs, identity("worker", "w1"), mtls=True))
        try:
            assert roundtrip(r, ok) == b"pong"
        finally:
            ok.close()
        assert refused(ep, client_tls(certs))  # no client certificate at all
        # a certificate with a legitimate CN, signed by a rogue CA
        rogue = SecurityConfig(tls=TlsSettings(
            root_ca=certs.ca, cert=certs.rogue_dir / "worker.w1.pem", key=certs.rogue_dir / "worker.w1.key", mtls=True))
        assert refused(ep, rogue)
    finally:
        r.close()


def test_server_name_verification(certs: Certs) -> None:
    ep = tls_ep()
    wrong = "coordinator.elsewhere"  # valid CA signature, SAN names another host
    r = open_router(ep, SecurityConfig(tls=TlsSettings(root_ca=certs.ca, cert=certs.pem(wrong), key=certs.key(wrong))))
    try:
        assert refused(ep, client_tls(certs))
        c = open_client(ep, SecurityConfig(tls=TlsSettings(root_ca=certs.ca, verify_server_name=False)))
        try:
            assert roundtrip(r, c) == b"pong"
        finally:
            c.close()
    finally:
        r.close()


def test_user_password_over_tls(certs: Certs, tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("operator.alice:correct horse\nworker.w1:w1-secret\n")
    users.chmod(0o600)
    ep = tls_ep()
    r = open_router(ep, router_tls(certs, auth=PasswordAuth(dictionary_file=users)))

    def cl(user: str | None, pw: str | None) -> SecurityConfig:
        auth = PasswordAuth(user=user, password=pw) if user else None
        return SecurityConfig(tls=TlsSettings(root_ca=certs.ca), auth=auth)

    try:
        c = open_client(ep, cl("operator.alice", "correct horse"))
        try:
            assert roundtrip(r, c) == b"pong"
        finally:
            c.close()
        assert refused(ep, cl("operator.alice", "wrong"))
        assert refused(ep, cl("operator.mallory", "correct horse"))
        assert refused(ep, SecurityConfig(tls=TlsSettings(root_ca=certs.ca)))  # no credentials
    finally:
        r.close()


# --------------------------------------------------------------------------------------------
class Farm:
    """A coordinator router with the farm ACL and a control + asset queryable, plus clients."""

    def __init__(self, certs: Certs, sec_router: SecurityConfig, ep: str) -> None:
        self.ep = ep
        self.router = open_router(ep, sec_router)
        self.token = self.router.liveliness().declare_token(DEFAULT_KEYS.coordinator_liveliness)
        self.control_puts: list[str] = []
        self.q_status = self.router.declare_queryable(
            "bofarm/v1/control/status", lambda q: q.reply(q.key_expr, b"status-ok"))
        self.q_asset = self.router.declare_queryable(
            keys.ASSETS, lambda q: q.reply(q.key_expr, b"mesh-bytes"))
        self.sub = self.router.declare_subscriber("bofarm/v1/control/**", lambda s: self.control_puts.append(str(s.key_expr)))
        self.worker_tokens: list[tuple[str, str]] = []
        self.lsub = self.router.liveliness().declare_subscriber(
            keys.LIVELINESS_WORKERS, lambda s: self.worker_tokens.append((str(s.key_expr), str(s.kind))))
        self.clients: list[object] = []

    def client(self, sec: SecurityConfig) -> object:
        c = open_client(self.ep, sec)
        self.clients.append(c)
        return c

    def close(self) -> None:
        for c in self.clients:
            c.close()  # type: ignore[attr-defined]
        self.router.close()


def replies(s: object, key: str) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in s.get(key, timeout=1.0) if r.ok]  # type: ignore[attr-defined]


def eventually(fn, timeout: float = 2.0):  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while True:
        v = fn()
        if v or time.monotonic() > end:
            return v
        time.sleep(0.05)


ACL = AccessControlSettings(identify_by="cert_common_name", workers=("w1", "w2"), operators=("alice",))


@pytest.fixture()
def mtls_farm(certs: Certs) -> Iterator[Farm]:
    farm = Farm(certs, router_tls(certs, mtls=True, access_control=ACL), tls_ep())
    yield farm
    farm.close()


def test_access_control_by_certificate(mtls_farm: Farm, certs: Certs) -> None:
    farm = mtls_farm
    w1 = farm.client(client_tls(certs, identity("worker", "w1"), mtls=True))
    op = farm.client(client_tls(certs, identity("operator", "alice"), mtls=True))
    served: list[str] = []
    own = w1.declare_queryable(keys.worker_slot_jobs("w1"), lambda q: (served.append(("own", str(q.key_expr))), q.reply(q.key_expr, b"w1-result")))  # type: ignore[attr-defined]
    hijack = w1.declare_queryable("bofarm/v1/worker/w2/slot/0/job", lambda q: (served.append(("hijack", str(q.key_expr))), q.reply(q.key_expr, b"stolen")))  # type: ignore[attr-defined]
    wide = w1.declare_queryable("bofarm/v1/worker/**", lambda q: (served.append(("wide", str(q.key_expr))), q.reply(q.key_expr, b"stolen")))  # type: ignore[attr-defined]
    tok = w1.liveliness().declare_token(keys.worker_liveliness("w1", 2))  # type: ignore[attr-defined]
    fake = w1.liveliness().declare_token(keys.worker_liveliness("w2", 8))  # type: ignore[attr-defined]

    # operator: control keys work
    assert eventually(lambda: replies(op, "bofarm/v1/control/status")) == [b"status-ok"]
    # worker: its control query gets no reply, and its put is dropped
    assert replies(w1, "bofarm/v1/control/status") == []
    w1.put("bofarm/v1/control/submit", b"{}")  # type: ignore[attr-defined]
    op.put("bofarm/v1/control/submit", b"{}")  # type: ignore[attr-defined]  # no put grant for operators either
    # worker: assets can be fetched, operators have no asset grant
    assert replies(w1, keys.asset("ab" * 32)) == [b"mesh-bytes"]
    assert replies(op, keys.asset("ab" * 32)) == []
    # coordinator -> worker job keys: w1 answers its own job, nobody answers w2's
    # A query for w1's key that reaches w1's session is delivered there to every matching local
    # queryable, the wide one included, and consolidation keeps one reply: either is w1's own.
    got = eventually(lambda: replies(farm.router, "bofarm/v1/worker/w1/slot/0/job"))
    assert got and set(got) <= {b"w1-result", b"stolen"}
    assert replies(farm.router, "bofarm/v1/worker/w2/slot/0/job") == []
    # operator cannot query a worker's job key through the router
    assert replies(op, "bofarm/v1/worker/w1/slot/0/job") == []
    # liveliness: own token seen, forged one not
    assert eventually(lambda: farm.worker_tokens)
    time.sleep(0.2)
    assert [k for k, _ in farm.worker_tokens] == [keys.worker_liveliness("w1", 2)]
    assert farm.control_puts == []
    # the declarations of w2's key and of the wider key were dropped by the router: no query for
    # w2's job ever reached w1 (w1's own queries also hit its local wide queryable, that is fine)
    assert [k for _, k in served if "/w2/" in k] == []
    assert ("own", keys.slot_job("w1", 0)) in served
    for x in (own, hijack, wide, tok, fake):
        x.undeclare()


def test_denied_request_is_explained(mtls_farm: Farm, certs: Certs) -> None:
    w1 = mtls_farm.client(client_tls(certs, identity("worker", "w1"), mtls=True))
    op = mtls_farm.client(client_tls(certs, identity("operator", "alice"), mtls=True))
    assert eventually(lambda: replies(op, "bofarm/v1/control/status"))
    assert get_or_explain(op, "bofarm/v1/control/status", timeout_s=1.0, identity_name="operator.alice") == [b"status-ok"]
    with pytest.raises(NoReplyError) as ei:
        get_or_explain(w1, "bofarm/v1/control/status", timeout_s=1.0, identity_name="worker.w1")
    msg = str(ei.value)
    assert "no reply from the coordinator on bofarm/v1/control/status" in msg
    assert "(worker.w1)" in msg and "liveliness token is visible" in msg and "access control" in msg


def test_no_reply_from_a_stopped_coordinator_is_explained(certs: Certs) -> None:
    """Coordinator's router up but its service (queryables, token) gone: 'not running'."""
    ep = tls_ep()
    r = open_router(ep, router_tls(certs, mtls=True, access_control=ACL))
    try:
        op = open_client(ep, client_tls(certs, identity("operator", "alice"), mtls=True))
        try:
            with pytest.raises(NoReplyError) as ei:
                get_or_explain(op, "bofarm/v1/control/status", timeout_s=0.5, identity_name="operator.alice")
            assert "not running" in str(ei.value) and "not visible" in str(ei.value)
        finally:
            op.close()
    finally:
        r.close()


def test_access_control_by_username_over_tls(certs: Certs, tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("worker.w1:pw-w1\noperator.alice:pw-alice\n")
    users.chmod(0o600)
    acl = AccessControlSettings(identify_by="username", workers=("w1",), operators=("alice",))
    farm = Farm(certs, router_tls(certs, auth=PasswordAuth(dictionary_file=users), access_control=acl), tls_ep())
    try:
        def cl(user: str, pw: str) -> SecurityConfig:
            return SecurityConfig(tls=TlsSettings(root_ca=certs.ca), auth=PasswordAuth(user=user, password=pw))

        w1 = farm.client(cl("worker.w1", "pw-w1"))
        op = farm.client(cl("operator.alice", "pw-alice"))
        assert eventually(lambda: replies(op, "bofarm/v1/control/status")) == [b"status-ok"]
        assert replies(w1, "bofarm/v1/control/status") == []
        assert replies(w1, keys.asset("cd" * 32)) == [b"mesh-bytes"]
    finally:
        farm.close()


def test_every_generated_entry_is_accepted_by_zenoh(certs: Certs, tmp_path: Path) -> None:
    """Each key path we emit exists in zenoh-python's schema (insert_json5 rejects unknown ones)."""
    import json

    users = tmp_path / "u.txt"
    users.write_text("a:b\n")
    users.chmod(0o600)
    full = router_tls(certs, mtls=True, auth=PasswordAuth(dictionary_file=users, user="coordinator", password="x"),
                      access_control=ACL)
    for mode, listen, connect in [("router", [tls_ep()], [tls_ep()]), ("client", [], [tls_ep()])]:
        sec = full if mode == "router" else client_tls(certs, identity("worker", "w1"), mtls=True,
                                                        auth=PasswordAuth(user="worker.w1", password="p"))
        conf = zenoh.Config()
        for k, v in sec.to_json5(mode, listen, connect).items():
            conf.insert_json5(k, json.dumps(v))
            assert _drop_nulls(json.loads(conf.get_json(k))) == v, k


def _drop_nulls(x: object) -> object:
    """zenoh echoes optional fields it fills in as null; compare what we set."""
    if isinstance(x, dict):
        return {k: _drop_nulls(v) for k, v in x.items() if v is not None}
    if isinstance(x, list):
        return [_drop_nulls(v) for v in x]
    return x


def test_merge_point_with_shared_transport(certs: Certs) -> None:
    """The two-line change proposed for shared/transport.py (docs/security.md), applied in a
    subclass: the real TransportConfig + SecurityConfig open a mutual-TLS router and client."""
    from typing import Any

    from shared.transport import TransportConfig, open_session

    class SecureTransportConfig(TransportConfig):
        security: SecurityConfig = SecurityConfig()  # line 1

        def to_json5(self) -> dict[str, Any]:
            out = super().to_json5()
            out.update(self.security.to_json5(self.mode, self.listen, self.connect))  # line 2
            return out

    ep = tls_ep()
    r = open_session(SecureTransportConfig.router(ep, security=router_tls(certs, mtls=True, access_control=ACL)))
    try:
        op = open_session(SecureTransportConfig.client(
            ep, security=client_tls(certs, identity("operator", "alice"), mtls=True), connect_timeout_s=2.0))
        try:
            q = r.declare_queryable(keys.control("status"), lambda query: query.reply(query.key_expr, b"ok"))
            assert eventually(lambda: replies(op, keys.control("status"))) == [b"ok"]
            q.undeclare()
        finally:
            op.close()
        from shared.errors import TransportError

        with pytest.raises(TransportError, match="could not open"):  # no client certificate
            open_session(SecureTransportConfig.client(ep, security=client_tls(certs), connect_timeout_s=1.0))
    finally:
        r.close()
