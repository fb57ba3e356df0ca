"""A whole farm on one machine: a coordinator (in-process Zenoh router) and local worker processes.

:class:`LocalFarm` is what ``farm demo`` and the end-to-end tests run: it opens the memory (a
temporary file unless given), starts a :class:`~coordinator.service.CoordinatorService` on a
free loopback port, starts ``farm worker`` subprocesses connected to it, and on exit stops the
workers (SIGTERM, then SIGKILL after a grace period) and closes the coordinator and its Zenoh
session, so the process exits cleanly.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coordinator.service import CoordinatorConfig, CoordinatorService
from shared.errors import FarmError

_ROOT = Path(__file__).resolve().parent.parent  # the directory holding the bofarm packages


def worker_command(endpoint: str, *, slots: int = 1, evaluator: str = "pybullet", worker_id: str | None = None,
                   cache_dir: Path | None = None, extra: list[str] | None = None) -> list[str]:
    """The ``farm worker`` command line of a local worker."""
    cmd = [sys.executable, "-m", "bofarm", "worker", "--connect", endpoint, "--slots", str(slots), "--evaluator", evaluator]
    if worker_id:
        cmd += ["--worker-id", worker_id]
    if cache_dir is not None:
        cmd += ["--cache-dir", str(cache_dir)]
    return cmd + list(extra or [])


def subprocess_env() -> dict[str, str]:
    """The environment of a child ``python -m bofarm``: this source tree first on PYTHONPATH."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(_ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def start_worker(endpoint: str, log_file: Path, **kw: Any) -> subprocess.Popen[bytes]:
    """Start one ``farm worker`` process; its output goes to ``log_file``."""
    with open(log_file, "ab") as log:
        return subprocess.Popen(  # noqa: S603 - our own interpreter and module
            worker_command(endpoint, **kw), stdout=log, stderr=subprocess.STDOUT, env=subprocess_env(), cwd=str(_ROOT)
        )


def stop_process(p: subprocess.Popen[bytes], grace_s: float = 10.0) -> int | None:
    """SIGTERM, wait up to ``grace_s``, then SIGKILL. Returns the exit code."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)
    return p.returncode


@dataclass
class LocalFarm:
    """Coordinator + ``workers`` local worker processes (``slots`` each). Use with ``with``."""

    db: Path | None = None
    workers: int = 2
    slots: int = 1
    evaluator: str = "pybullet"
    dispatch_config: Any = None
    coordinator_config: CoordinatorConfig = CoordinatorConfig()
    service_kw: dict[str, Any] = field(default_factory=dict)
    #: open a separate Zenoh router here and let the coordinator connect to it as a client
    #: (what `farm coordinator --connect` does), instead of the coordinator being the router
    external_router: bool = False
    endpoint: str = ""
    router: Any = None
    service: CoordinatorService | None = None
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)
    workdir: Path | None = None
    _tmp: tempfile.TemporaryDirectory[str] | None = None

    def __enter__(self) -> LocalFarm:
        from shared.transport import TransportConfig, free_tcp_endpoint

        self._tmp = tempfile.TemporaryDirectory(prefix="bofarm-")
        self.workdir = Path(self._tmp.name)
        if self.db is None:
            self.db = self.workdir / "farm.duckdb"
        self.endpoint = free_tcp_endpoint()
        try:
            transport = TransportConfig.router(self.endpoint)
            if self.external_router:
                from shared.transport import open_session

                self.router = open_session(transport)
                transport = TransportConfig.client(self.endpoint)
            self.service = CoordinatorService(
                str(self.db),
                transport,
                dispatch_config=self.dispatch_config,
                coordinator_config=self.coordinator_config,
                **self.service_kw,
            ).start()
            for i in range(self.workers):
                self.add_worker(f"local-w{i}")
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def add_worker(self, worker_id: str) -> subprocess.Popen[bytes]:
        assert self.workdir is not None  # noqa: S101
        p = start_worker(
            self.endpoint,
            self.workdir / f"{worker_id}.log",
            slots=self.slots,
            evaluator=self.evaluator,
            worker_id=worker_id,
            cache_dir=self.workdir / "assets",
        )
        self.procs.append(p)
        return p

    def wait_for_workers(self, n: int | None = None, timeout_s: float = 60.0) -> None:
        """Block until ``n`` (default: all) workers have joined the dispatcher."""
        want = self.workers if n is None else n
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if self.service is not None and self.service.dispatcher is not None and len(self.service.dispatcher.workers()) >= want:
                return
            dead = [p for p in self.procs if p.poll() is not None]
            if dead:
                raise FarmError(f"a worker process exited with code {dead[0].returncode}: see {self.worker_logs()}")
            time.sleep(0.05)
        raise FarmError(f"only {len(self.service.dispatcher.workers()) if self.service else 0}/{want} workers joined in {timeout_s:.0f} s")

    def worker_logs(self) -> str:
        if self.workdir is None:
            return ""
        return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(self.workdir.glob("*.log")))

    def __exit__(self, *exc: object) -> None:
        import logging

        # the workers are stopped on purpose: their "worker lost" warnings are expected
        dlog = logging.getLogger("coordinator.dispatch")
        level = dlog.level
        dlog.setLevel(logging.ERROR)
        try:
            for p in self.procs:
                stop_process(p)
            t0 = time.monotonic()
            disp = self.service.dispatcher if self.service is not None else None
            while disp is not None and disp.workers() and time.monotonic() - t0 < 3.0:
                time.sleep(0.02)
        finally:
            dlog.setLevel(level)
        if self.service is not None:
            self.service.close()
            self.service = None
        if self.router is not None:
            self.router.close()
            self.router = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
