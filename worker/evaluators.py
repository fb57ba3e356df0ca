"""Evaluator plug-ins: what a worker slot runs for one job.

An evaluator is a callable ``evaluate(ctx: EvalContext) -> EvalOutcome``. It runs inside a slot
process (one evaluation at a time); the worker enforces the time limit from outside by killing
the slot process, so an evaluator needs no timeout logic of its own (the command evaluator still
has one, to kill its child process).

Specs (``farm worker --evaluator SPEC``):

- ``pybullet`` (default): the headless PyBullet bin-picking simulator,
  ``worker.sim.evaluate(request, obj, mesh_file)`` (imported lazily, in the slot process);
- ``command:CMD``: runs ``CMD`` (split like a shell, no shell) with the job as JSON on stdin
  (:meth:`EvalContext.to_command_input`) and reads the score from stdout — a bare number, or an
  object ``{"score": 87.5}`` or ``{"status": "failed", "failure_reason": "..."}``;
- ``python:pkg.module:func``: calls ``func(ctx)``; it returns a number, such a dict, or an
  :class:`EvalOutcome`;
- ``trivial`` / ``trivial:SLEEP_S``: deterministic test evaluator, score in [0, 100] from a hash
  of (params, seed), optionally sleeping ``SLEEP_S`` seconds first (tests and benchmarks).

An exception inside an evaluator is a FAILED outcome with the reason (a failed evaluation is
data); a bad spec is a :class:`ConfigError` at worker start.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import math
import shlex
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shared.errors import ConfigError, EvaluationError
from shared.evaluation import EvalOutcome, EvalRequest, EvalStatus, SimSettings
from shared.objects import ObjectSpec


@dataclass(frozen=True)
class EvalContext:
    """Everything one evaluation gets: the request, the object's properties (if the coordinator
    sent them), the local path of its mesh (fetched and verified by hash; None if the request
    names no asset) and the time limit the worker enforces."""

    request: EvalRequest
    obj: ObjectSpec | None
    mesh_file: Path | None
    time_limit_s: float
    job_id: str = ""
    attempt_id: int = 0

    def to_command_input(self) -> dict[str, Any]:
        """The JSON object a ``command:`` evaluator reads on stdin."""
        return {
            "job_id": self.job_id,
            "attempt_id": self.attempt_id,
            "object_name": self.request.object_name,
            "object": self.obj.model_dump(mode="json") if self.obj else None,
            "mesh_file": str(self.mesh_file) if self.mesh_file else None,
            "params": self.request.params,
            "seed": self.request.seed,
            "settings": self.request.settings.model_dump(mode="json"),
            "time_limit_s": self.time_limit_s,
        }


Evaluator = Callable[[EvalContext], EvalOutcome]


def coerce_outcome(value: Any, evaluator: str) -> EvalOutcome:
    """A plug-in's return value (number, dict or EvalOutcome) -> a validated EvalOutcome.

    Out-of-range or non-finite scores are not clipped: they become FAILED outcomes saying so.
    """
    if isinstance(value, EvalOutcome):
        return value
    if isinstance(value, bool):
        return _failed(f"evaluator returned a boolean ({value}), expected a score in [0, 100]", evaluator)
    if isinstance(value, (int, float)):
        value = {"score": float(value)}
    if not isinstance(value, dict):
        return _failed(f"evaluator returned {type(value).__name__}, expected a number or a JSON object", evaluator)
    data = dict(value)
    data.setdefault("status", EvalStatus.OK.value if data.get("score") is not None else EvalStatus.FAILED.value)
    data.setdefault("evaluator", evaluator)
    score = data.get("score")
    if score is not None:
        if not isinstance(score, (int, float)) or isinstance(score, bool) or not math.isfinite(score):
            return _failed(f"evaluator returned score {score!r}, which is not a finite number", evaluator)
        if not 0.0 <= score <= 100.0:
            return _failed(f"evaluator returned score {score} outside [0, 100]", evaluator)
    if data["status"] == EvalStatus.FAILED.value and not data.get("failure_reason"):
        data["failure_reason"] = "evaluator reported failure without a reason"
    try:
        return EvalOutcome.model_validate(data)
    except ValueError as e:
        return _failed(f"evaluator returned an invalid outcome: {e}", evaluator)


def _failed(reason: str, evaluator: str) -> EvalOutcome:
    return EvalOutcome(status=EvalStatus.FAILED, failure_reason=reason, evaluator=evaluator)


# --- trivial ------------------------------------------------------------------------------------
#: ``json.dumps(..., sort_keys=True)`` without building a new encoder per call (same output)
_SORTED_JSON = json.JSONEncoder(sort_keys=True).encode


def trivial_score(params: dict[str, float], seed: int) -> float:
    """Deterministic score in [0, 100] (2 decimals) from a hash of (params, seed)."""
    blob = _SORTED_JSON({"params": params, "seed": seed}).encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:8], "big") % 10001 / 100.0


@dataclass(frozen=True)
class TrivialEvaluator:
    sleep_s: float = 0.0
    name: str = "trivial"

    def __call__(self, ctx: EvalContext) -> EvalOutcome:
        if self.sleep_s > 0:
            time.sleep(self.sleep_s)
        return EvalOutcome(
            status=EvalStatus.OK,
            score=trivial_score(ctx.request.params, ctx.request.seed),
            evaluator=self.name,
        )


# --- pybullet -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class PyBulletEvaluator:
    """``worker.sim.evaluate(request, obj, mesh_file)``; the object comes with the job or from the
    built-in catalogue (``shared.catalogue``) by name."""

    name: str = "pybullet"

    def __call__(self, ctx: EvalContext) -> EvalOutcome:
        from worker import sim  # lazy: pybullet is loaded in the slot process only

        evaluate = getattr(sim, "evaluate", None)
        if evaluate is None:
            raise EvaluationError("worker.sim.evaluate is not available in this installation")
        obj = ctx.obj if ctx.obj is not None else _catalogue_object(ctx.request.object_name)
        mesh = ctx.mesh_file if ctx.mesh_file is not None else _catalogue_mesh(ctx.request.object_name)
        return evaluate(ctx.request, obj, mesh)


def _catalogue_mesh(name: str) -> Path:
    """A built-in object's mesh generated locally (the job named no asset to fetch)."""
    try:
        catalogue = importlib.import_module("shared.catalogue")
    except ImportError as e:
        raise EvaluationError(
            f"object {name!r}: the job names no mesh asset (object_hash) and the built-in catalogue "
            "is not installed, so the simulator has no geometry"
        ) from e
    from worker.assets import default_cache_dir

    return Path(catalogue.write_mesh(name, default_cache_dir().parent / "catalogue"))


