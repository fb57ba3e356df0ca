"""Helpers for the issue-17 regression tests: an attacker is a plain zenoh-python client on the
farm's router, with no credentials, sending hand-made bytes (the wire, not our models)."""

from __future__ import annotations

import json
from typing import Any

from shared.evaluation import EvalRequest, SimSettings
from shared.objects import ObjectSpec
from shared.protocol import Job


def job_json(sha: str, *, obj: dict[str, Any] | None = None, worker_time_limit_s: float = 5.0) -> dict[str, Any]:
    """A valid :class:`Job` as a JSON dict, for an attacker to edit before sending."""
    spec = ObjectSpec(name="box", mass_kg=0.1, friction=0.5, mesh_sha256=sha, mesh_format="obj")
    req = EvalRequest(object_name="box", object_hash=sha, params={"p1": 0.1}, seed=1,
                      settings=SimSettings(time_limit_s=worker_time_limit_s))
    job = Job(campaign_id="c", run_id="c/r0", iteration=0, job_id="c/r0/0", attempt_id=1,
              request=req, obj=spec, deadline_s=20.0)
    out = json.loads(job.encode())
    if obj:
        out["obj"].update(obj)
    return out


def get_all(session: Any, key: str, payload: bytes, timeout: float = 15.0) -> list[tuple[bool, bytes]]:
    """``(ok, bytes)`` of every reply to a get."""
    out = []
    for r in session.get(key, payload=payload, timeout=timeout):
        if r.ok is not None:
            out.append((True, r.ok.payload.to_bytes()))
        else:
            out.append((False, r.err.payload.to_bytes()))
    return out


# --- a real `farm coordinator` process -------------------------------------------------------------
import contextlib  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from pathlib import Path  # noqa: E402


def farm_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "bofarm", *args]


@contextlib.contextmanager
def coordinator_process(tmp: Path, *args: str, db: Path | None = None) -> Iterator[tuple[str, subprocess.Popen[bytes], Path]]:
    """``farm coordinator --db tmp/farm.duckdb --listen tcp/127.0.0.1:PORT ARGS``; yields
    ``(endpoint, process, log file)`` once it answers a list request."""
    from coordinator.demo import stop_process, subprocess_env
    from shared.errors import TransportError
    from shared.protocol_control import ControlClient, ListRequest
    from shared.transport import free_tcp_endpoint

    ep = free_tcp_endpoint()
    log_path = tmp / f"coordinator-{ep.rsplit(':', 1)[1]}.log"
    with open(log_path, "ab") as log:
        p = subprocess.Popen(  # noqa: S603
            farm_cmd("coordinator", "--db", str(db or tmp / "farm.duckdb"), "--listen", ep, *args),
            stdout=log, stderr=subprocess.STDOUT, env=subprocess_env(),
        )
    try:
        end = time.monotonic() + 60
        while True:
            if p.poll() is not None:
                raise AssertionError(f"coordinator exited {p.returncode}: {log_path.read_text()[-3000:]}")
            try:
                with ControlClient(ep, timeout_s=3, connect_timeout_s=0.5) as c:
                    if c.request(ListRequest()).ok:
                        break
            except TransportError:
                pass
            if time.monotonic() > end:
                raise AssertionError(f"coordinator did not answer: {log_path.read_text()[-3000:]}")
            time.sleep(0.2)
        yield ep, p, log_path
    finally:
        stop_process(p, grace_s=5)


def control_get(session: Any, name: str, payload: bytes, timeout: float = 10.0) -> tuple[dict[str, Any] | None, float]:
    """An attacker's raw control request: (decoded JSON reply or None, seconds it took)."""
    from shared import keys

    t0 = time.monotonic()
    out = None
    for r in session.get(keys.control(name), payload=payload, timeout=timeout):
        if r.ok is not None:
            out = json.loads(r.ok.payload.to_bytes())
            break
    return out, time.monotonic() - t0


@contextlib.contextmanager
def worker_under_attack(tmp: Path) -> Iterator[tuple[Any, Any]]:
    """A dispatcher with one real `farm worker` (1 slot, trivial evaluator, joined) and a plain
    Zenoh session with no credentials playing the attacker; yields ``(farm, attacker)``."""
    from coordinator.dispatch import DispatchConfig
    from shared.transport import TransportConfig, open_session
    from tests.farm.test_dispatch import Farm

    farm = Farm(tmp, DispatchConfig(max_attempts=1))
    attacker = None
    try:
        farm.start_worker("w0", 1, "trivial")
        farm.wait_joined("w0")
        attacker = open_session(TransportConfig.client(farm.endpoint))
        yield farm, attacker
    finally:
        if attacker is not None:
            attacker.close()
        farm.close()
