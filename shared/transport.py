"""Zenoh configuration of every bofarm process, built in one place.

:class:`TransportConfig` is a small pydantic model (what a user may set on the command line or in
a file) that :meth:`TransportConfig.to_zenoh` turns into a ``zenoh.Config``. The defaults encode
what was measured on this project's machines:

- multicast and gossip scouting are **off**: endpoints are always explicit
  (``tcp/HOST:7447``), so tests on loopback are hermetic and nothing is discovered by accident;
- ``scouting/delay`` is 0 on a router (otherwise opening it waits ~500 ms for scouting);
- the connect retry period is 0.5 s (Zenoh's default backs off to ~4 s), so workers reconnect
  within about half a second after a coordinator restart;
- the lease is 4 s (Zenoh's own default is 10 s); it is a property of the *silent* side: a
  frozen process (SIGSTOP) or a host whose link is cut is dropped by its peers about
  ``lease - 0.5 s`` after it goes silent, using the lease *it* announced — measured 3.5 s for
  4 s across network namespaces (docs/operations.md), within issue 8's "default <= 5 s".

TLS and authentication (issue 8) are the ``security`` field (:class:`shared.security.SecurityConfig`),
merged into :meth:`to_json5`, so no caller changes. Never log :meth:`to_json5`'s result (it holds
the password in clear); log ``security.describe()``.

``zenoh`` is imported lazily (inside :meth:`to_zenoh`/:func:`open_session`) so that importing
``shared`` stays cheap.

Zenoh's own threads: every process runs Zenoh's tokio runtimes (``app``, ``acc``, ``tx``,
``rx``, ``net``: 5–6 threads by default). :func:`open_session_entries` hands them all over to the
``app`` runtime (one worker thread, :data:`ZENOH_RUNTIME_DEFAULT`; tokio may add blocking-pool threads) unless the ``ZENOH_RUNTIME``
environment variable is already set: on this project's 2-core machine that lowers the CPU per
job and the get round trip (docs/protocol.md, "Zenoh settings" and "Issue 6 performance pass 3"). Zenoh reads the variable once, when a
process first starts its runtime, so it is process-wide; ``ZENOH_RUNTIME='()'`` restores Zenoh's
own pools.
"""

from __future__ import annotations

import json
import os
import re
from enum import Enum
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from shared.errors import TransportError
from shared.security import SecurityConfig

if TYPE_CHECKING:  # pragma: no cover
    import zenoh

#: ``proto/address`` of a Zenoh endpoint, e.g. ``tcp/127.0.0.1:7447`` or ``tcp/[::]:7447``.
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")


_PLAIN = SecurityConfig()

#: Zenoh's tokio runtimes of every bofarm process (RON, the syntax of Zenoh's ``ZENOH_RUNTIME``
#: environment variable): ``rx``, ``tx``, ``acc`` and ``net`` are handed over to ``app``, whose
#: one worker thread then does all of the session's network I/O. Measured on 2 cores (issue 6,
#: docs/protocol.md): a job's get and reply no longer wake a separate tx thread and a separate rx
#: thread in each process. Zenoh callbacks then run on that one thread: they must never block
#: (bofarm's only post to a queue or answer in tens of microseconds, as before).
ZENOH_RUNTIME_DEFAULT = "(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app))"


def apply_runtime_default() -> str:
    """Set ``ZENOH_RUNTIME`` to :data:`ZENOH_RUNTIME_DEFAULT` unless it is set already (the user's
    setting wins); return the value in force. Takes effect only if this process has not started
    Zenoh's runtime yet (:func:`open_session_entries` calls it before every open; child processes
    inherit the variable)."""
    return os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME_DEFAULT)


class Mode(str, Enum):
    ROUTER = "router"
    CLIENT = "client"
    PEER = "peer"