def _catalogue_object(name: str) -> ObjectSpec:
    try:
        catalogue = importlib.import_module("shared.catalogue")
    except ImportError as e:
        raise EvaluationError(
            f"the job carries no ObjectSpec for {name!r} and the built-in catalogue is not installed"
        ) from e
    get = getattr(catalogue, "get", None) or getattr(catalogue, "get_object", None)
    if get is None:
        raise EvaluationError("shared.catalogue has no get(name) function")
    return get(name)


# --- command ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CommandEvaluator:
    """An external program: job JSON on stdin, score JSON on stdout, killed at the time limit."""

    argv: tuple[str, ...]
    name: str = "command"

    def __call__(self, ctx: EvalContext) -> EvalOutcome:
        t0 = time.monotonic()
        try:
            proc = subprocess.run(
                list(self.argv),
                input=json.dumps(ctx.to_command_input()).encode(),
                capture_output=True,
                timeout=ctx.time_limit_s,
                check=False,
            )
        except subprocess.TimeoutExpired:
            return EvalOutcome(
                status=EvalStatus.TIMEOUT,
                failure_reason=f"command ran past the {ctx.time_limit_s:g} s time limit and was killed",
                wall_s=time.monotonic() - t0,
                evaluator=self.name,
            )
        except OSError as e:
            return _failed(f"could not run command {self.argv[0]!r}: {e}", self.name)
        wall = time.monotonic() - t0
        if proc.returncode != 0:
            tail = proc.stderr.decode("utf-8", "replace").strip()[-500:]
            return _failed(f"command exited with code {proc.returncode}: {tail}", self.name)
        text = proc.stdout.decode("utf-8", "replace").strip()
        try:
            value = json.loads(text.splitlines()[-1]) if text else None
        except json.JSONDecodeError:
            return _failed(f"command printed no JSON score on its last stdout line: {text[-200:]!r}", self.name)
        if value is None:
            return _failed("command printed nothing on stdout; expected a score such as {\"score\": 87.5}", self.name)
        out = coerce_outcome(value, self.name)
        return out if out.wall_s else out.model_copy(update={"wall_s": wall})


