"""Wire protocol, key expressions and transport config: the decode-in-one-place contract."""

from __future__ import annotations

import json
from typing import Literal

import pytest

from shared import keys
from shared.errors import ConfigError, ProtocolError
from shared.evaluation import EvalOutcome, EvalRequest, EvalStatus
from shared.objects import ObjectSpec
from shared.protocol import (
    PROTOCOL_VERSION,
    CORE_ADAPTER,
    AssetMissing,
    Job,
    JobRejected,
    JobResult,
    Message,
    decode,
    decode_as,
    known_kinds,
    register,
)
from shared.transport import Mode, TransportConfig

PARAMS = {"p1": 0.25, "p2": 1e-9, "p3": 123.456789012345}


def job(**kw: object) -> Job:
    base: dict[str, object] = dict(
        campaign_id="c", run_id="c/r0", iteration=3, job_id="c/r0/3", attempt_id=1,
        request=EvalRequest(object_name="elbow", params=PARAMS, seed=7), deadline_s=130.0,
    )
    base.update(kw)
    return Job(**base)  # type: ignore[arg-type]


def result(**kw: object) -> JobResult:
    base: dict[str, object] = dict(
        campaign_id="c", run_id="c/r0", iteration=3, job_id="c/r0/3", attempt_id=1, worker_id="w",
        slot=0, params=PARAMS, outcome=EvalOutcome(status=EvalStatus.OK, score=66.7),
    )
    base.update(kw)
    return JobResult(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "msg",
    [
        job(),
        job(obj=ObjectSpec(name="elbow", mass_kg=0.2, friction=0.6, mesh_sha256="a" * 64)),
        result(),
        result(disposition="handed_back", outcome=None, reason="SIGTERM"),
        result(outcome=EvalOutcome(status=EvalStatus.TIMEOUT, failure_reason="slow")),
        JobRejected(worker_id="w", reason="bad"),
        AssetMissing(sha256="a" * 64, reason="unknown asset"),
    ],
)
def test_roundtrip_is_exact(msg: Message) -> None:
    data = msg.encode()
    assert json.loads(data)["v"] == PROTOCOL_VERSION and json.loads(data)["kind"] == msg.kind
    back = decode(data)
    assert back == msg and type(back) is type(msg)
    assert CORE_ADAPTER.validate_json(data) == msg  # the discriminated union agrees
    if isinstance(msg, JobResult):
        assert back.params == PARAMS  # floats survive the JSON round trip bit for bit  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("data", "marker"),
    [
        (b"", "not valid JSON"),
        (b"\xff\xfe", "not valid JSON"),
        (b"[1, 2]", "must be a JSON object"),
        (b'{"kind": "job"}', "no integer protocol version"),
        (b'{"v": "1", "kind": "job"}', "no integer protocol version"),
        (b'{"v": true, "kind": "job"}', "no integer protocol version"),
        (b'{"v": 999, "kind": "job"}', "protocol version 999, this side speaks"),
        (b'{"v": 1, "kind": "pickle"}', "unknown message kind 'pickle'"),
        (b'{"v": 1}', "unknown message kind None"),
        (b'{"v": 1, "kind": "job", "campaign_id": "c"}', "invalid 'job' message"),
    ],
)
def test_malformed_messages_raise_protocol_error(data: bytes, marker: str) -> None:
    with pytest.raises(ProtocolError, match=marker.replace("(", r"\(")):
        decode(data)


def test_invalid_fields_are_named() -> None:
    d = json.loads(result().encode())
    d["outcome"]["score"] = 101
    with pytest.raises(ProtocolError, match="outcome.score"):
        decode(json.dumps(d).encode())
    d["outcome"]["score"] = float("nan")
    with pytest.raises(ProtocolError, match="NaN and Infinity are not allowed"):
        decode(json.dumps(d).encode())
    d = json.loads(job().encode())
    d["extra"] = 1
    with pytest.raises(ProtocolError, match="extra"):
        decode(json.dumps(d).encode())
    d = json.loads(job().encode())
    d["attempt_id"] = 0
    with pytest.raises(ProtocolError, match="attempt_id"):
        decode(json.dumps(d).encode())


