"""Zenoh session helpers for the security tests, netns tests and transport benchmarks.

:func:`zenoh_entries` mirrors ``shared.transport.TransportConfig.to_json5`` (branch
``dispatch``: scouting off, explicit endpoints, 0.5 s connect retry, router scouting delay 0)
and merges :meth:`shared.security.SecurityConfig.to_json5` into it exactly as the transport
does after its two-line change (see docs/security.md, "Plugging into shared/transport.py").
Once ``shared.transport`` is on main these helpers can build a ``TransportConfig`` instead.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Sequence
from typing import Any

from shared.security import SecurityConfig


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def zenoh_entries(
    mode: str,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    security: SecurityConfig | None = None,
    *,
    lease_s: float = 10.0,
    keep_alive: int = 4,
    retry_s: float = 0.5,
    connect_timeout_s: float | None = 2.0,
) -> dict[str, Any]:
    retry_ms = int(round(retry_s * 1000))
    retry = {"period_init_ms": retry_ms, "period_max_ms": retry_ms, "period_increase_factor": 1.0}
    out: dict[str, Any] = {
        "mode": mode,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/link/tx/lease": int(round(lease_s * 1000)),
        "transport/link/tx/keep_alive": keep_alive,
        "connect/retry": retry,
        "listen/retry": retry,
    }
    if mode == "router":
        out["scouting/delay"] = 0
        out["listen/endpoints"] = list(listen)
    elif listen:
        out["listen/endpoints"] = list(listen)
    if connect:
        out["connect/endpoints"] = list(connect)
        out["connect/timeout_ms"] = -1 if connect_timeout_s is None else int(connect_timeout_s * 1000)
        out["connect/exit_on_failure"] = mode == "client"
    if security is not None:
        out.update(security.to_json5(mode, listen, connect))  # the merge point
    return out


def zenoh_config(*args: Any, **kw: Any) -> Any:
    import zenoh

    conf = zenoh.Config()
    for key, value in zenoh_entries(*args, **kw).items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_router(endpoint: str, security: SecurityConfig | None = None, **kw: Any) -> Any:
    import zenoh

    return zenoh.open(zenoh_config("router", [endpoint], (), security, **kw))


def open_client(endpoint: str, security: SecurityConfig | None = None, **kw: Any) -> Any:
    import zenoh

    return zenoh.open(zenoh_config("client", (), [endpoint], security, **kw))


def secure_transport_class() -> type:
    """``shared.transport.TransportConfig`` plus the proposed ``security`` field: the two-line
    merge of docs/security.md, applied in a subclass until shared/transport.py has it."""
    from shared.transport import TransportConfig

    class SecureTransportConfig(TransportConfig):
        security: SecurityConfig = SecurityConfig()

        def to_json5(self) -> dict[str, Any]:
            out = super().to_json5()
            out.update(self.security.to_json5(self.mode, self.listen, self.connect))
            return out

    return SecureTransportConfig
