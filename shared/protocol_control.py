"""Control messages between the CLI (``farm submit/status/cancel/list/query``) and the coordinator.

Each request is a Zenoh ``get`` on one of the ``bofarm/v1/control/{submit,cancel,status,list,query}``
keys (see :mod:`shared.keys`); the coordinator's queryable answers with exactly one reply message.
Messages are typed, versioned pydantic models with a ``kind`` literal, registered with
:func:`shared.protocol.register` and decoded by the same :func:`shared.protocol.decode`
(:func:`decode_request`/:func:`decode_reply` add the checks of the control endpoints). JSON on the wire, never pickles.

Every reply carries ``ok`` and, when ``ok`` is false, an ``error`` that says what is wrong and what
to do: a bad campaign file is refused with its field errors and the running campaigns carry on.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from shared.errors import NoReplyError, ProtocolError, TransportError
from shared.protocol import Message, decode, register

#: Largest control payload the coordinator accepts (a campaign file, an SQL string).
MAX_CONTROL_BYTES = 1 << 20


class _Msg(Message):
    """Base of the control messages (``v`` and ``kind`` come from :class:`shared.protocol.Message`)."""


# --- requests --------------------------------------------------------------------------------
@register
class SubmitRequest(_Msg):
    """Queue a campaign. ``text`` is the campaign file's content, parsed by the coordinator."""

    kind: Literal["submit"] = "submit"
    text: str = Field(max_length=MAX_CONTROL_BYTES)
    format: Literal["yaml", "toml"] = "yaml"
    filename: str | None = None


@register
class CancelRequest(_Msg):
    kind: Literal["cancel"] = "cancel"
    campaign_id: str


@register
class StatusRequest(_Msg):
    """Status of one campaign (``campaign_id``) or of every campaign (None)."""

    kind: Literal["status"] = "status"
    campaign_id: str | None = None


@register
class ListRequest(_Msg):
    kind: Literal["list"] = "list"


@register
class QueryRequest(_Msg):
    """A single read-only SQL statement over the memory; at most ``limit`` rows come back."""

    kind: Literal["query"] = "query"
    sql: str = Field(max_length=100_000)
    limit: int = Field(1000, ge=1, le=100_000)


