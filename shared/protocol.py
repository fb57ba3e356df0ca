"""Typed, versioned wire messages of the farm, encoded as JSON and decoded in one place.

Every message is a frozen pydantic model with a ``kind`` literal (its discriminator) and a
protocol version ``v``. :func:`decode` is the only way bytes become a message: it checks, in
this order, that the bytes are JSON (``NaN``/``Infinity`` refused), that they are an object with
an integer ``v`` equal to :data:`PROTOCOL_VERSION`, that ``kind`` is known, and that the fields
validate; any failure is a :class:`~shared.errors.ProtocolError` that says which. No pickles.

Other modules add message kinds with :func:`register` (the coordinator's control messages live
in ``shared/protocol_control.py``) and they are decoded by the same :func:`decode`.

Messages and where they travel (details in docs/protocol.md):

- :class:`Job` — coordinator -> worker slot, as the payload of a Zenoh ``get`` on
  ``keys.slot_job(worker, slot)``;
- :class:`JobResult` — the reply to that get (the reply *is* the result);
- :class:`JobRejected` — the reply when the worker could not accept the job at all (undecodable,
  wrong slot); the attempt is failed and re-dispatched;
- :class:`AssetMissing` — the error reply of the AssetServer for an unknown hash.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any, ClassVar, Literal, TypeVar, Union

import pydantic_core
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator, model_validator

from shared.errors import ProtocolError
from shared.evaluation import EvalOutcome, EvalRequest, EvalStatus, cap_text
from shared.objects import ObjectSpec

#: Bumped on any incompatible change of a message; a peer with another version is refused.
PROTOCOL_VERSION = 1
#: Largest job, result or rejection (bytes): refused before it is parsed (issue 17, minor findings).
MAX_JOB_BYTES = 1 << 20

_REGISTRY: dict[str, type[Message]] = {}

M = TypeVar("M", bound="Message")


class Message(BaseModel):
    """Base of every wire message: ``v`` (protocol version) and ``kind`` (discriminator)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    v: int = PROTOCOL_VERSION
    kind: str

    KIND: ClassVar[str] = ""

    def encode(self) -> bytes:
        """The JSON bytes of this message (what goes on the wire)."""
        return self.model_dump_json().encode()


def register(cls: type[M]) -> type[M]:
    """Class decorator: make ``cls`` decodable by :func:`decode` under its ``kind`` literal."""
    field = cls.model_fields.get("kind")
    default = field.default if field is not None else None
    if not isinstance(default, str) or not default:
        raise TypeError(f"{cls.__name__} needs a `kind: Literal[...] = '...'` field")
    if default in _REGISTRY and _REGISTRY[default] is not cls:
        raise TypeError(f"message kind {default!r} registered twice ({_REGISTRY[default].__name__}, {cls.__name__})")
    cls.KIND = default
    _REGISTRY[default] = cls
    return cls


def known_kinds() -> list[str]:
    return sorted(_REGISTRY)


# --- messages ---------------------------------------------------------------------------------
class _JobIds(Message):
    """Identity of one dispatch of one evaluation; echoed by the result."""

    campaign_id: str = Field(min_length=1, max_length=256)
    run_id: str = Field(min_length=1, max_length=256)
    iteration: int = Field(ge=0)
    job_id: str = Field(min_length=1, max_length=512)
    attempt_id: int = Field(ge=1)


@register
class Job(_JobIds):
    """One evaluation for one worker slot: the payload of the coordinator's get.

    ``deadline_s`` is the coordinator's lease for this attempt, in seconds from when it sent the
    job: past it the coordinator re-dispatches and rejects a late reply. The worker evaluates
    with the limit ``min(request.settings.time_limit_s, deadline_s)``. ``obj`` carries the
    object's physical properties when the coordinator knows them (else the worker's evaluator
    looks the object up by name in the built-in catalogue); its mesh travels separately, by hash
    (``keys.asset``).
    """

    kind: Literal["job"] = "job"
    request: EvalRequest
    obj: ObjectSpec | None = None
    deadline_s: float = Field(gt=0, le=7 * 24 * 3600)
    MAX_BYTES: ClassVar[int] = MAX_JOB_BYTES

    @property
    def time_limit_s(self) -> float:
        return min(self.request.settings.time_limit_s, self.deadline_s)


