"""Every Zenoh key expression bofarm uses, built (and parsed) here and nowhere else.

Layout (``v1`` is the protocol generation; see docs/protocol.md)::

    bofarm/v1/worker/{worker_id}/slot/{i}/job          queryable of one worker slot (a job = a get)
    bofarm/v1/worker/{worker_id}/slot/{i}/fate         the worker's answer for a job whose get got no reply
    bofarm/v1/liveliness/worker/{worker_id}/slots/{n}  liveliness token of a worker with n slots
    bofarm/v1/asset/{sha256}                           queryable of the coordinator's AssetServer
    bofarm/v1/control/{submit,cancel,status,list,query} the coordinator's control queryables
    bofarm/hello                                       the coordinator's version hello (no generation)

Identifiers are checked before they go into a key: a ``/``, ``*``, ``$`` or ``?`` in a worker id
would silently change what the key matches.
"""

from __future__ import annotations

import re

from shared.errors import ProtocolError

PREFIX = "bofarm/v1"

#: The coordinator's version-hello queryable. Deliberately *outside* the versioned prefix and never
#: changed: peers of any protocol version meet here and learn each other's version
#: (``shared.protocol.check_coordinator_version``), so a skew is refused with a clear message
#: instead of silently matching nothing.
HELLO = "bofarm/hello"

_ID = re.compile(r"^[A-Za-z0-9_.\-]{1,128}$")
_SHA256 = re.compile(r"^[0-9a-f]{64}$")

CONTROL_NAMES = ("submit", "cancel", "status", "list", "query")


def check_id(value: str, what: str = "worker id") -> str:
    """``value`` if it is a safe key chunk (letters, digits, ``_.-``, 1..128 chars)."""
    if not isinstance(value, str) or not _ID.match(value):
        raise ProtocolError(
            f"{what} {value!r} is not usable in a key: use 1-128 letters, digits, '_', '.' or '-'"
        )
    return value


def check_sha256(value: str) -> str:
    if not isinstance(value, str) or not _SHA256.match(value):
        raise ProtocolError(f"{value!r} is not a sha256 hex digest (64 lowercase hex characters)")
    return value


# --- worker slots ---------------------------------------------------------------------------
def slot_job(worker_id: str, slot: int) -> str:
    """Key of the queryable of slot ``slot`` of ``worker_id``; a job is a get on it."""
    if not isinstance(slot, int) or slot < 0:
        raise ProtocolError(f"slot {slot!r} must be a non-negative integer")
    return f"{PREFIX}/worker/{check_id(worker_id)}/slot/{slot}/job"


def worker_slot_jobs(worker_id: str) -> str:
    """Key expression matching every slot of ``worker_id`` (the worker's one queryable)."""
    return f"{PREFIX}/worker/{check_id(worker_id)}/slot/*/job"


def parse_slot_job(key: str) -> tuple[str, int]:
    """``(worker_id, slot)`` of a :func:`slot_job` key."""
    parts = str(key).split("/")
    if len(parts) != 7 or "/".join(parts[:3]) != f"{PREFIX}/worker" or parts[4] != "slot" or parts[6] != "job":
        raise ProtocolError(f"{key!r} is not a slot job key ({PREFIX}/worker/ID/slot/N/job)")
    try:
        slot = int(parts[5])
    except ValueError:
        raise ProtocolError(f"{key!r}: slot {parts[5]!r} is not an integer") from None
    return check_id(parts[3]), slot


def slot_fate(worker_id: str, slot: int) -> str:
    """Key of the worker's *fate* queryable for slot ``slot``: after a job's get ended without a
    reply, the coordinator asks here (payload: the same :class:`~shared.protocol.Job`) whether the
    worker's parent process ended the evaluation itself; the reply is then the job's
    :class:`~shared.protocol.JobResult` (a TIMEOUT: issue 17, finding 10)."""
    if not isinstance(slot, int) or slot < 0:
        raise ProtocolError(f"slot {slot!r} must be a non-negative integer")
    return f"{PREFIX}/worker/{check_id(worker_id)}/slot/{slot}/fate"


def worker_slot_fates(worker_id: str) -> str:
    """Key expression matching :func:`slot_fate` of every slot of ``worker_id``."""
    return f"{PREFIX}/worker/{check_id(worker_id)}/slot/*/fate"


def parse_slot_fate(key: str) -> tuple[str, int]:
    """``(worker_id, slot)`` of a :func:`slot_fate` key."""
    parts = str(key).split("/")
    if len(parts) != 7 or parts[6] != "fate":
        raise ProtocolError(f"{key!r} is not a slot fate key ({PREFIX}/worker/ID/slot/N/fate)")
    return parse_slot_job("/".join(parts[:6] + ["job"]))


# --- liveliness -----------------------------------------------------------------------------
LIVELINESS_WORKERS = f"{PREFIX}/liveliness/worker/**"


#: Most slots one worker may advertise (its liveliness token is refused beyond: issue 17, finding 4).
MAX_SLOTS = 1024


def worker_liveliness(worker_id: str, slots: int) -> str:
    """Liveliness token key of a worker; it carries the worker id and its slot count."""
    if not isinstance(slots, int) or isinstance(slots, bool) or not 1 <= slots <= MAX_SLOTS:
        raise ProtocolError(f"slots {slots!r} must be an integer in 1..{MAX_SLOTS}")
    return f"{PREFIX}/liveliness/worker/{check_id(worker_id)}/slots/{slots}"


def parse_worker_liveliness(key: str) -> tuple[str, int]:
    """``(worker_id, slots)`` of a :func:`worker_liveliness` key."""
    parts = str(key).split("/")
    if len(parts) != 7 or "/".join(parts[:4]) != f"{PREFIX}/liveliness/worker" or parts[5] != "slots":
        raise ProtocolError(f"{key!r} is not a worker liveliness key")
    if not re.fullmatch(r"[0-9]{1,5}", parts[6]):
        raise ProtocolError(f"{key[:200]!r}: slot count {parts[6][:20]!r} is not an integer in 1..{MAX_SLOTS}")
    slots = int(parts[6])
    if not 1 <= slots <= MAX_SLOTS:
        raise ProtocolError(f"{key[:200]!r}: slot count {slots} is not in 1..{MAX_SLOTS}")
    return check_id(parts[4]), slots


#: Liveliness token the coordinator declares while it serves (``coordinator.hello``): every farm
#: identity may see it, so a request without reply can be told "denied" from "down".
COORDINATOR_LIVELINESS = f"{PREFIX}/liveliness/coordinator"


# --- assets ---------------------------------------------------------------------------------
ASSETS = f"{PREFIX}/asset/*"


def asset(sha256: str) -> str:
    """Key of one content-addressed asset (mesh bytes) served by the coordinator."""
    return f"{PREFIX}/asset/{check_sha256(sha256)}"


def parse_asset(key: str) -> str:
    parts = str(key).split("/")
    if len(parts) != 4 or "/".join(parts[:3]) != f"{PREFIX}/asset":
        raise ProtocolError(f"{key!r} is not an asset key ({PREFIX}/asset/SHA256)")
    return check_sha256(parts[3])


# --- control (used by the coordinator service and the CLI) ------------------------------------
def control(name: str) -> str:
    """Key of one control queryable of the coordinator (``submit``, ``cancel``, ...)."""
    if name not in CONTROL_NAMES:
        raise ProtocolError(f"unknown control endpoint {name!r}; known: {', '.join(CONTROL_NAMES)}")
    return f"{PREFIX}/control/{name}"