class TransportConfig(BaseModel):
    """Zenoh settings of one process (coordinator = router, worker/CLI = client)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    mode: Mode = Mode.CLIENT
    listen: tuple[str, ...] = Field(default=(), description="endpoints to listen on (router)")
    connect: tuple[str, ...] = Field(default=(), description="endpoints to connect to")
    multicast_scouting: bool = Field(False, description="discover peers by UDP multicast (off: explicit endpoints)")
    connect_retry_s: float = Field(0.5, gt=0, le=60, description="period between (re)connection attempts")
    connect_timeout_s: float | None = Field(
        10.0, description="give up opening if not connected after this long; None = keep trying forever"
    )
    lease_s: float = Field(4.0, ge=0.5, le=3600, description="Zenoh transport lease this process announces")
    keep_alive: int = Field(4, ge=1, le=100, description="keep-alive messages per lease")
    #: TLS / mutual TLS, user/password, router access control (issue 8, docs/security.md);
    #: the default is a plain LAN setup. Excluded from model_dump(): it may hold a password.
    security: SecurityConfig = Field(default=SecurityConfig(), exclude=True)

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        bad = [e for e in v if not _ENDPOINT.match(e)]
        if bad:
            raise ValueError(
                f"endpoints {bad} are not Zenoh endpoints; write them like 'tcp/127.0.0.1:7447'"
            )
        return v

    @classmethod
    def router(cls, listen: str | list[str] | tuple[str, ...], **kw: Any) -> TransportConfig:
        """A coordinator/router listening on ``listen`` (e.g. ``tcp/0.0.0.0:7447``)."""
        eps = (listen,) if isinstance(listen, str) else tuple(listen)
        return cls(mode=Mode.ROUTER, listen=eps, **kw)

    @classmethod
    def client(cls, connect: str | list[str] | tuple[str, ...], **kw: Any) -> TransportConfig:
        """A worker/CLI client connecting to the router at ``connect``."""
        eps = (connect,) if isinstance(connect, str) else tuple(connect)
        return cls(mode=Mode.CLIENT, connect=eps, **kw)

    def to_json5(self) -> dict[str, Any]:
        """The Zenoh config entries this model sets (key path -> JSON value)."""
        retry_ms = int(round(self.connect_retry_s * 1000))
        retry = {"period_init_ms": retry_ms, "period_max_ms": retry_ms, "period_increase_factor": 1.0}
        out: dict[str, Any] = {
            "mode": self.mode.value,
            "scouting/multicast/enabled": self.multicast_scouting,
            "scouting/gossip/enabled": self.mode is not Mode.CLIENT and self.multicast_scouting,
            "transport/link/tx/lease": int(round(self.lease_s * 1000)),
            "transport/link/tx/keep_alive": self.keep_alive,
            "connect/retry": retry,
            "listen/retry": retry,
        }
        if self.mode is Mode.ROUTER:
            out["scouting/delay"] = 0
        if self.listen or self.mode is Mode.ROUTER:
            out["listen/endpoints"] = list(self.listen)
        if self.connect:
            out["connect/endpoints"] = list(self.connect)
            out["connect/timeout_ms"] = (
                -1 if self.connect_timeout_s is None else int(round(self.connect_timeout_s * 1000))
            )
            out["connect/exit_on_failure"] = self.mode is Mode.CLIENT
        if self.security != _PLAIN:  # the plain default adds (and checks) nothing
            out.update(self.security.to_json5(self.mode, self.listen, self.connect))
        return out

    def to_zenoh(self) -> zenoh.Config:
        """A fresh ``zenoh.Config`` with these settings."""
        import zenoh

        conf = zenoh.Config()
        for key, value in self.to_json5().items():
            try:
                conf.insert_json5(key, json.dumps(value))
            except Exception as e:  # zenoh raises ZError; translate once here
                raise TransportError(f"Zenoh rejected config {key}={value!r}: {e}") from e
        return conf


def open_session(config: TransportConfig) -> zenoh.Session:
    """Open a Zenoh session; a failure becomes a :class:`TransportError` that says what to check.

    The caller must close it (``with open_session(c) as s:`` or ``finally: s.close()``): a
    process only exits once its Zenoh session is closed.
    """
    return open_session_entries(config.to_json5(), config.mode.value, config.listen or config.connect)


def open_session_entries(entries: dict[str, Any], mode: str = "client", where: tuple[str, ...] = ()) -> zenoh.Session:
    """Open a session from :meth:`TransportConfig.to_json5` entries (what a worker hands its
    spawned slot processes, so they open exactly the worker's configuration, security included;
    never log ``entries``)."""
    apply_runtime_default()  # before Zenoh's runtime first starts in this process
    import zenoh

    conf = zenoh.Config()
    for key, value in entries.items():
        try:
            conf.insert_json5(key, json.dumps(value))
        except Exception as e:  # zenoh raises ZError; translate once here
            raise TransportError(f"Zenoh rejected config {key}: {e}") from e
    try:
        return zenoh.open(conf)
    except Exception as e:  # ZError
        at = ", ".join(where) or "(no endpoint)"
        raise TransportError(
            f"could not open a Zenoh {mode} session on {at}: {e}. "
            "Check that the address is right, the port is free (router) or the coordinator "
            "is running and reachable (client)."
        ) from e


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A ``tcp/HOST:PORT`` endpoint on a currently free port (for tests and ``farm demo``)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = s.getsockname()[1]
    return f"tcp/{host}:{port}"
