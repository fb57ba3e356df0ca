"""A tiny network lab of Linux network namespaces, for multi-host tests on one machine.

:class:`NetLab` creates a *switch* namespace holding a bridge and one namespace per host, each
linked to the bridge by a veth pair (``eth0`` in the host, ``p<i>`` on the switch), with
addresses of the test's own hosts in ``10.213.0.0/24``. Nothing is added to the machine's own
(root) namespace: traffic only flows between the namespaces the lab created. It runs commands
and long-lived processes inside a host (``ip netns exec``), cuts a host's link silently
(``ip link set p<i> down`` on the switch side: the host keeps its address and sees no error,
its peers just stop hearing it) and restores it, and tears everything down in :meth:`close`,
also when a test fails (the pytest fixture calls it in a ``finally``).

Needs root and the ``ip`` command (iproute2); :func:`unavailable_reason` says why not.
"""

from __future__ import annotations

import itertools
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

PREFIX = "bfsec"           # every namespace this lab creates starts with it
SUBNET = "10.213.0"        # host i gets SUBNET.(i+1)/24
_counter = itertools.count()


def unavailable_reason() -> str | None:
    """None if namespaces can be used here, else why not (for ``pytest.skip``)."""
    if not sys.platform.startswith("linux"):
        return f"network namespaces need Linux (this is {sys.platform})"
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root (run the netns tests as root, as CI does)"
    name = f"{PREFIX}-probe{os.getpid()}"
    res = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if res.returncode != 0:
        return f"`ip netns add` failed here: {res.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return None


def _ip(*args: str) -> None:
    res = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if res.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)} failed: {res.stderr.strip()}")


@dataclass
class Host:
    name: str
    netns: str
    addr: str
    switch_port: str
    index: int


class Proc:
    """A process in a namespace whose stdout lines (JSON objects) are collected with times."""

    def __init__(self, argv: list[str], name: str, env: dict[str, str] | None = None, cwd: Path | None = None) -> None:
        self.name = name
        self.popen = subprocess.Popen(
            argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env=env, cwd=cwd, start_new_session=True,
        )
        self.events: queue.Queue[dict[str, Any]] = queue.Queue()
        self.lines: list[str] = []
        self.history: list[dict[str, Any]] = []  # every event, also those wait_for skipped
        self.stderr: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=self._read_err, daemon=True).start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.append(line)
            try:
                ev = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(ev, dict):
                self.history.append(ev)
                self.events.put(ev)

    def _read_err(self) -> None:
        assert self.popen.stderr is not None
        for line in self.popen.stderr:
            self.stderr.append(line)

    def wait_for(self, pred: Callable[[dict[str, Any]], bool], timeout: float) -> dict[str, Any] | None:
        """The first event (from now on) satisfying ``pred``, or None after ``timeout`` s."""
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            try:
                ev = self.events.get(timeout=left)
            except queue.Empty:
                return None
            if pred(ev):
                return ev

    def send(self, line: str) -> None:
        assert self.popen.stdin is not None
        self.popen.stdin.write(line + "\n")
        self.popen.stdin.flush()

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 5.0) -> None:
        if self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, sig)  # its own session: only this process and its children
            except ProcessLookupError:
                pass
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait(timeout=timeout)

    def diagnostics(self) -> str:
        return f"--- {self.name} stdout ---\n{''.join(self.lines[-40:])}--- stderr ---\n{''.join(self.stderr[-40:])}"


@dataclass
class NetLab:
    """Namespaces + bridge + veths; see the module docstring."""

    tag: str = field(default_factory=lambda: f"{os.getpid() % 100000}x{next(_counter)}")
    hosts: dict[str, Host] = field(default_factory=dict)
    procs: list[Proc] = field(default_factory=list)
    _namespaces: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.switch = f"{PREFIX}-{self.tag}-sw"
        self._add_ns(self.switch)
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "up")

    def _add_ns(self, name: str) -> None:
        _ip("netns", "add", name)
        self._namespaces.append(name)
        _ip("-n", name, "link", "set", "lo", "up")

    def add_host(self, name: str) -> Host:
        """A host namespace with ``eth0`` = ``10.213.0.(i+1)/24`` on the lab's bridge."""
        i = len(self.hosts)
        if i >= 250:
            raise ValueError("a NetLab holds at most 250 hosts")
        ns, port, addr = f"{PREFIX}-{self.tag}-{name}", f"p{i}", f"{SUBNET}.{i + 1}"
        self._add_ns(ns)
        _ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", port, "netns", self.switch)
        _ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
        _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", "eth0")
        _ip("-n", ns, "link", "set", "eth0", "up")
        host = Host(name, ns, addr, port, i)
        self.hosts[name] = host
        return host

    def run(self, host: Host, argv: Sequence[str], timeout: float = 30, **kw: Any) -> subprocess.CompletedProcess[str]:
        """Run a command inside ``host`` and wait for it."""
        return subprocess.run(["ip", "netns", "exec", host.netns, *argv], capture_output=True, text=True, timeout=timeout, **kw)

    def spawn(self, host: Host, argv: Sequence[str], name: str | None = None, **kw: Any) -> Proc:
        """Start a long-lived process inside ``host``; stopped by :meth:`close` at the latest."""
        p = Proc(["ip", "netns", "exec", host.netns, *argv], name or f"{host.name}:{argv[0]}", **kw)
        self.procs.append(p)
        return p

    def cut(self, host: Host) -> None:
        """Silently disconnect ``host``: its switch port goes down, its own eth0 stays up."""
        _ip("-n", self.switch, "link", "set", host.switch_port, "down")

    def restore(self, host: Host) -> None:
        _ip("-n", self.switch, "link", "set", host.switch_port, "up")

    def close(self) -> None:
        """Stop every process, delete every namespace created (veths go with them). Idempotent."""
        for p in self.procs:
            try:
                p.stop()
            except Exception:  # noqa: BLE001 - teardown must go on
                pass
        self.procs.clear()
        for ns in reversed(self._namespaces):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)
        self._namespaces.clear()

    def namespaces(self) -> list[str]:
        return list(self._namespaces)


def lab_namespaces_left(tag: str) -> list[str]:
    """Namespaces of the lab ``tag`` still present (should be [] after close)."""
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    return [line.split()[0] for line in out.splitlines() if line.startswith(f"{PREFIX}-{tag}-")]