@pytest.mark.parametrize(
    ("kw", "marker"),
    [
        (dict(outcome=None), "needs an outcome"),
        (dict(outcome=EvalOutcome(status=EvalStatus.OK)), "needs a score"),
        (dict(outcome=EvalOutcome(status=EvalStatus.FAILED, score=3.0)), "must not carry a score"),
        (dict(disposition="handed_back"), "must not carry an outcome"),
    ],
)
def test_result_consistency(kw: dict[str, object], marker: str) -> None:
    with pytest.raises(ValueError, match=marker):
        result(**kw)


def test_expect_and_decode_as() -> None:
    assert isinstance(decode_as(job().encode(), Job), Job)
    with pytest.raises(ProtocolError, match="expected a 'result' message, got 'job'"):
        decode_as(job().encode(), JobResult)


def test_time_limit_is_the_smaller_of_settings_and_deadline() -> None:
    assert job().time_limit_s == 120.0
    assert job(deadline_s=30.0).time_limit_s == 30.0


def test_register_adds_kinds_to_the_same_decoder() -> None:
    @register
    class Ping(Message):
        kind: Literal["test_ping"] = "test_ping"
        n: int

    assert "test_ping" in known_kinds()
    assert decode(Ping(n=3).encode()) == Ping(n=3)
    with pytest.raises(TypeError, match="registered twice"):

        @register
        class Ping2(Message):
            kind: Literal["test_ping"] = "test_ping"


# --- keys ---------------------------------------------------------------------------------------
def test_keys_roundtrip_and_validation() -> None:
    assert keys.slot_job("host-1.lab", 3) == "bofarm/v1/worker/host-1.lab/slot/3/job"
    assert keys.parse_slot_job(keys.slot_job("w_1", 12)) == ("w_1", 12)
    assert keys.worker_slot_jobs("w") == "bofarm/v1/worker/w/slot/*/job"
    assert keys.parse_worker_liveliness(keys.worker_liveliness("w", 4)) == ("w", 4)
    assert keys.parse_asset(keys.asset("0" * 64)) == "0" * 64
    assert keys.control("submit") == "bofarm/v1/control/submit"
    for bad in ["a/b", "a*", "", "$x", "x" * 200, "a b"]:
        with pytest.raises(ProtocolError):
            keys.slot_job(bad, 0)
    with pytest.raises(ProtocolError):
        keys.slot_job("w", -1)
    with pytest.raises(ProtocolError):
        keys.worker_liveliness("w", 0)
    with pytest.raises(ProtocolError):
        keys.asset("ABC")
    with pytest.raises(ProtocolError, match="unknown control"):
        keys.control("shutdown")
    for bad_key in ["bofarm/v1/worker/w/slot/x/job", "bofarm/v2/worker/w/slot/1/job", "foo"]:
        with pytest.raises(ProtocolError):
            keys.parse_slot_job(bad_key)
    for bad_key in ["bofarm/v1/liveliness/worker/w/slots/zero", "bofarm/v1/liveliness/worker/w"]:
        with pytest.raises(ProtocolError):
            keys.parse_worker_liveliness(bad_key)


# --- transport ----------------------------------------------------------------------------------
def test_transport_config_encodes_the_measured_defaults() -> None:
    r = TransportConfig.router("tcp/127.0.0.1:7447").to_json5()
    assert r["mode"] == "router" and r["listen/endpoints"] == ["tcp/127.0.0.1:7447"]
    assert r["scouting/delay"] == 0 and r["scouting/multicast/enabled"] is False
    assert r["connect/retry"]["period_init_ms"] == 500 and r["connect/retry"]["period_max_ms"] == 500
    c = TransportConfig.client("tcp/10.0.0.1:7447", lease_s=3).to_json5()
    assert c["mode"] == "client" and "scouting/delay" not in c
    assert c["transport/link/tx/lease"] == 3000 and c["connect/timeout_ms"] == 10000
    assert TransportConfig.client("tcp/h:1", connect_timeout_s=None).to_json5()["connect/timeout_ms"] == -1
    assert TransportConfig(mode=Mode.PEER).mode is Mode.PEER
    with pytest.raises(ValueError, match="not Zenoh endpoints"):
        TransportConfig.client("localhost:7447")


def test_transport_config_opens_fast_on_loopback() -> None:
    import time

    from shared.transport import free_tcp_endpoint, open_session

    ep = free_tcp_endpoint()
    t0 = time.perf_counter()
    r = open_session(TransportConfig.router(ep))
    try:
        open_s = time.perf_counter() - t0
        c = open_session(TransportConfig.client(ep))
        c.close()
    finally:
        r.close()
    assert open_s < 0.4  # scouting/delay 0: no 500 ms wait


