"""A synthetic but realistic memory for tests and docs: campaigns, runs, episodic rows.

The source object's good region is known: the score peaks at p1 = 0.8 and p2 = 0.2 of their
default ranges (unit scale); the other seven parameters do not matter.
"""

from __future__ import annotations

import hashlib

import numpy as np

from memory import (
    CampaignRecord,
    EvalPhase,
    EvaluationRecord,
    FeatureRecord,
    MemoryStore,
    ObjectRecord,
    RunRecord,
    RunResultRecord,
)
from shared.evaluation import AttemptOutcome, AttemptStatus, EvalOutcome, EvalStatus, SimSettings
from shared.objects import ObjectRole, ObjectSpec
from shared.space import DEFAULT_SPACE

GOOD = {"p1": 0.8, "p2": 0.2}  # unit-scale optimum of the synthetic source object
MESH = b"o synthetic\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"


def score_of(u: np.ndarray) -> np.ndarray:
    """``u: (N, 9)`` unit points -> ``(N,)`` synthetic success in [0, 100]."""
    d2 = ((u[:, 0] - GOOD["p1"]) / 0.25) ** 2 + ((u[:, 1] - GOOD["p2"]) / 0.25) ** 2
    return 100.0 * np.exp(-d2)


def outcome(score: float, attempts: int = 4) -> EvalOutcome:
    """An OK outcome whose attempts average to about ``score``."""
    k = int(round(score / 100 * attempts))
    atts = [AttemptOutcome(index=i, status=AttemptStatus.DELIVERED if i < k else AttemptStatus.MISSED,
                           reason=None if i < k else "closed on nothing") for i in range(attempts)]
    return EvalOutcome(status=EvalStatus.OK, score=float(score), attempts=atts, cpu_s=1.5, wall_s=2.0,
                       settings_fingerprint=SimSettings(attempts=attempts).fingerprint())


def add_object(store: MemoryStore, name: str, family: str = "elbow", feature: list[float] | None = None) -> None:
    mesh = MESH + name.encode()
    spec = ObjectSpec(name=name, role=ObjectRole.KNOWN, family=family, mass_kg=0.2, friction=0.8,
                      mesh_sha256=hashlib.sha256(mesh).hexdigest())
    store.put_object(ObjectRecord(spec=spec, extents=(0.1, 0.05, 0.03),
                                  point_cloud=[(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)]), mesh_bytes=mesh)
    store.put_feature(FeatureRecord(object_name=name, descriptor="pointnet", model_version="test",
                                    feature=feature or [0.1] * 8))


def fill(store: MemoryStore, *, object_name: str = "src", campaign_id: str = "C1",
         conditions: tuple[str, ...] = ("default", "reduced"), n_runs: int = 3,
         n_search: int = 30, n_final: int = 5, seed: int = 0, fail_every: int = 0) -> dict[str, list[str]]:
    """Fill ``store`` with one campaign of ``n_runs`` runs per condition on ``object_name``.

    Search points are uniform in the default space (unit cube); finals repeat the run's best.
    ``fail_every`` > 0 makes every k-th search evaluation a failure. Returns run ids by condition.
    """
    rng = np.random.default_rng(seed)
    store.put_campaign(CampaignRecord(campaign_id=campaign_id, name=f"synthetic {campaign_id}",
                                      status="done", config={"objects": [object_name], "runs": n_runs}))
    ids: dict[str, list[str]] = {}
    for cond in conditions:
        for r in range(n_runs):
            run_id = f"{campaign_id}/{object_name}/{cond}/{r}"
            ids.setdefault(cond, []).append(run_id)
            store.put_run(RunRecord(run_id=run_id, campaign_id=campaign_id, object_name=object_name,
                                    condition=cond, seed=r, status="running",
                                    bounds=DEFAULT_SPACE.bounds()))
            u = rng.random((n_search, DEFAULT_SPACE.dim))
            y = score_of(u)
            raw = DEFAULT_SPACE.from_unit(u)
            for i in range(n_search):
                phase = EvalPhase.INITIAL if i < 10 else EvalPhase.INFILL
                failed = fail_every and i % fail_every == fail_every - 1
                out = (EvalOutcome(status=EvalStatus.FAILED, failure_reason="physics blew up")
                       if failed else outcome(float(y[i])))
                rec = EvaluationRecord(campaign_id=campaign_id, run_id=run_id, object_name=object_name,
                                       condition=cond, phase=phase, iteration=i, attempt_id=0,
                                       params=DEFAULT_SPACE.array_to_point(raw[i]), outcome=out, seed=1000 + i,
                                       sim_settings=SimSettings(attempts=4), worker_id="w1")
                store.record_evaluation(rec, run_state={"iteration": i})
            best = int(np.argmax(y))
            finals = []
            for k in range(n_final):
                s = float(np.clip(y[best] + rng.normal(0, 5), 0, 100))
                finals.append(s)
                store.record_evaluation(EvaluationRecord(
                    campaign_id=campaign_id, run_id=run_id, object_name=object_name, condition=cond,
                    phase=EvalPhase.FINAL, iteration=n_search + k, params=DEFAULT_SPACE.array_to_point(raw[best]),
                    outcome=outcome(s), seed=2000 + k, worker_id="w2"))
            store.put_run_result(RunResultRecord(
                run_id=run_id, campaign_id=campaign_id, object_name=object_name, condition=cond,
                best_params=DEFAULT_SPACE.array_to_point(raw[best]), final_scores=finals,
                final_mean=float(np.mean(finals)), n_search=n_search))
            store.set_run_status(run_id, "done")
    return ids
