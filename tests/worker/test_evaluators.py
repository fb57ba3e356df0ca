"""Evaluator plug-ins: trivial, command (JSON stdin/stdout, timeout), python entry point, and the
outcome coercion that never clips. Plus one end-to-end run of each plug-in through a worker."""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest

from shared.errors import ConfigError
from shared.evaluation import EvalOutcome, EvalRequest, EvalStatus, SimSettings
from worker.evaluators import (
    CommandEvaluator,
    EvalContext,
    TrivialEvaluator,
    coerce_outcome,
    load_evaluator,
    run_evaluation,
    trivial_score,
)


def ctx(time_limit_s: float = 5.0, mesh: Path | None = None) -> EvalContext:
    req = EvalRequest(object_name="box", params={"p1": 0.5, "p2": 1.5}, seed=3, settings=SimSettings(time_limit_s=time_limit_s))
    return EvalContext(request=req, obj=None, mesh_file=mesh, time_limit_s=time_limit_s, job_id="r/0", attempt_id=1)


# plug-in entry points used by the python: tests (importable in slot processes too)
def plugin_score(c: EvalContext) -> float:
    return 10.0 * c.request.params["p1"] + c.request.seed


def plugin_dict(c: EvalContext) -> dict[str, Any]:
    return {"status": "failed", "failure_reason": "robot arm not homed"}


def plugin_raises(c: EvalContext) -> float:
    raise RuntimeError("gripper offline")


def plugin_mesh_size(c: EvalContext) -> float:
    return float(len(c.mesh_file.read_bytes()) if c.mesh_file else -1) % 100


def test_trivial_is_deterministic_and_in_range() -> None:
    a = trivial_score({"p1": 0.1}, 1)
    assert a == trivial_score({"p1": 0.1}, 1)
    assert a != trivial_score({"p1": 0.1}, 2)
    scores = [trivial_score({"p1": i / 7}, i) for i in range(200)]
    assert all(0 <= s <= 100 for s in scores) and len(set(scores)) > 150
    out = run_evaluation(TrivialEvaluator(), ctx())
    assert out.status is EvalStatus.OK and out.score == trivial_score({"p1": 0.5, "p2": 1.5}, 3)
    assert out.settings_fingerprint == SimSettings(time_limit_s=5.0).fingerprint()
    assert out.wall_s > 0


@pytest.mark.parametrize(
    ("value", "status", "reason"),
    [
        (42, EvalStatus.OK, None),
        ({"score": 99.5}, EvalStatus.OK, None),
        (150.0, EvalStatus.FAILED, "outside [0, 100]"),
        (-1, EvalStatus.FAILED, "outside [0, 100]"),
        (float("nan"), EvalStatus.FAILED, "not a finite number"),
        (True, EvalStatus.FAILED, "boolean"),
        ("87", EvalStatus.FAILED, "expected a number"),
        ({"status": "failed"}, EvalStatus.FAILED, "without a reason"),
        ({"status": "ok", "score": 5, "bogus": 1}, EvalStatus.FAILED, "invalid outcome"),
    ],
)
def test_coerce_outcome_never_clips(value: Any, status: EvalStatus, reason: str | None) -> None:
    out = coerce_outcome(value, "x")
    assert out.status is status
    if reason:
        assert reason in (out.failure_reason or "")
    else:
        assert out.score == float(value if not isinstance(value, dict) else value["score"])


def write_script(tmp_path: Path, body: str) -> str:
    p = tmp_path / "grasp.py"
    p.write_text(textwrap.dedent(body))
    return f"command:{sys.executable} {p}"


def test_command_evaluator_reads_stdin_and_prints_score(tmp_path: Path) -> None:
    spec = write_script(
        tmp_path,
        """
        import json, sys
        job = json.load(sys.stdin)
        print("warming up the robot")  # only the last line is the score
        print(json.dumps({"score": job["params"]["p1"] * 100, "cpu_s": 0.5}))
        """,
    )
    ev = load_evaluator(spec)
    assert isinstance(ev, CommandEvaluator)
    out = run_evaluation(ev, ctx())
    assert out.status is EvalStatus.OK and out.score == 50.0 and out.cpu_s == 0.5 and out.wall_s > 0


@pytest.mark.parametrize(
    ("body", "status", "reason"),
    [
        ("import sys; sys.stderr.write('no robot'); sys.exit(3)", EvalStatus.FAILED, "exited with code 3: no robot"),
        ("print('not json')", EvalStatus.FAILED, "no JSON score"),
        ("pass", EvalStatus.FAILED, "printed nothing"),
        ("print(250)", EvalStatus.FAILED, "outside [0, 100]"),
        ("import time; time.sleep(10)", EvalStatus.TIMEOUT, "time limit"),
    ],
)
def test_command_evaluator_failures_are_data(tmp_path: Path, body: str, status: EvalStatus, reason: str) -> None:
    out = run_evaluation(load_evaluator(write_script(tmp_path, body)), ctx(time_limit_s=1.0))
    assert out.status is status and reason in (out.failure_reason or ""), out
    assert out.score is None


