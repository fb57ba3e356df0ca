"""A small, real memory file for the report tests, written through :class:`MemoryStore`.

One campaign in the coordinator's layout (config ``{"campaign": {...}, "text", "format"}``, run ids
``<cid>/r000``...): two known objects optimised first (condition ``none``, with reduced bounds in
procedural memory), two target objects x conditions ``none`` and ``bounds`` x 3 runs, budget
3 initial + 3 infill + 2 final evaluations. Scores are seeded; ``bounds`` runs score higher on
average. Some search iterations fail once and are re-dispatched (attempt 1), so the report must
count each iteration once.
"""

from __future__ import annotations

import hashlib

import numpy as np

from memory import (
    CampaignRecord,
    EvalPhase,
    EvaluationRecord,
    MemoryStore,
    ReducedBoundsRecord,
    RunRecord,
    RunResultRecord,
)
from shared.evaluation import AttemptOutcome, AttemptStatus, EvalOutcome, EvalStatus, SimSettings
from shared.space import DEFAULT_SPACE

TARGETS = ("tgt_a", "tgt_b")
KNOWN = ("src_a", "src_b")
SOURCE = {"tgt_a": "src_a", "tgt_b": "src_b"}
BUDGET = {"n_init": 3, "n_infill": 3, "n_final": 2}
ATTEMPTS = 4


def reduced(src: str) -> dict[str, tuple[float, float]]:
    """Reduced bounds of a source object: p2, p3 and p7 tightened (as in the paper's Table II)."""
    b = dict(DEFAULT_SPACE.bounds())
    shift = float(sum(map(ord, src)) % 5)
    b["p2"] = (8.0 + shift, 15.0)
    b["p3"] = (46.0, 92.0 - shift)
    b["p7"] = (100.0, 220.0 + 10 * shift)
    return b


def _outcome(score: float) -> EvalOutcome:
    k = int(round(score / 100 * ATTEMPTS))
    atts = [AttemptOutcome(index=i, status=AttemptStatus.DELIVERED if i < k else AttemptStatus.MISSED,
                           reason=None if i < k else "closed on nothing") for i in range(ATTEMPTS)]
    return EvalOutcome(status=EvalStatus.OK, score=float(score), attempts=atts, cpu_s=1.0, wall_s=1.2,
                       settings_fingerprint=SimSettings(attempts=ATTEMPTS).fingerprint())


def _score(rng: np.random.Generator, mean: float, sd: float) -> float:
    """A score on the 0..100 grid of 0.5/ATTEMPTS steps, as the simulator gives (drops count 0.5)."""
    step = 100.0 / (2 * ATTEMPTS)
    return float(np.clip(np.round(rng.normal(mean, sd) / step) * step, 0.0, 100.0))


def _run(store: MemoryStore, rng: np.random.Generator, cid: str, run_id: str, obj: str, cond: str,
         seed: int, base: float, *, similar: str | None = None, finish: bool = True,
         n_search: int | None = None, budget: dict[str, int] = BUDGET) -> None:
    bounds = reduced(similar) if similar else None
    store.put_run(RunRecord(run_id=run_id, campaign_id=cid, object_name=obj, condition=cond, seed=seed,
                            status="running", bounds=bounds, similar_object=similar,
                            similar_distance=0.125 if similar else None))
    space = DEFAULT_SPACE.with_bounds(bounds) if bounds else DEFAULT_SPACE
    n_s = budget["n_init"] + budget["n_infill"] if n_search is None else n_search
    slope = 30.0 / max(1, n_s)
    best, best_p = -1.0, None
    for i in range(n_s):
        phase = EvalPhase.INITIAL if i < budget["n_init"] else EvalPhase.INFILL
        p = space.array_to_point(space.from_unit(rng.random((1, space.dim)))[0])
        attempt = 0
        if i % 4 == 2:  # a lost worker: attempt 0 failed, attempt 1 got the score
            store.record_evaluation(EvaluationRecord(
                campaign_id=cid, run_id=run_id, object_name=obj, condition=cond, phase=phase, iteration=i,
                attempt_id=0, params=p, seed=seed * 100 + i,
                outcome=EvalOutcome(status=EvalStatus.FAILED, failure_reason="worker lost")))
            attempt = 1
        s = _score(rng, base + slope * i, 12.0)
        store.record_evaluation(EvaluationRecord(
            campaign_id=cid, run_id=run_id, object_name=obj, condition=cond, phase=phase, iteration=i,
            attempt_id=attempt, params=p, outcome=_outcome(s), seed=seed * 100 + i,
            sim_settings=SimSettings(attempts=ATTEMPTS), worker_id="w1"), run_state={"iteration": i})
        if s > best:
            best, best_p = s, p
    if not finish:
        return
    finals = []
    for k in range(budget["n_final"]):
        s = _score(rng, base + 15.0, 8.0)
        finals.append(s)
        store.record_evaluation(EvaluationRecord(
            campaign_id=cid, run_id=run_id, object_name=obj, condition=cond, phase=EvalPhase.FINAL,
            iteration=n_s + k, params=best_p, outcome=_outcome(s), seed=seed * 100 + n_s + k, worker_id="w2"))
    store.put_run_result(RunResultRecord(run_id=run_id, campaign_id=cid, object_name=obj, condition=cond,
                                         best_params=best_p, final_scores=finals,
                                         final_mean=float(np.mean(finals)), n_search=n_s))
    store.set_run_status(run_id, "done")


