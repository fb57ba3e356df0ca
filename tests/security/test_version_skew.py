"""Version skew, with real sessions and real processes: a worker and a CLI whose protocol version
is patched to 2 (in their own process only) meet a real `farm coordinator` (v1) on loopback. Both
are refused with the versions named, on both sides: the worker exits before it is ever
dispatched to, the CLI exits with "coordinator speaks protocol v1, this farm CLI v2: upgrade ...",
and the coordinator logs and counts each refused peer. Same-version peers are unaffected."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from coordinator.demo import stop_process, subprocess_env
from shared import protocol
from shared.errors import VersionSkewError
from shared.protocol_control import ControlClient, ListRequest
from shared.transport import TransportConfig, free_tcp_endpoint, open_session

ROOT = Path(__file__).resolve().parents[2]

#: run the real `farm` entry point with the protocol version patched in this process only
PATCHED = "import sys, shared.protocol as p; p.PROTOCOL_VERSION = 2; from bofarm.cli import main; sys.argv[0] = 'farm'; main()"


def patched_farm(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(  # noqa: S603
        [sys.executable, "-c", PATCHED, *args], capture_output=True, text=True, timeout=timeout,
        env=subprocess_env(), cwd=ROOT,
    )


def start_coordinator(ep: str, db: Path, logf: Path, patched: bool = False) -> subprocess.Popen[bytes]:
    """A real ``farm coordinator`` on ``ep`` (``patched``: its protocol version is 2), once it
    accepts connections (a same-version CLI, or for the patched one a session, gets through)."""
    argv = ["-c", PATCHED] if patched else ["-m", "bofarm"]
    with open(logf, "ab") as log:
        proc = subprocess.Popen(  # noqa: S603
            [sys.executable, *argv, "coordinator", "--db", str(db), "--listen", ep],
            stdout=log, stderr=subprocess.STDOUT, env=subprocess_env(), cwd=ROOT,
        )
    t0 = time.monotonic()
    while True:
        try:
            if patched:
                with open_session(TransportConfig.client(ep)) as s:
                    if protocol.check_coordinator_version(s, "coordinator", timeout_s=1.0) is None:
                        raise RuntimeError("no hello yet")
            else:
                with ControlClient(ep, timeout_s=2) as c:
                    c.request(ListRequest())
            return proc
        except VersionSkewError:  # the patched coordinator answers: it is up
            return proc
        except Exception:  # noqa: BLE001 - still starting
            assert proc.poll() is None and time.monotonic() - t0 < 60, logf.read_text()
            time.sleep(0.3)


@pytest.fixture()
def coordinator(tmp_path: Path):  # type: ignore[no-untyped-def]
    ep = free_tcp_endpoint()
    logf = tmp_path / "coordinator.log"
    proc = start_coordinator(ep, tmp_path / "f.duckdb", logf)
    try:
        yield ep, logf
    finally:
        stop_process(proc)


def test_worker_and_cli_of_another_version_are_refused_on_both_sides(coordinator) -> None:  # type: ignore[no-untyped-def]
    ep, logf = coordinator
    # a same-version hello is accepted (and the coordinator refuses nobody)
    with open_session(TransportConfig.client(ep)) as s:
        assert protocol.check_coordinator_version(s, "cli") == protocol.PROTOCOL_VERSION == 1

    w = patched_farm("worker", "--connect", ep, "--worker-id", "w9", "--evaluator", "trivial", "--cache-dir", str(logf.parent / "cache"))
    assert w.returncode == 2, w.stderr
    assert "coordinator speaks protocol v1, this worker v2: upgrade" in " ".join(w.stderr.split()), w.stderr

    c = patched_farm("list", "--connect", ep)
    assert c.returncode == 2, c.stderr
    assert "coordinator speaks protocol v1, this farm CLI v2: upgrade" in " ".join(c.stderr.split()), c.stderr

    time.sleep(0.3)
    text = logf.read_text()
    assert "refused worker w9: it speaks protocol v2, this coordinator v1" in text, text
    assert "refused cli (no id): it speaks protocol v2, this coordinator v1" in text, text
    assert "2 peer(s) of another version refused so far" in text, text
    # the refused worker never joined: the coordinator lists no worker
    with ControlClient(ep, timeout_s=2) as cl:
        from shared.protocol_control import StatusRequest

        assert cl.request(StatusRequest()).workers == []


def test_a_running_worker_stops_when_a_coordinator_of_another_version_takes_over(tmp_path: Path) -> None:
    """The hello is said again whenever a coordinator appears (its presence token on the
    version-independent hello key): a same-version restart keeps the worker, an upgraded
    coordinator (v2 here) ends it with exit code 2 and the versions named, on both sides."""
    from shared.protocol_control import StatusRequest

    ep = free_tcp_endpoint()
    log1, log2 = tmp_path / "c1.log", tmp_path / "c2.log"
    c1 = start_coordinator(ep, tmp_path / "a.duckdb", log1)
    w = subprocess.Popen(  # noqa: S603
        [sys.executable, "-m", "bofarm", "worker", "--connect", ep, "--worker-id", "w5", "--evaluator", "trivial",
         "--cache-dir", str(tmp_path / "cache")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=subprocess_env(), cwd=ROOT,
    )
    c2 = None
    try:
        def joined() -> bool:
            with ControlClient(ep, timeout_s=2) as cl:
                return [x.worker_id for x in cl.request(StatusRequest()).workers] == ["w5"]

        t0 = time.monotonic()
        while not joined():
            assert w.poll() is None and time.monotonic() - t0 < 60
            time.sleep(0.2)
        # a same-version coordinator restart: the worker says the hello again and stays
        stop_process(c1)
        c1 = start_coordinator(ep, tmp_path / "a.duckdb", log1)
        t0 = time.monotonic()
        while not joined():
            assert w.poll() is None and time.monotonic() - t0 < 60
            time.sleep(0.2)
        # an upgraded coordinator (protocol v2) takes the endpoint over: the v1 worker stops itself
        stop_process(c1)
        c2 = start_coordinator(ep, tmp_path / "b.duckdb", log2, patched=True)
        out, err = w.communicate(timeout=60)
        assert w.returncode == 2, err
        assert "coordinator speaks protocol v2, this worker v1: upgrade" in " ".join(err.split()), err
        time.sleep(0.3)
        assert "refused worker w5: it speaks protocol v1, this coordinator v2" in log2.read_text()
    finally:
        if w.poll() is None:
            w.kill()
            w.communicate()
        for c in (c1, c2):
            if c is not None:
                stop_process(c)


def test_in_process_patched_cli_raises_version_skew(coordinator, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    ep, logf = coordinator
    monkeypatch.setattr(protocol, "PROTOCOL_VERSION", 3)
    with pytest.raises(VersionSkewError, match=r"coordinator speaks protocol v1, this farm CLI v3: upgrade the coordinator"):
        ControlClient(ep, timeout_s=2).open()


def test_hello_parsing_and_messages() -> None:
    v, role, peer = protocol.parse_hello(protocol.hello_payload("worker", "w1"))
    assert (v, role, peer) == (protocol.PROTOCOL_VERSION, "worker", "w1")
    for bad in (b"nope", b"[]", b'{"hello": "other", "protocol": 1, "role": "cli"}', b'{"hello": "bofarm", "protocol": true, "role": "cli"}',
                b'{"hello": "bofarm", "protocol": 1, "role": "king"}'):
        with pytest.raises(protocol.ProtocolError):
            protocol.parse_hello(bad)
    assert protocol.skew_message("cli", 3, 2).startswith("coordinator speaks protocol v3, this farm CLI v2: upgrade this machine")
