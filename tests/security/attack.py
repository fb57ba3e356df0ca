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