@register
class JobResult(_JobIds):
    """The reply to a :class:`Job` get.

    ``disposition`` is ``done`` (``outcome`` is the evaluation's outcome — OK, FAILED or TIMEOUT,
    all of which are data) or ``handed_back`` (the worker gave the job back unevaluated, e.g. on
    SIGTERM or because the slot was busy; ``outcome`` is None, ``reason`` says why; the
    dispatcher re-dispatches it without counting a failure). ``params`` echoes the job's
    parameters so that a result can be checked against the job it claims to answer.
    """

    kind: Literal["result"] = "result"
    worker_id: str = Field(min_length=1, max_length=128)
    slot: int = Field(ge=0)
    params: dict[str, float]
    disposition: Literal["done", "handed_back"] = "done"
    outcome: EvalOutcome | None = None
    reason: str | None = None
    MAX_BYTES: ClassVar[int] = MAX_JOB_BYTES

    @field_validator("reason", mode="before")
    @classmethod
    def _cap(cls, v: object) -> object:
        return cap_text(v)

    @model_validator(mode="after")
    def _consistent(self) -> JobResult:
        if self.disposition == "done":
            if self.outcome is None:
                raise ValueError("a 'done' result needs an outcome")
            if self.outcome.status is EvalStatus.OK and self.outcome.score is None:
                raise ValueError("an OK outcome needs a score")
            if self.outcome.status is not EvalStatus.OK and self.outcome.score is not None:
                raise ValueError(f"a {self.outcome.status.value} outcome must not carry a score")
        elif self.outcome is not None:
            raise ValueError("a 'handed_back' result must not carry an outcome")
        bad = [k for k, x in self.params.items() if not math.isfinite(x)]
        if bad:
            raise ValueError(f"echoed parameters {bad} are not finite")
        return self


@register
class JobRejected(Message):
    """The worker could not take the job at all (undecodable, wrong version, unknown slot)."""

    kind: Literal["job_rejected"] = "job_rejected"
    worker_id: str = Field(max_length=128)
    reason: str
    job_id: str | None = Field(None, max_length=512)
    attempt_id: int | None = None
    MAX_BYTES: ClassVar[int] = MAX_JOB_BYTES

    @field_validator("reason", mode="before")
    @classmethod
    def _cap(cls, v: object) -> object:
        return cap_text(v)


@register
class AssetMissing(Message):
    """Error reply of the AssetServer: the hash is unknown or could not be read."""

    kind: Literal["asset_missing"] = "asset_missing"
    sha256: str
    reason: str


#: The discriminated union of this module's messages (control messages are added by register()).
CoreMessage = Annotated[Union[Job, JobResult, JobRejected, AssetMissing], Field(discriminator="kind")]
CORE_ADAPTER: TypeAdapter[Any] = TypeAdapter(CoreMessage)


# --- decoding ---------------------------------------------------------------------------------
_NONFINITE = re.compile(rb"(?<![\"\w])-?(NaN|Infinity)(?![\"\w])")


def _short(data: bytes, n: int = 120) -> str:
    s = data[:n].decode("utf-8", "replace")
    return s + ("..." if len(data) > n else "")


def decode_as(data: bytes | bytearray | memoryview | str, cls: type[M]) -> M:
    """:func:`decode` that also requires the message to be a ``cls`` (typed for callers)."""
    msg = decode(data, cls)
    if not isinstance(msg, cls):  # pragma: no cover - decode already checked
        raise ProtocolError(f"expected a {cls.KIND!r} message")
    return msg


def decode(data: bytes | bytearray | memoryview | str, expect: type[Message] | None = None) -> Message:
    """Bytes -> the message they encode; :class:`ProtocolError` if malformed.

    ``expect``: if given, the message must be of that class (else ProtocolError), which lets a
    caller write ``job = decode(payload, Job)``.
    """
    if isinstance(data, str):
        data = data.encode()
    limit = getattr(expect, "MAX_BYTES", None) if expect is not None else None
    if limit is not None and len(data) > limit:  # before anything is parsed or copied
        raise ProtocolError(
            f"a {expect.KIND!r} message of {len(data)} bytes is larger than the {limit} bytes one may be")  # type: ignore[union-attr]
    raw = bytes(data)
    if expect is not None and _REGISTRY.get(expect.KIND) is expect and b"NaN" not in raw and b"Infinity" not in raw:
        # fast path (the dispatch hot path: ~10 us less per message): one pass JSON -> model;
        # anything it does not accept goes the slow way below, which says precisely what is wrong
        try:
            fast = expect.model_validate_json(raw)
        except ValueError:  # ValidationError is a ValueError
            pass
        else:
            if fast.v == PROTOCOL_VERSION:
                return fast
    try:
        obj = pydantic_core.from_json(raw, allow_inf_nan=False)
    except ValueError as e:
        hint = " (NaN and Infinity are not allowed: every number must be finite)" if _NONFINITE.search(raw) else ""
        raise ProtocolError(f"message is not valid JSON{hint} ({e}): {_short(raw)!r}") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"message must be a JSON object, got {type(obj).__name__}: {_short(raw)!r}")
    v = obj.get("v")
    if not isinstance(v, int) or isinstance(v, bool):
        raise ProtocolError(f"message has no integer protocol version 'v': {_short(raw)!r}")
    if v != PROTOCOL_VERSION:
        raise ProtocolError(
            f"message has protocol version {v}, this side speaks {PROTOCOL_VERSION}; "
            "upgrade the older of coordinator and worker so both run the same bofarm version"
        )
    kind = obj.get("kind")
    cls = _REGISTRY.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ProtocolError(f"unknown message kind {kind!r}; known kinds: {', '.join(known_kinds())}")
    if expect is not None and not issubclass(cls, expect):
        raise ProtocolError(f"expected a {expect.KIND!r} message, got {kind!r}")
    try:
        msg = cls.model_validate(obj)
    except ValidationError as e:
        errs = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or '(message)'}: {err['msg']}" for err in e.errors()[:5]
        )
        raise ProtocolError(f"invalid {kind!r} message: {errs}") from None
    return msg


