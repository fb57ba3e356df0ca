"""Issue 17, finding 4: a liveliness token advertising millions of slots. A real `farm
coordinator`; the attacker is a plain zenoh client declaring ghost workers' tokens."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from shared import keys
from shared.errors import ProtocolError
from shared.transport import TransportConfig, open_session
from tests.security.attack import control_get, coordinator_process

pytestmark = pytest.mark.timeout(120)

STATUS = json.dumps({"v": 1, "kind": "status"}).encode()


def test_ghost_worker_with_millions_of_slots_is_ignored(tmp_path: Path) -> None:
    with coordinator_process(tmp_path) as (ep, p, log):
        s = open_session(TransportConfig.client(ep))
        try:
            base = f"{keys.PREFIX}/liveliness/worker"
            tokens = [s.liveliness().declare_token(f"{base}/ghost/slots/3000000"),
                      s.liveliness().declare_token(f"{base}/ghost2/slots/1025"),
                      s.liveliness().declare_token(keys.worker_liveliness("fine", keys.MAX_SLOTS))]
            time.sleep(1.5)
            status, took = control_get(s, "status", STATUS, timeout=30)
            assert status is not None and status["ok"], "no status reply"
            assert took < 3.0, f"status took {took:.1f} s"
            workers = {w["worker_id"]: w["slots"] for w in status["workers"]}
            assert workers == {"fine": keys.MAX_SLOTS}, workers
            for t in tokens:
                t.undeclare()
            assert p.poll() is None
        finally:
            s.close()
        assert "ignoring liveliness token" in log.read_text()


def test_slot_count_is_bounded_in_the_key_module() -> None:
    assert keys.parse_worker_liveliness(keys.worker_liveliness("w", 4)) == ("w", 4)
    for n in (0, keys.MAX_SLOTS + 1, 3_000_000):
        with pytest.raises(ProtocolError):
            keys.worker_liveliness("w", n)
        with pytest.raises(ProtocolError):
            keys.parse_worker_liveliness(f"{keys.PREFIX}/liveliness/worker/w/slots/{n}")
    for bad in ("-1", "+3", "1e3", "99999999999999999999", "٣"):
        with pytest.raises(ProtocolError):
            keys.parse_worker_liveliness(f"{keys.PREFIX}/liveliness/worker/w/slots/{bad}")


def test_total_slots_are_bounded(tmp_path: Path) -> None:
    from coordinator.dispatch import DispatchConfig, Dispatcher
    from shared.transport import free_tcp_endpoint

    ep = free_tcp_endpoint()
    router = open_session(TransportConfig.router(ep))
    d = Dispatcher(router, DispatchConfig(max_total_slots=10))
    d.start()
    c = open_session(TransportConfig.client(ep))
    try:
        toks = [c.liveliness().declare_token(keys.worker_liveliness(f"w{i}", 4)) for i in range(4)]
        end = time.monotonic() + 10
        while len(d.workers()) < 2 and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(0.5)
        assert sum(w.slots for w in d.workers()) <= 10 and len(d.workers()) == 2
        for t in toks:
            t.undeclare()
    finally:
        c.close()
        d.close()
        router.close()