# --- replies ---------------------------------------------------------------------------------
class RunInfo(BaseModel):
    """One BO run as ``farm status`` shows it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    run_id: str
    object_name: str
    condition: str
    run_index: int
    state: str  # RunState value, or "storing": finished, its final status not yet in the memory
    phase: str | None  # BO phase (initial/infill/final/done/aborted) or None before it starts
    iteration: int  # iterations of the budget recorded in the memory (a re-proposed one counts once)
    total: int  # evaluations the budget plans
    pending: int  # evaluations in flight
    best: float | None  # best observed score so far
    final_mean: float | None  # mean of the final evaluations once done
    source: str | None = None  # the similar known object used by a meta-learning condition
    message: str | None = None  # why the run waits or aborted


class CampaignInfo(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    campaign_id: str
    name: str
    state: str  # queued / running / storing (done, not yet in the memory) / done / cancelled / failed
    priority: int
    created_at: float  # seconds since the epoch
    n_runs: int
    n_done: int
    evaluations: int  # iterations recorded in the memory, over all runs (re-proposals count once)
    planned_evaluations: int
    runs: list[RunInfo] = Field(default_factory=list)


class WorkerInfo(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    worker_id: str
    slots: int
    busy: int
    done: int
    failures: int
    last_seen_s: float | None = None  # seconds since the worker was last heard of


@register
class SubmitReply(_Msg):
    kind: Literal["submit_reply"] = "submit_reply"
    ok: bool
    campaign_id: str | None = None
    n_runs: int = 0
    error: str | None = None


@register
class CancelReply(_Msg):
    kind: Literal["cancel_reply"] = "cancel_reply"
    ok: bool
    cancelled_runs: int = 0
    error: str | None = None


@register
class StatusReply(_Msg):
    kind: Literal["status_reply"] = "status_reply"
    ok: bool
    campaigns: list[CampaignInfo] = Field(default_factory=list)
    workers: list[WorkerInfo] = Field(default_factory=list)
    queued_jobs: int = 0
    error: str | None = None
    #: why the coordinator cannot write its memory now (dispatch paused, writes retried); None: it can
    memory_error: str | None = None
    #: how this coordinator is exposed: "loopback", "authenticated" or "insecure" (anyone can forge results)
    security: str | None = None


@register
class ListReply(_Msg):
    kind: Literal["list_reply"] = "list_reply"
    ok: bool
    campaigns: list[CampaignInfo] = Field(default_factory=list)  # without their runs
    error: str | None = None


@register
class QueryReply(_Msg):
    kind: Literal["query_reply"] = "query_reply"
    ok: bool
    columns: list[str] = Field(default_factory=list)
    rows: list[list[Any]] = Field(default_factory=list)
    truncated: bool = False
    error: str | None = None


@register
class ErrorReply(_Msg):
    """The answer to a request that could not even be decoded."""

    kind: Literal["error_reply"] = "error_reply"
    ok: Literal[False] = False
    error: str


ControlRequest = SubmitRequest | CancelRequest | StatusRequest | ListRequest | QueryRequest
ControlReply = SubmitReply | CancelReply | StatusReply | ListReply | QueryReply | ErrorReply

#: The reply class expected for each request kind.
REPLY_FOR: dict[str, type[Message]] = {
    "submit": SubmitReply,
    "cancel": CancelReply,
    "status": StatusReply,
    "list": ListReply,
    "query": QueryReply,
}

_REQUESTS = (SubmitRequest, CancelRequest, StatusRequest, ListRequest, QueryRequest)


def encode_control(msg: Message) -> bytes:
    """Serialise a control message to JSON bytes."""
    return msg.encode()


def decode_request(data: bytes | bytearray | memoryview | str, endpoint: str | None = None) -> ControlRequest:
    """Decode a control request with :func:`shared.protocol.decode`; ``endpoint`` (the control
    key's last chunk, e.g. ``"submit"``) must match the request's kind when given.

    Raises :class:`ProtocolError` naming the problem (size, JSON, version, kind, field).
    """
    size = len(data) if not isinstance(data, str) else len(data.encode())
    if size > MAX_CONTROL_BYTES + 4096:
        raise ProtocolError(f"control message of {size} bytes is larger than {MAX_CONTROL_BYTES} bytes")
    msg = decode(data)
    if not isinstance(msg, _REQUESTS):
        raise ProtocolError(f"{msg.kind!r} is not a control request; send one of: {', '.join(REPLY_FOR)}")
    if endpoint is not None and msg.kind != endpoint:
        raise ProtocolError(f"a {msg.kind!r} request was sent to the {endpoint!r} endpoint")
    return msg


def decode_reply(data: bytes | bytearray | memoryview | str, request_kind: str) -> ControlReply:
    """Decode the coordinator's reply to a ``request_kind`` request (or an :class:`ErrorReply`)."""
    msg = decode(data)
    want = REPLY_FOR[request_kind]
    if not isinstance(msg, want | ErrorReply):
        raise ProtocolError(f"expected a {want.KIND!r} reply, got {msg.kind!r}")
    return msg


# --- the client side (farm submit/status/cancel/list/query) ------------------------------------
#: Where the CLI looks for the coordinator unless told otherwise (``--connect`` or $BOFARM_CONNECT).
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


class ControlClient:
    """A short-lived Zenoh client session that sends control requests to the coordinator.

    ``connect``: the coordinator's endpoint; ``timeout_s``: how long to wait for the connection and
    for each reply. Use as a context manager (a process exits only once its session is closed).
    Every failure to reach the coordinator is a :class:`TransportError` that says so plainly.
    """

    def __init__(
        self,
        connect: str = DEFAULT_CONNECT,
        timeout_s: float = 5.0,
        connect_timeout_s: float = 1.5,
        security: Any = None,
    ) -> None:
        self.connect = connect
        self.timeout_s = timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.security = security  # shared.security.SecurityConfig or None (plain)
        self._session: Any = None
        self._hello: int | None = None  # the coordinator's version, if it answered the hello

    def transport(self) -> Any:
        """The client's :class:`shared.transport.TransportConfig`."""
        from shared.transport import TransportConfig

        kw: dict[str, Any] = {"connect_timeout_s": self.connect_timeout_s}
        if self.security is not None:
            kw["security"] = self.security
        try:
            return TransportConfig.client(self.connect, **kw)
        except ValueError as e:
            raise TransportError(f"bad coordinator endpoint {self.connect!r}: {e}") from e

    def _no_answer(self, detail: str = "") -> TransportError:
        return NoReplyError(
            f"no coordinator answered on {self.connect}: is it running (`farm coordinator`)? "
            f"is the address right? is access denied?{(' (' + detail + ')') if detail else ''}"
        )

    def open(self) -> ControlClient:
        from shared.transport import open_session

        cfg = self.transport()
        try:
            self._session = open_session(cfg)
        except TransportError as e:
            raise self._no_answer("could not connect") from e
        from shared.protocol import check_coordinator_version

        try:  # a coordinator of another protocol version: VersionSkewError with the versions
            self._hello = check_coordinator_version(self._session, "cli", timeout_s=min(self.timeout_s, 2.0))
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        if self._session is not None:
            try:
                self._session.close()
            finally:
                self._session = None

    def __enter__(self) -> ControlClient:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def request(self, msg: Message) -> Any:
        """Send one request; return the decoded reply (an ``ErrorReply`` becomes ProtocolError)."""
        from shared import keys

        if self._session is None:
            self.open()
        kind = msg.kind
        replies = list(self._session.get(keys.control(kind), payload=msg.encode(), timeout=self.timeout_s))
        for rep in replies:
            if rep.ok is None:
                raise self._no_answer(f"error reply: {rep.err.payload.to_bytes()[:200]!r}")
            out = decode_reply(rep.ok.payload.to_bytes(), kind)
            if isinstance(out, ErrorReply):
                raise ProtocolError(f"the coordinator refused the request: {out.error}")
            return out
        raise self._explain_no_reply(keys.control(kind))

    def _identity(self) -> str | None:
        """This client's identity as access control sees it (certificate CN or user), if any."""
        sec = self.security
        if sec is None:
            return None
        if sec.auth is not None and sec.auth.user:
            return sec.auth.user
        if sec.tls is not None and sec.tls.cert is not None:
            from shared.security import inspect_certificate

            try:
                return inspect_certificate(sec.tls.cert).subject_cn
            except Exception:  # noqa: BLE001 - only for the message
                return str(sec.tls.cert)
        return None

    def _explain_no_reply(self, key: str) -> TransportError:
        """Connected, but no reply: Zenoh drops denied requests silently, so say whether the
        coordinator is visibly up (then access control most probably denied this identity)."""
        from shared.security import explain_no_reply, probe_coordinator

        alive: bool | None = self._hello is not None
        if not alive:
            try:
                alive = probe_coordinator(self._session, timeout_s=min(1.0, self.timeout_s))
            except Exception:  # noqa: BLE001 - only for the message
                alive = None
        return NoReplyError(
            f"no coordinator answered on {self.connect}: "
            + explain_no_reply(key, self._identity(), timeout_s=self.timeout_s, coordinator_alive=alive, endpoint=self.connect)
        )