def test_command_evaluator_gets_the_job_as_json(tmp_path: Path) -> None:
    dump = tmp_path / "seen.json"
    spec = write_script(tmp_path, f"import sys; open({str(dump)!r}, 'w').write(sys.stdin.read()); print(1)")
    run_evaluation(load_evaluator(spec), ctx(mesh=tmp_path / "m.obj"))
    seen = json.loads(dump.read_text())
    assert seen["params"] == {"p1": 0.5, "p2": 1.5} and seen["seed"] == 3
    assert seen["mesh_file"].endswith("m.obj") and seen["settings"]["time_limit_s"] == 5.0
    assert seen["job_id"] == "r/0" and seen["attempt_id"] == 1


def test_python_entry_point() -> None:
    out = run_evaluation(load_evaluator("python:tests.worker.test_evaluators:plugin_score"), ctx())
    assert out.status is EvalStatus.OK and out.score == 8.0
    assert out.evaluator == "python:tests.worker.test_evaluators:plugin_score"
    out = run_evaluation(load_evaluator("python:tests.worker.test_evaluators:plugin_dict"), ctx())
    assert out.status is EvalStatus.FAILED and out.failure_reason == "robot arm not homed"
    out = run_evaluation(load_evaluator("python:tests.worker.test_evaluators:plugin_raises"), ctx())
    assert out.status is EvalStatus.FAILED and "RuntimeError: gripper offline" in (out.failure_reason or "")


@pytest.mark.parametrize(
    ("spec", "msg"),
    [
        ("ray", "unknown evaluator"),
        ("command:", "needs a command"),
        ("command:'unclosed", "cannot split"),
        ("python:nomodule", "package.module:function"),
        ("python:no_such_mod_xyz:f", "cannot import"),
        ("python:json:nope", "no callable"),
        ("trivial:fast", "number of seconds"),
        ("trivial:-1", ">= 0"),
    ],
)
def test_bad_specs_are_config_errors(spec: str, msg: str) -> None:
    with pytest.raises(ConfigError, match=msg):
        load_evaluator(spec)


def test_pybullet_evaluator_unknown_object_fails_clearly() -> None:
    """The PyBullet evaluator imports worker.sim lazily; an object neither sent nor in the
    catalogue is a FAILED outcome saying so (a failed evaluation is data)."""
    out = run_evaluation(load_evaluator("pybullet"), ctx())  # object "box" is not in the catalogue
    assert out.status is EvalStatus.FAILED
    assert out.failure_reason and "unknown object 'box'" in out.failure_reason
    assert isinstance(out, EvalOutcome)


def plugin_sleep(c: EvalContext) -> float:
    """Sleeps params['p1'] seconds (time-limit tests), then scores 42."""
    import time

    time.sleep(c.request.params["p1"])
    return 42.0


def plugin_env_sleep(c: EvalContext) -> float:
    """Sleeps $BOFARM_TEST_SLEEP_S seconds (set per worker process), then scores 7."""
    import os
    import time

    time.sleep(float(os.environ.get("BOFARM_TEST_SLEEP_S", "0")))
    return 7.0


def plugin_crash(c: EvalContext) -> float:
    """Kills its own slot process if p1 > 0."""
    import os

    if c.request.params["p1"] > 0:
        os._exit(7)
    return 1.0


def plugin_gil_hog(c: EvalContext) -> float:
    """Holds the GIL for a very long time (catastrophic regex backtracking: one C call), so
    the slot's watchdog thread cannot run: only the parent's backstop can stop it."""
    import re

    re.match(r"(a+)+$", "a" * 64 + "b")
    return 1.0


def plugin_gil_hog_once(c: EvalContext) -> float:
    """Holds the GIL (as :func:`plugin_gil_hog`) in the first evaluation of the worker only (the
    file ``$BOFARM_TEST_HOG_MARK`` is created then); later ones return a score at once."""
    import os
    import re

    mark = os.environ["BOFARM_TEST_HOG_MARK"]
    try:
        fd = os.open(mark, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        from worker.evaluators import trivial_score

        return trivial_score(c.request.params, c.request.seed)
    os.close(fd)
    re.match(r"(a+)+$", "a" * 64 + "b")
    return 1.0
