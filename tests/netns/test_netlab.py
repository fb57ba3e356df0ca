"""The netns harness itself, and a router/client pair over TLS across two namespaces:
a silently cut link drops the client's liveliness token after the lease; restoring it, and
restarting the router, let the client reconnect by itself. Figures are printed (pytest -s)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shared import keys
from shared.security import create_certificates
from tests.netns.netlab import NetLab, lab_namespaces_left

ROOT = Path(__file__).resolve().parents[2]
LEASE_S = float(os.environ.get("BOFARM_NETNS_LEASE_S", "3.0"))
PORT = 7447
TCP_PROBE = (
    "import socket,sys\n"
    "s=socket.socket(); s.settimeout(1.0)\n"
    "try:\n    s.connect((sys.argv[1], int(sys.argv[2]))); print('open')\n"
    "except OSError as e:\n    print(type(e).__name__)\n"
)


def test_lab_links_cut_restore_and_teardown(netns_available: None) -> None:
    lab = NetLab()
    tag = lab.tag
    try:
        a, b = lab.add_host("a"), lab.add_host("b")
        assert (a.addr, b.addr) == ("10.213.0.1", "10.213.0.2")
        srv = lab.spawn(a, [sys.executable, "-c",
            "import socket,time\ns=socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)\n"
            f"s.bind(('{a.addr}', 9000)); s.listen(); print('{{\"ev\": \"listening\"}}', flush=True)\n"
            "while True:\n    c,_=s.accept(); c.close()\n"], name="tcp-server")
        assert srv.wait_for(lambda e: e.get("ev") == "listening", 10), srv.diagnostics()
        probe = lambda: lab.run(b, [sys.executable, "-c", TCP_PROBE, a.addr, "9000"]).stdout.strip()  # noqa: E731
        assert probe() == "open"
        # nothing of the lab is in the machine's own namespace (checked without sending anything)
        root = subprocess.run(["ip", "-4", "addr"], capture_output=True, text=True).stdout
        assert "10.213.0." not in root
        lab.cut(b)
        assert probe() in ("TimeoutError", "timeout")  # silent: no RST, no error, just nothing
        assert "10.213.0.2/24" in lab.run(b, ["ip", "addr", "show", "eth0"]).stdout  # b keeps its address
        lab.restore(b)
        assert probe() == "open"
        assert set(lab_namespaces_left(tag)) == set(lab.namespaces())
    finally:
        lab.close()
    assert lab_namespaces_left(tag) == []
    assert all(p.popen.poll() is not None for p in [srv])


@pytest.fixture(scope="module")
def lab_pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("netns-pki")
    create_certificates(d, coordinator_hosts=["10.213.0.1"], workers=["w1", "w2"], operators=["alice"])
    return d


def _zproc(lab: NetLab, host, role: str, pki: Path, *extra: str):  # type: ignore[no-untyped-def]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return lab.spawn(host, [sys.executable, "-m", "tests.netns.zproc", role, "--pki", str(pki),
                            "--lease", str(LEASE_S), *extra], name=role, env=env, cwd=ROOT)


def test_tls_client_across_namespaces_lease_and_reconnection(netlab: NetLab, lab_pki: Path) -> None:
    coord, wk, wk2 = netlab.add_host("coord"), netlab.add_host("w1"), netlab.add_host("w2")
    ep = f"tls/{coord.addr}:{PORT}"
    token = lambda kind, w="w1": (lambda e: e.get("ev") == "token" and e.get("kind") == kind  # noqa: E731
                                  and e.get("key") == keys.worker_liveliness(w, 1))
    router = _zproc(netlab, coord, "router", lab_pki, "--listen", ep)
    assert router.wait_for(lambda e: e.get("ev") == "ready", 20), router.diagnostics()
    client = _zproc(netlab, wk, "client", lab_pki, "--connect", ep, "--worker", "w1")
    assert client.wait_for(lambda e: e.get("ev") == "ready", 30), client.diagnostics()
    assert router.wait_for(token("PUT"), 10), router.diagnostics() + client.diagnostics()
    other = _zproc(netlab, wk2, "client", lab_pki, "--connect", ep, "--worker", "w2")
    assert router.wait_for(token("PUT", "w2"), 30), router.diagnostics() + other.diagnostics()
    time.sleep(0.5)

    # 1. silent host: cut w1's link; the router drops its token after the lease
    t_cut = time.monotonic()
    netlab.cut(wk)
    gone = router.wait_for(token("DELETE"), LEASE_S + 10)
    assert gone, "the router never noticed the silent host\n" + router.diagnostics()
    detect_s = gone["t"] - t_cut
    w2_lost = [e for e in router.history if "/w2/" in e.get("key", "") and e.get("kind") == "DELETE"]
    assert w2_lost == [], f"cutting w1 disturbed w2: {w2_lost}"
    # 2. restore: the client reconnects by itself and re-declares its token
    time.sleep(1.0)
    t_up = time.monotonic()
    netlab.restore(wk)
    back = router.wait_for(token("PUT"), 30)
    assert back, "the client did not reconnect after the link came back\n" + router.diagnostics() + client.diagnostics()
    relink_s = back["t"] - t_up
    # 3. coordinator restart: kill the router, start a new one, the client rejoins
    router.stop()
    assert client.wait_for(lambda e: e.get("ev") == "coordinator" and e.get("kind") == "DELETE", 10)
    router2 = _zproc(netlab, coord, "router", lab_pki, "--listen", ep)
    ready = router2.wait_for(lambda e: e.get("ev") == "ready", 20)
    assert ready, router2.diagnostics()
    rejoin = router2.wait_for(token("PUT"), 15)
    assert rejoin, router2.diagnostics() + client.diagnostics()
    restart_s = rejoin["t"] - ready["t"]
    print(f"\n[netns] lease {LEASE_S:g} s: silent host detected after {detect_s:.2f} s; "
          f"reconnected {relink_s:.2f} s after the link came back; "
          f"rejoined {restart_s:.2f} s after the coordinator restarted (retry 0.5 s)")
    assert detect_s <= LEASE_S + 1.5  # default target: <= 5 s with the default 3 s test lease
    assert restart_s <= 3.0


def test_teardown_after_a_failure_inside_the_lab(netns_available: None) -> None:
    """A test body that raises mid-way (a process running, a link cut) leaves nothing behind."""
    lab = NetLab()
    tag = lab.tag
    proc = None
    with pytest.raises(RuntimeError, match="boom"):
        try:
            a = lab.add_host("a")
            lab.add_host("b")
            proc = lab.spawn(a, [sys.executable, "-c", "import time; time.sleep(600)"], name="sleeper")
            lab.cut(a)
            raise RuntimeError("boom")
        finally:
            lab.close()
    assert lab_namespaces_left(tag) == []
    assert proc is not None and proc.popen.poll() is not None
    lab.close()  # idempotent


def test_unavailable_reason_when_not_root(monkeypatch: pytest.MonkeyPatch) -> None:
    from tests.netns import netlab

    monkeypatch.setattr(netlab.os, "geteuid", lambda: 1000)
    reason = netlab.unavailable_reason()
    assert reason is not None and ("root" in reason or "not installed" in reason or "Linux" in reason)
    monkeypatch.setattr(netlab.shutil, "which", lambda name: None)
    assert "not installed" in (netlab.unavailable_reason() or "") or "Linux" in (netlab.unavailable_reason() or "")
