"""Evaluate in a fresh interpreter (another hash seed): the determinism tests' other side."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from shared.evaluation import EvalRequest
from shared.objects import ObjectSpec

_CODE = (
    "import json, sys\n"
    "from pathlib import Path\n"
    "from shared.evaluation import EvalRequest\n"
    "from shared.objects import ObjectSpec\n"
    "from worker.sim import evaluate\n"
    "spec = ObjectSpec.model_validate_json(sys.argv[1]); req = EvalRequest.model_validate_json(sys.argv[2])\n"
    "o = evaluate(req, spec, Path(sys.argv[3]))\n"
    "print(json.dumps([o.score, [(a.status.value, a.reason, a.sim_time_s) for a in o.attempts]]))\n"
)


def evaluate_elsewhere(spec: ObjectSpec, req: EvalRequest, mesh: Path, hash_seed: str) -> list[Any]:
    """``[score, [(status, reason, sim_time_s), ...]]`` of ``evaluate(req, spec, mesh)`` run in a
    new Python process with ``PYTHONHASHSEED=hash_seed``."""
    env = {**os.environ, "PYTHONHASHSEED": hash_seed}
    root = Path(__file__).resolve().parents[3]
    res = subprocess.run([sys.executable, "-c", _CODE, spec.model_dump_json(), req.model_dump_json(), str(mesh)],
                         capture_output=True, text=True, timeout=300, env=env, cwd=root)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])