# --- version hello (refusing a peer of another protocol version) -------------------------------
# A peer of another protocol version cannot be told so with a versioned Message (decode refuses
# it) nor on a versioned key (``bofarm/v1/...`` never meets ``bofarm/v2/...``). So the hello is
# a tiny plain-JSON exchange on the version-independent key ``keys.HELLO``, whose format never
# changes: the worker/CLI sends ``{"hello": "bofarm", "protocol": M, "role": ..., "id": ...}``, the
# coordinator answers ``{"hello": "bofarm", "protocol": N, "role": "coordinator"}``; each side
# compares and the one that differs is refused on both sides (docs/protocol.md, "Versions").
HELLO_ROLES = ("worker", "cli", "coordinator")


def hello_payload(role: str, peer_id: str | None = None) -> bytes:
    """The hello of this process (``role`` in :data:`HELLO_ROLES`), with this side's version."""
    if role not in HELLO_ROLES:
        raise ProtocolError(f"unknown hello role {role!r}; known: {', '.join(HELLO_ROLES)}")
    import json

    return json.dumps({"hello": "bofarm", "protocol": PROTOCOL_VERSION, "role": role, "id": peer_id}).encode()


def parse_hello(data: bytes | bytearray | memoryview | str) -> tuple[int, str, str | None]:
    """``(protocol, role, id)`` of a hello; :class:`ProtocolError` if it is not one."""
    raw = data.encode() if isinstance(data, str) else bytes(data)
    try:
        obj = pydantic_core.from_json(raw, allow_inf_nan=False)
    except ValueError:
        raise ProtocolError(f"hello is not valid JSON: {_short(raw)!r}") from None
    if not isinstance(obj, dict) or obj.get("hello") != "bofarm":
        raise ProtocolError(f"not a bofarm hello: {_short(raw)!r}")
    v, role, peer = obj.get("protocol"), obj.get("role"), obj.get("id")
    if not isinstance(v, int) or isinstance(v, bool) or role not in HELLO_ROLES:
        raise ProtocolError(f"hello without an integer 'protocol' and a known 'role': {_short(raw)!r}")
    if peer is not None and not isinstance(peer, str):
        raise ProtocolError(f"hello 'id' must be a string: {_short(raw)!r}")
    return v, role, peer[:128] if peer else None


def skew_message(role: str, coordinator_v: int, mine: int) -> str:
    """What a worker (``role="worker"``) or CLI (``"cli"``) says when the coordinator speaks
    another version (one line, with what to do)."""
    who = "this farm CLI" if role == "cli" else f"this {role}"
    older = "this machine" if mine < coordinator_v else "the coordinator"
    return (
        f"coordinator speaks protocol v{coordinator_v}, {who} v{mine}: upgrade {older} so both run "
        "the same bofarm release (`farm --version` on both; docs/operations.md, 'Upgrading')"
    )


def check_coordinator_version(
    session: Any, role: str, peer_id: str | None = None, *, timeout_s: float = 1.0, wait_s: float = 0.0
) -> int | None:
    """Ask the coordinator (over ``session``) which protocol version it speaks.

    Returns its version when it equals :data:`PROTOCOL_VERSION`; raises
    :class:`~shared.errors.VersionSkewError` (message: :func:`skew_message`) when it differs —
    the coordinator logs and counts the refusal on its side; returns ``None`` when no coordinator
    answered within ``timeout_s`` (retrying for up to ``wait_s`` more seconds, e.g. while a
    coordinator is still starting): the caller goes on, its own requests will say what is wrong.
    """
    import time

    from shared import keys
    from shared.errors import VersionSkewError

    deadline = time.monotonic() + wait_s
    payload = hello_payload(role, peer_id)
    while True:
        for rep in session.get(keys.HELLO, payload=payload, timeout=timeout_s):
            if rep.ok is None:
                continue
            try:
                v, _, _ = parse_hello(rep.ok.payload.to_bytes())
            except ProtocolError:
                continue
            if v != PROTOCOL_VERSION:
                raise VersionSkewError(skew_message(role, v, PROTOCOL_VERSION))
            return v
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.2)
