"""Zenoh's runtime threads (`shared.transport.ZENOH_RUNTIME_DEFAULT`): one thread per process
unless the user sets ZENOH_RUNTIME. Real sessions in fresh processes (Zenoh reads the variable
once per process, so each case needs its own interpreter)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from shared import transport

ROOT = Path(__file__).resolve().parents[1]

# opens a router and a client on loopback, makes one get round trip between them (so the link's
# rx/tx tasks exist), and prints the names of this process's threads and the variable in force
_PROBE = r"""
import json, os, threading, time
from shared.transport import TransportConfig, free_tcp_endpoint, open_session
import zenoh
ep = free_tcp_endpoint()
with open_session(TransportConfig.router(ep)) as r, open_session(TransportConfig.client(ep)) as c:
    q = c.declare_queryable("probe/x", zenoh.handlers.Callback(lambda q: (q.reply(q.key_expr, b"ok"), q.drop()), indirect=False))
    time.sleep(0.3)
    got = [bytes(x.ok.payload.to_bytes()) for x in r.get("probe/x", timeout=5) if x.ok is not None]
    names = sorted(open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task"))
    q.undeclare()
print(json.dumps({"got": [g.decode() for g in got], "threads": names, "env": os.environ.get("ZENOH_RUNTIME")}))
"""


def _probe(env_runtime: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    env["PYTHONPATH"] = str(ROOT)
    if env_runtime is not None:
        env["ZENOH_RUNTIME"] = env_runtime
    out = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _zenoh_threads(names: list[str]) -> set[str]:
    return {n.split("-")[0] for n in names if n.split("-")[0] in {"app", "acc", "tx", "rx", "net"}}


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc to list threads")
def test_default_is_one_zenoh_thread_and_works() -> None:
    res = _probe(None)
    assert res["got"] == ["ok"]  # a real get round trip over the one thread
    assert res["env"] == transport.ZENOH_RUNTIME_DEFAULT
    # only the app runtime: no rx/tx/acc/net threads (tokio may add idle blocking-pool threads,
    # also named app-N, when a callback calls a blocking Zenoh API such as reply)
    assert _zenoh_threads(res["threads"]) == {"app"}, res["threads"]


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc to list threads")
def test_users_zenoh_runtime_wins() -> None:
    res = _probe("()")  # Zenoh's own pools
    assert res["got"] == ["ok"]
    assert res["env"] == "()"
    assert {"rx", "tx"} <= _zenoh_threads(res["threads"]), res["threads"]


def test_apply_runtime_default_keeps_a_set_value(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ZENOH_RUNTIME", "(app: (worker_threads: 2))")
    assert transport.apply_runtime_default() == "(app: (worker_threads: 2))"
    monkeypatch.delenv("ZENOH_RUNTIME")
    assert transport.apply_runtime_default() == transport.ZENOH_RUNTIME_DEFAULT
    assert os.environ["ZENOH_RUNTIME"] == transport.ZENOH_RUNTIME_DEFAULT
