"""One evaluation: a fresh world, a settled heap, ``settings.attempts`` grasp attempts, a score.

:func:`evaluate` is the simulator's entry point (docs/architecture.md). It is deterministic in
(object mesh bytes + spec, params, seed, settings): every run builds a fresh PyBullet world and
draws every random choice (drop poses, depth noise, shakes) from ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from shared.cell import check_fits_cell
from shared.errors import EvaluationError, SearchSpaceError, UnknownObjectError
from shared.evaluation import AttemptOutcome, AttemptStatus, EvalOutcome, EvalRequest, EvalStatus, SimSettings
from shared.objects import ObjectSpec
from worker.sim.assets import prepare_assets
from worker.sim.grasp import execute_grasp
from worker.sim.pipeline import Detection, GraspParams, detect, detect_v3, detect_v4
from worker.sim.world import BinWorld, PhysicsBlowUp, TimeLimitReached

log = logging.getLogger(__name__)

#: Bumped whenever a change to the world, physics or pipeline shifts scores. It is stored with
#: every result (episodic ``evaluator`` column), so results of two simulator versions are never
#: mistaken for one another (scores of different versions must not be mixed).
#: the default version (``SimSettings.sim_version``); a request's settings pick the code path
SIM_VERSION: int = SimSettings.model_fields["sim_version"].default


#: version 5: a candidate within this distance (mm) of a grasp that failed since the heap last
#: changed (a delivery, a drop or a shake) is not tried again; when every candidate is one, the
#: bin is shaken (a failed close that moved nothing would otherwise repeat attempt after attempt)
FAILED_GRASP_RADIUS_MM = 15.0
#: version 5: how many failed grasp places the cell remembers
FAILED_GRASP_MEMORY = 6

#: each simulator version's grasp-detection pipeline
PIPELINES = {2: detect, 3: detect_v3, 4: detect_v4, 5: detect_v4}


def evaluator_name(settings: SimSettings) -> str:
    """What an outcome of ``settings`` says computed it: ``pybullet/sim-v<settings.sim_version>``."""
    return f"pybullet/sim-v{settings.sim_version}"


@dataclass
class AttemptRecord:
    """An attempt's outcome plus what the pipeline saw (for ``farm sim show`` and debugging)."""

    outcome: AttemptOutcome
    detection: Detection | None


class BinPickingSim:
    """A heap of one object in a fresh world, ready for attempts. Use as a context manager.

    ``deadline``: ``time.monotonic()`` value past which any physics step raises the internal
    time-limit signal; :func:`evaluate` turns that into a TIMEOUT outcome.
    """

    def __init__(self, obj: ObjectSpec, mesh_file: Path, settings: SimSettings, seed: int,
                 deadline: float | None = None) -> None:
        self.settings = settings
        self._failed: deque[tuple[float, float]] = deque(maxlen=FAILED_GRASP_MEMORY)
        self.assets = prepare_assets(Path(mesh_file), settings.max_convex_pieces,
                                     hull_vertex_budget=settings.hull_vertex_budget)
        check_fits_cell(obj.name, self.assets.extents_m)
        dl = deadline if deadline is not None else time.monotonic() + settings.time_limit_s
        self.world = BinWorld.create(obj, self.assets, settings, seed, dl)
        try:
            self.world.build_heap()
        except BaseException:  # time limit / blow-up while settling: free the physics server
            self.world.close()
            raise

    def __enter__(self) -> BinPickingSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.world.close()

    def _failed_here(self, cand) -> bool:
        """Version 5: does ``cand`` lie where a grasp failed since the heap last changed?"""
        return any(math.hypot(cand.x_mm - x, cand.y_mm - y) < FAILED_GRASP_RADIUS_MM for x, y in self._failed)

    def attempt(self, index: int, params: GraspParams) -> AttemptRecord:
        """One grasp attempt: image -> pipeline -> grasp -> bookkeeping (refill, shake).

        Policies (docs/simulator.md): a delivered object is carried into the deposit box and
        then dropped back into the bin (constant heap size); a dropped object is dropped back
        too if it fell outside the bin; "no candidate" shakes the bin; a physics blow-up fails
        the attempt with its reason and every broken object is dropped back in.
        """
        w = self.world
        t0 = time.perf_counter()
        s0 = w.clock.steps
        det: Detection | None = None

        def done(status: AttemptStatus, reason: str) -> AttemptRecord:
            sim_t = (w.clock.steps - s0) * self.settings.dt
            return AttemptRecord(
                AttemptOutcome(index=index, status=status, reason=reason, sim_time_s=sim_t,
                               wall_s=time.perf_counter() - t0),
                det,
            )

        try:
            w.check_sanity()
            v3 = self.settings.sim_version >= 3
            det = PIPELINES[self.settings.sim_version](w.render_height_mm(), w.geometry, params)  # type: ignore[arg-type]
            cand = det.best
            if cand is None:
                why = "no peak in the search radius" if not det.rejected else f"{len(det.rejected)} peaks rejected ({det.rejected[0][2]})"
                w.shake()
                self._failed.clear()
                return done(AttemptStatus.NO_CANDIDATE, why)
            v5 = self.settings.sim_version >= 5
            candidates = [c for c in det.candidates if not self._failed_here(c)] if v5 else list(det.candidates)
            if not candidates:
                w.shake()
                self._failed.clear()
                return done(AttemptStatus.NO_CANDIDATE, f"every candidate ({len(det.candidates)}) lies where a grasp "
                            "just failed: bin shaken")
            if v3:
                res = execute_grasp(w, candidates, params.grip_force_n, w.friction_with_fingers(),
                                    pivot=self.settings.sim_version >= 4, force_squeeze=v5)
            else:
                res = w.execute_grasp(cand, params.grip_force_n)
            if v5 and res.status == "missed":
                self._failed.extend(res.failed_at_mm)
            elif v5:
                self._failed.clear()
            if res.status == "delivered" and res.body is not None:
                w.release_to_deposit(res.body)  # counted; then it goes back as the refill below
            w.park()
            w.check_sanity()
            w.refill_outside()
            w.settle(max_time=self.settings.resettle_max_s, min_time=0.1, wake=True)
            status = {"delivered": AttemptStatus.DELIVERED, "dropped": AttemptStatus.DROPPED,
                      "missed": AttemptStatus.MISSED}[res.status]
            return done(status, res.reason)
        except PhysicsBlowUp as e:
            fixed = w.reset_escaped()
            w.park()
            try:
                w.refill_outside(len(fixed))
                w.settle(max_time=0.8, wake=True)
            except PhysicsBlowUp as e2:  # still broken: the next attempt reports it again
                log.warning("physics still broken after a reset: %s", e2)
            log.info("attempt %d: physics blow-up: %s (reset objects %s)", index, e, fixed)
            return done(AttemptStatus.PHYSICS_ERROR, f"physics blow-up: {e}")