def fill_campaign(store: MemoryStore, cid: str = "tiny-0a1b2c", name: str = "tiny", seed: int = 7,
                  runs: int = 3, unfinished: tuple[int, ...] = (), source: dict[str, str] | None = None,
                  budget: dict[str, int] | None = None, difficulty: dict[str, float] | None = None,
                  gain: float = 12.0, not_started: int = 0) -> list[str]:
    """Write one campaign; ``unfinished``: indices of target runs left running without finals
    (the first of them stopped in the infill phase). ``source``: target -> known object
    (default :data:`SOURCE`); ``difficulty``: target -> base score (default 45 / 60);
    ``gain``: extra base score of ``bounds`` runs; ``not_started``: the last k target runs are
    not written at all (the coordinator stores a run when it starts). Returns the run ids
    written, in order."""
    rng = np.random.default_rng(seed)
    source = dict(SOURCE if source is None else source)
    budget = dict(BUDGET if budget is None else budget)
    targets, known = list(source), sorted(set(source.values()))
    cfg = {"name": name, "known": known, "objects": targets, "runs": runs, "known_runs": 1,
           "conditions": ["none", "bounds"], "source": source, "sources_first": True,
           "budget": budget, "attempts": ATTEMPTS, "seed": seed}
    store.put_campaign(CampaignRecord(campaign_id=cid, name=name, status="done" if not unfinished else "running",
                                      config={"campaign": cfg, "text": "(synthetic)", "format": "yaml"}))
    ids: list[str] = []

    def rid() -> str:
        ids.append(f"{cid}/r{len(ids):03d}")
        return ids[-1]

    n_s = budget["n_init"] + budget["n_infill"]
    for src in known:
        run_id = rid()
        _run(store, rng, cid, run_id, src, "none", seed=len(ids), base=50.0, budget=budget)
        store.put_reduced_bounds(ReducedBoundsRecord(
            object_name=src, bounds=reduced(src), source_bounds=DEFAULT_SPACE.bounds(), source_runs=[run_id],
            n_total=n_s, n_best=int(0.35 * n_s), code_version="synthetic"))
    t = 0
    n_targets = len(targets) * 2 * runs
    for k, obj in enumerate(targets):
        for cond in ("none", "bounds"):
            for _ in range(runs):
                if t >= n_targets - not_started:
                    return ids
                base = (difficulty or {}).get(obj, 45.0 if k % 2 == 0 else 60.0) + (gain if cond == "bounds" else 0.0)
                stop = t in unfinished
                _run(store, rng, cid, rid(), obj, cond, seed=len(ids), base=base, budget=budget,
                     similar=source[obj] if cond == "bounds" else None, finish=not stop,
                     n_search=4 if stop and t == unfinished[0] else None)
                t += 1
    return ids


def make_db(path, **kw) -> list[str]:  # noqa: ANN001 - a Path
    with MemoryStore.open(path) as m:
        return fill_campaign(m, **kw)


def sha256(path) -> str:  # noqa: ANN001
    return hashlib.sha256(path.read_bytes()).hexdigest()
