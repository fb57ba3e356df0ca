"""Control messages between the CLI (``farm submit/status/cancel/list/query``) and the coordinator.

Each request is a Zenoh ``get`` on one of the ``bofarm/v1/control/{submit,cancel,status,list,query}``
keys (see :mod:`shared.keys`); the coordinator's queryable answers with exactly one reply message.
Messages are typed, versioned pydantic models with a ``kind`` literal, gathered in one
discriminated union and decoded in one place (:func:`decode_control`), in the same style as
:mod:`shared.protocol`. JSON on the wire, never pickles.

Every reply carries ``ok`` and, when ``ok`` is false, an ``error`` that says what is wrong and what
to do: a bad campaign file is refused with its field errors and the running campaigns carry on.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from shared.errors import ProtocolError

#: Version of the control protocol; bump on any incompatible change.
CONTROL_VERSION = 1

#: Largest control payload the coordinator accepts (a campaign file, an SQL string).
MAX_CONTROL_BYTES = 1 << 20


class _Msg(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    v: Literal[1] = CONTROL_VERSION


# --- requests --------------------------------------------------------------------------------
class SubmitRequest(_Msg):
    """Queue a campaign. ``text`` is the campaign file's content, parsed by the coordinator."""

    kind: Literal["submit"] = "submit"
    text: str = Field(max_length=MAX_CONTROL_BYTES)
    format: Literal["yaml", "toml"] = "yaml"
    filename: str | None = None


class CancelRequest(_Msg):
    kind: Literal["cancel"] = "cancel"
    campaign_id: str


class StatusRequest(_Msg):
    """Status of one campaign (``campaign_id``) or of every campaign (None)."""

    kind: Literal["status"] = "status"
    campaign_id: str | None = None


class ListRequest(_Msg):
    kind: Literal["list"] = "list"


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
    state: str  # RunState value
    phase: str | None  # BO phase (initial/infill/final/done/aborted) or None before it starts
    iteration: int  # evaluations told so far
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
    state: str  # queued / running / done / cancelled / failed
    priority: int
    created_at: float  # seconds since the epoch
    n_runs: int
    n_done: int
    evaluations: int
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


class SubmitReply(_Msg):
    kind: Literal["submit_reply"] = "submit_reply"
    ok: bool
    campaign_id: str | None = None
    n_runs: int = 0
    error: str | None = None


class CancelReply(_Msg):
    kind: Literal["cancel_reply"] = "cancel_reply"
    ok: bool
    cancelled_runs: int = 0
    error: str | None = None


class StatusReply(_Msg):
    kind: Literal["status_reply"] = "status_reply"
    ok: bool
    campaigns: list[CampaignInfo] = Field(default_factory=list)
    workers: list[WorkerInfo] = Field(default_factory=list)
    queued_jobs: int = 0
    error: str | None = None


class ListReply(_Msg):
    kind: Literal["list_reply"] = "list_reply"
    ok: bool
    campaigns: list[CampaignInfo] = Field(default_factory=list)  # without their runs
    error: str | None = None


class QueryReply(_Msg):
    kind: Literal["query_reply"] = "query_reply"
    ok: bool
    columns: list[str] = Field(default_factory=list)
    rows: list[list[Any]] = Field(default_factory=list)
    truncated: bool = False
    error: str | None = None


class ErrorReply(_Msg):
    """The answer to a request that could not even be decoded."""

    kind: Literal["error_reply"] = "error_reply"
    ok: Literal[False] = False
    error: str


ControlRequest = Annotated[
    SubmitRequest | CancelRequest | StatusRequest | ListRequest | QueryRequest, Field(discriminator="kind")
]
ControlReply = Annotated[
    SubmitReply | CancelReply | StatusReply | ListReply | QueryReply | ErrorReply, Field(discriminator="kind")
]
ControlMessage = Annotated[
    SubmitRequest
    | CancelRequest
    | StatusRequest
    | ListRequest
    | QueryRequest
    | SubmitReply
    | CancelReply
    | StatusReply
    | ListReply
    | QueryReply
    | ErrorReply,
    Field(discriminator="kind"),
]

_ADAPTER: TypeAdapter[Any] = TypeAdapter(ControlMessage)

#: The reply kind expected for each request kind.
REPLY_FOR: dict[str, type[BaseModel]] = {
    "submit": SubmitReply,
    "cancel": CancelReply,
    "status": StatusReply,
    "list": ListReply,
    "query": QueryReply,
}


def encode_control(msg: BaseModel) -> bytes:
    """Serialise a control message to JSON bytes."""
    return msg.model_dump_json().encode()


def decode_control(data: bytes | bytearray | memoryview | str) -> Any:
    """Decode one control message (request or reply) from JSON bytes.

    Raises :class:`ProtocolError` naming the problem (size, JSON, unknown kind, wrong version,
    bad field) — never a bare pydantic or JSON error.
    """
    raw = bytes(data) if not isinstance(data, str) else data.encode()
    if len(raw) > MAX_CONTROL_BYTES + 4096:
        raise ProtocolError(f"control message of {len(raw)} bytes is larger than {MAX_CONTROL_BYTES} bytes")
    try:
        return _ADAPTER.validate_json(raw)
    except ValidationError as e:
        raise ProtocolError(f"malformed control message: {_short(e)}") from e


def _short(e: ValidationError) -> str:
    parts = []
    for err in e.errors()[:5]:
        loc = ".".join(str(x) for x in err["loc"]) or "<message>"
        parts.append(f"{loc}: {err['msg']}")
    return "; ".join(parts)