def test_client_without_router_is_a_clear_transport_error() -> None:
    from shared.errors import TransportError
    from shared.transport import free_tcp_endpoint, open_session

    with pytest.raises(TransportError, match="coordinator is running"):
        open_session(TransportConfig.client(free_tcp_endpoint(), connect_timeout_s=0.5))


def test_config_error_types() -> None:
    from worker.node import WorkerConfig

    with pytest.raises(ConfigError):
        WorkerConfig(transport=TransportConfig.client("tcp/h:1"), slots=0)
    with pytest.raises(ConfigError):
        WorkerConfig(transport=TransportConfig.client("tcp/h:1"), worker_id="a/b")


def test_transport_config_carries_security_settings(tmp_path: object) -> None:
    """Issue 8's SecurityConfig is merged by TransportConfig.to_json5 (the one place)."""
    from pathlib import Path

    from shared.security import PasswordAuth, SecurityConfig, TlsSettings

    plain = TransportConfig.client("tcp/127.0.0.1:7447").to_json5()
    assert not any(k.startswith(("transport/auth", "transport/link/tls", "access_control")) for k in plain)
    auth = SecurityConfig(auth=PasswordAuth(user="w1", password="s3cret"), allow_plaintext_auth=True)
    entries = TransportConfig.client("tcp/127.0.0.1:7447", security=auth).to_json5()
    assert any("usrpwd" in k or "auth" in k for k in entries)
    ca = Path(str(tmp_path)) / "ca.pem"
    ca.write_text("not really a certificate")
    tls = SecurityConfig(tls=TlsSettings(root_ca=ca))
    with pytest.raises(ConfigError):  # TLS settings with a plain tcp/ endpoint are refused
        TransportConfig.client("tcp/127.0.0.1:7447", security=tls).to_json5()


def test_security_is_never_dumped() -> None:
    from shared.security import PasswordAuth, SecurityConfig

    sec = SecurityConfig(auth=PasswordAuth(user="w1", password="s3cret"), allow_plaintext_auth=True)
    t = TransportConfig.client("tcp/127.0.0.1:7447", security=sec)
    assert "security" not in t.model_dump() and "s3cret" not in t.model_dump_json()


def test_typed_decode_fast_path_refuses_like_the_slow_path() -> None:
    """decode_as/decode(expect=...) validate JSON -> model in one pass; whatever that pass does
    not accept (another version, NaN, bad fields) is refused with the same messages as decode()."""
    good = result().encode()
    assert decode_as(good, JobResult) == decode(good)
    d = json.loads(good)
    d["v"] = PROTOCOL_VERSION + 1
    with pytest.raises(ProtocolError, match=f"protocol version {PROTOCOL_VERSION + 1}"):
        decode_as(json.dumps(d).encode(), JobResult)
    d = json.loads(good)
    d["outcome"]["score"] = float("nan")
    with pytest.raises(ProtocolError, match="NaN and Infinity are not allowed"):
        decode_as(json.dumps(d).encode(), JobResult)
    d = json.loads(good)
    d["outcome"]["score"] = 101
    with pytest.raises(ProtocolError, match="outcome.score"):
        decode_as(json.dumps(d).encode(), JobResult)
    d = json.loads(job().encode())
    d["extra"] = 1
    with pytest.raises(ProtocolError, match="extra"):
        decode_as(json.dumps(d).encode(), Job)


def test_slot_fate_keys_round_trip_and_stay_apart_from_job_keys() -> None:
    import zenoh

    from shared import keys

    k = keys.slot_fate("w-1", 3)
    assert keys.parse_slot_fate(k) == ("w-1", 3)
    assert zenoh.KeyExpr(keys.worker_slot_fates("w-1")).includes(zenoh.KeyExpr(k))
    # the job queryables (the slot's complete one, the parent's fallback) never see a fate query
    assert not zenoh.KeyExpr(keys.worker_slot_jobs("w-1")).includes(zenoh.KeyExpr(k))
    for bad in (keys.slot_job("w-1", 3), "bofarm/v1/worker/w-1/slot/x/fate", "bofarm/v1/worker/*/slot/3/fate"):
        with pytest.raises(ProtocolError):
            keys.parse_slot_fate(bad)