# --- python entry point -----------------------------------------------------------------------
@dataclass(frozen=True)
class PythonEvaluator:
    """``module:function`` called as ``function(ctx)``."""

    target: str
    func: Callable[[EvalContext], Any]
    name: str = "python"

    def __call__(self, ctx: EvalContext) -> EvalOutcome:
        return coerce_outcome(self.func(ctx), f"python:{self.target}")


def load_evaluator(spec: str) -> Evaluator:
    """The evaluator named by ``spec`` (see the module docstring); :class:`ConfigError` if bad."""
    spec = spec.strip()
    if spec == "pybullet":
        return PyBulletEvaluator()
    if spec == "trivial" or spec.startswith("trivial:"):
        arg = spec.partition(":")[2]
        try:
            sleep_s = float(arg) if arg else 0.0
        except ValueError:
            raise ConfigError(f"evaluator {spec!r}: 'trivial:SLEEP_S' needs a number of seconds") from None
        if not (math.isfinite(sleep_s) and sleep_s >= 0):
            raise ConfigError(f"evaluator {spec!r}: sleep must be >= 0 seconds")
        return TrivialEvaluator(sleep_s)
    if spec.startswith("command:"):
        cmd = spec[len("command:") :].strip()
        try:
            argv = tuple(shlex.split(cmd))
        except ValueError as e:
            raise ConfigError(f"evaluator {spec!r}: cannot split the command: {e}") from None
        if not argv:
            raise ConfigError("evaluator 'command:' needs a command, e.g. command:'python3 my_grasp.py'")
        return CommandEvaluator(argv)
    if spec.startswith("python:"):
        target = spec[len("python:") :]
        mod_name, _, func_name = target.partition(":")
        if not mod_name or not func_name:
            raise ConfigError(f"evaluator {spec!r}: write it as python:package.module:function")
        try:
            mod = importlib.import_module(mod_name)
        except ImportError as e:
            raise ConfigError(f"evaluator {spec!r}: cannot import {mod_name!r}: {e}") from e
        func = getattr(mod, func_name, None)
        if not callable(func):
            raise ConfigError(f"evaluator {spec!r}: {mod_name} has no callable {func_name!r}")
        return PythonEvaluator(target, func)
    raise ConfigError(
        f"unknown evaluator {spec!r}; use pybullet, command:CMD, python:module:function or trivial[:SLEEP_S]"
    )


@functools.lru_cache(maxsize=64)
def _fingerprint(settings: SimSettings) -> str:
    return settings.fingerprint()


def run_evaluation(evaluator: Evaluator, ctx: EvalContext) -> EvalOutcome:
    """Run ``evaluator`` on ``ctx``: exceptions become FAILED outcomes; wall/cpu time and the
    settings fingerprint are filled in when the evaluator left them out."""
    t0, c0 = time.monotonic(), time.process_time()
    name = getattr(evaluator, "name", "python")
    try:
        out = evaluator(ctx)
        if not isinstance(out, EvalOutcome):
            out = coerce_outcome(out, name)
    except Exception as e:  # a failed evaluation is data
        out = _failed(f"{type(e).__name__}: {e}", name)
    update: dict[str, Any] = {}
    if not out.wall_s:
        update["wall_s"] = time.monotonic() - t0
    if not out.cpu_s:
        update["cpu_s"] = time.process_time() - c0
    if out.settings_fingerprint is None:
        update["settings_fingerprint"] = _fingerprint(ctx.request.settings)
    return out.model_copy(update=update) if update else out
