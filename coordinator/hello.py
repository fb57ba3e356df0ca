"""The coordinator's side of the version hello (``keys.HELLO``, see ``shared.protocol``).

:class:`HelloServer` answers every hello with this coordinator's protocol version; a peer (worker
or CLI) that speaks another version is logged as refused and counted in :attr:`HelloServer.refused`
(by role). The peer refuses itself on reading the answer (``check_coordinator_version``): a worker
exits before it declares its queryable or liveliness token, so it is never dispatched to; a CLI
exits with the message before it sends its request.
"""

from __future__ import annotations

import json
import logging
import threading
from collections import Counter
from typing import Any

from shared import keys, protocol
from shared.errors import ProtocolError

log = logging.getLogger(__name__)


class HelloServer:
    """Declares the hello queryable and the coordinator's liveliness token
    (``keys.COORDINATOR_LIVELINESS``: lets a CLI whose request got no reply tell "access denied"
    from "coordinator down", ``shared.security.explain_no_reply``) on ``session``; :meth:`close`
    undeclares both."""

    def __init__(self, session: Any) -> None:
        self.refused: Counter[str] = Counter()  # role -> refused hellos
        self._lock = threading.Lock()
        self._queryable = session.declare_queryable(keys.HELLO, self._on_query)
        self._token = session.liveliness().declare_token(keys.COORDINATOR_LIVELINESS)
        # presence on the version-independent hello key: a worker of any version sees this
        # coordinator appear and says the hello again (worker.node: refused, it stops)
        self._presence = session.liveliness().declare_token(keys.HELLO)

    def reply_payload(self) -> bytes:
        return json.dumps({"hello": "bofarm", "protocol": protocol.PROTOCOL_VERSION, "role": "coordinator", "id": None}).encode()

    def _on_query(self, query: Any) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                v, role, peer = protocol.parse_hello(payload)
            except ProtocolError as e:
                log.warning("ignoring a malformed version hello: %s", e)
                v, role, peer = None, None, None
            if v is not None and v != protocol.PROTOCOL_VERSION:
                with self._lock:
                    self.refused[role] += 1
                    n = sum(self.refused.values())
                log.warning(
                    "refused %s %s: it speaks protocol v%d, this coordinator v%d (upgrade the older side; "
                    "%d peer(s) of another version refused so far)",
                    role, peer or "(no id)", v, protocol.PROTOCOL_VERSION, n,
                )
            query.reply(keys.HELLO, self.reply_payload())
        except Exception as e:  # noqa: BLE001 - never let a hello break the session
            log.warning("could not answer a version hello: %s", e)
        finally:
            try:
                query.drop()
            except Exception:  # noqa: BLE001,S110
                pass

    def close(self) -> None:
        for ent in (self._presence, self._token, self._queryable):
            try:
                ent.undeclare()
            except Exception:  # noqa: BLE001,S110 - closing anyway
                pass
