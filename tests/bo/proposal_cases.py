"""Fixed-seed BO runs whose every proposal is recorded, to hold engine speed-ups to bit identity.

``python -m tests.bo.proposal_cases record`` (from the repository root) writes
``tests/bo/data/recorded_proposals/PLATFORM.json``: for each case below, every proposal's
raw-unit floats (as ``float.hex``, exact) and the run's final state. PLATFORM is the numeric
platform (``numeric_platform()`` of ``benchmarks/sim_perf_identity.py``: numpy's SIMD level and
BLAS kernels), because the last bits of a GP fit differ between them. The files in the
repository were recorded with the engine of main at commit 04a8332 (before the proposal
speed-ups of issue 18, item 2; on a new platform: ``git worktree add /tmp/ref 04a8332``, copy
this file into it and run it there), so ``tests/bo/test_proposal_identity.py`` checks that
today's engine proposes the very same floats. Re-record only for a change that is *meant* to
alter proposals (and say so in docs/bo.md, with its paired ``bo_quality.py`` comparison).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from coordinator.bo import BOConfig, BORun
from shared.space import DEFAULT_SPACE, SearchSpace

RECORDINGS = Path(__file__).resolve().parent / "data" / "recorded_proposals"


def numeric_platform() -> str:
    """The numeric platform the recordings are keyed by (the simulator identity fixtures' key)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    try:
        from sim_perf_identity import numeric_platform as key
    finally:
        sys.path.pop(0)
    return key()


DATA = RECORDINGS / f"{numeric_platform()}.json"
SPACE4 = SearchSpace.from_bounds({"a": (-1.0, 1.0), "b": (0.0, 10.0), "c": (5.0, 6.0), "d": (0.0, 1.0)})
INFILL_V2 = {"cma_restart_only_best": False, "cma_max_resampling": 5, "cma_tol_fun": 0.01}

# name -> (space, config overrides, seed, batch size of infill asks, score kind)
CASES: dict[str, tuple[SearchSpace, dict[str, Any], int, int, str]] = {
    "default": (DEFAULT_SPACE, dict(n_init=10, n_infill=8, n_final=2), 0, 1, "bump"),
    "default_n30": (DEFAULT_SPACE, dict(n_init=30, n_infill=3, n_final=1), 1, 1, "bump"),
    "batch3": (DEFAULT_SPACE, dict(n_init=10, n_infill=7, n_final=1), 2, 3, "bump"),
    "ei": (DEFAULT_SPACE, dict(n_init=10, n_infill=5, n_final=1, infill_criterion="ei"), 3, 1, "bump"),
    "latent_mlrmbo": (
        SPACE4, dict(n_init=8, n_infill=5, n_final=1, eqi_sd="latent", eqi_variant="mlrmbo"), 4, 1, "bump"
    ),
    "ml_infill_v2": (DEFAULT_SPACE, dict(n_init=10, n_infill=4, n_final=1, gp_fit="ml", **INFILL_V2), 5, 1, "bump"),
    "snap_norestart": (
        SPACE4, dict(n_init=6, n_infill=5, n_final=1, cma_snap_bounds=0.2, cma_ipop_restarts=0,
                     cma_random_starts=2, gp_warm_start=False), 6, 2, "bump"
    ),
    "flat": (SPACE4, dict(n_init=5, n_infill=3, n_final=1), 7, 1, "flat"),
    "sklearn": (SPACE4, dict(n_init=6, n_infill=3, n_final=1, kernel="sklearn_ard_matern"), 8, 1, "bump"),
}


def _score(space: SearchSpace, params: dict[str, float], iteration: int, kind: str) -> float:
    if kind == "flat":
        return 0.0
    u = space.to_unit(np.array([params[n] for n in space.names]))
    p = 0.05 + 0.9 * np.exp(-5.0 * np.sum((u[:3] - np.array([0.3, 0.7, 0.4])[: min(3, u.size)]) ** 2))
    return 100.0 * np.random.default_rng(1000 + iteration).binomial(15, p) / 15.0


def run_case(name: str) -> dict[str, Any]:
    """Run case ``name`` to the end: ``{"proposals": [[iteration, [hex floats]]...], "state": ...}``."""
    space, overrides, seed, batch, kind = CASES[name]
    run = BORun(space, BOConfig(**overrides), seed=seed)
    out: list[list[Any]] = []
    while not run.done:
        props = run.ask(batch if run.phase.value == "infill" else 1)
        if not props:
            raise RuntimeError(f"case {name}: ask returned nothing with nothing pending")
        for p in props:
            out.append([p.iteration, [float(p.params[n]).hex() for n in space.names]])
        for p in props:
            run.tell(p.iteration, _score(space, p.params, p.iteration, kind))
    return {"proposals": out, "state": json.loads(json.dumps(run.to_state()))}


def record(path: Path = DATA) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {name: run_case(name) for name in CASES}
    path.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    print(f"wrote {len(doc)} cases, {sum(len(c['proposals']) for c in doc.values())} proposals to {path}")


if __name__ == "__main__":
    if sys.argv[1:] != ["record"]:
        raise SystemExit("usage: python -m tests.bo.proposal_cases record")
    record()