def evaluate(request: EvalRequest, obj: ObjectSpec, mesh_file: Path) -> EvalOutcome:
    """Evaluate ``request.params`` on a heap of ``obj`` (mesh at ``mesh_file``, metres).

    Raises (before any simulation) :class:`SearchSpaceError` for missing/unknown/out-of-bounds
    parameters, :class:`UnknownObjectError` when the request names another object,
    :class:`MeshError` for an unusable mesh. Returns an OK outcome with the score and every
    attempt, or a TIMEOUT outcome (no score) past ``settings.time_limit_s`` of wall time.
    """
    params = GraspParams.from_point(request.params)
    if request.object_name != obj.name:
        raise UnknownObjectError(
            f"the request is for object {request.object_name!r} but the spec given is {obj.name!r}"
        )
    settings = request.settings
    fp = settings.fingerprint()
    evaluator = evaluator_name(settings)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    deadline = time.monotonic() + settings.time_limit_s
    attempts: list[AttemptOutcome] = []

    def timing() -> dict[str, float]:
        return {"cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0}

    try:
        sim = BinPickingSim(obj, mesh_file, settings, request.seed, deadline)
    except TimeLimitReached:
        return EvalOutcome(status=EvalStatus.TIMEOUT, failure_reason=f"time limit of {settings.time_limit_s} s "
                           "reached while settling the heap", settings_fingerprint=fp, evaluator=evaluator, **timing())
    except PhysicsBlowUp as e:
        return EvalOutcome(status=EvalStatus.FAILED, failure_reason=f"the heap blew up while settling: {e}",
                           settings_fingerprint=fp, evaluator=evaluator, **timing())
    with sim:
        try:
            for i in range(settings.attempts):
                attempts.append(sim.attempt(i, params).outcome)
        except TimeLimitReached:
            return EvalOutcome(
                status=EvalStatus.TIMEOUT, attempts=attempts, settings_fingerprint=fp, evaluator=evaluator,
                failure_reason=f"time limit of {settings.time_limit_s} s reached after {len(attempts)} of "
                f"{settings.attempts} attempts", **timing())
    return EvalOutcome.from_attempts(attempts, settings_fingerprint=fp, evaluator=evaluator, **timing())


__all__ = ["BinPickingSim", "evaluate", "EvaluationError", "SearchSpaceError"]
