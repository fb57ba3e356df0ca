"""Fixed-seed BO runs whose every proposal is recorded, to hold the engine to bit identity.

``python -m tests.bo.proposal_cases record`` (from the repository root) writes
``tests/bo/data/recorded_proposals/vV/PLATFORM.json`` for the engine of state version V =
``STATE_VERSION`` (the current defaults): for each case below, every proposal's raw-unit floats
(as ``float.hex``, exact) and the run's final state. PLATFORM is the numeric platform
(``numeric_platform()`` of ``benchmarks/sim_perf_identity.py``: numpy's SIMD level and BLAS
kernels), because the last bits of a GP fit differ between them.

One folder per engine version. ``v4/`` was recorded with the engine of main at commit 04a8332
(before the proposal speed-ups of issue 18, item 2) on both platforms the project ran on; today's
engine must reproduce it exactly when run with the settings a version-4 state restores with
(``BORun``'s ``_ADDED_CONFIG``: :func:`engine_overrides`), so every speed-up since is held to
the floats of the code it replaced, and the state it ends in equals the recorded one read as
version 4 (:func:`as_version`). ``v5/`` is the cheaper infill search of issue 18 (a 7-generation
plateau, local IPOP restarts): recorded from this code with ``record`` on the platform at hand.
On a platform with no recording of some version, the test of that version checks that the run
equals another platform's recording, else skips with these commands (for ``v4``: ``git worktree
add /tmp/ref 04a8332``, copy this file into it and run ``record --engine 4`` there).
Re-record only for a change that is *meant* to alter proposals — and then raise
``STATE_VERSION`` and say so in docs/bo.md, with its paired ``bo_quality.py`` comparison.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from coordinator.bo import BOConfig, BORun
from coordinator.bo.run import _ADDED_CONFIG, STATE_VERSION
from shared.space import DEFAULT_SPACE, SearchSpace

RECORDINGS = Path(__file__).resolve().parent / "data" / "recorded_proposals"
ENGINES = (4, STATE_VERSION)  # engine (state) versions with recordings


def numeric_platform() -> str:
    """The numeric platform the recordings are keyed by (the simulator identity fixtures' key)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    try:
        from sim_perf_identity import numeric_platform as key
    finally:
        sys.path.pop(0)
    return key()


PLATFORM = numeric_platform()


def recording_path(engine: int = STATE_VERSION, platform: str = PLATFORM) -> Path:
    return RECORDINGS / f"v{engine}" / f"{platform}.json"


def engine_overrides(engine: int) -> dict[str, Any]:
    """The config values a state of version ``engine`` restores with (fields added since)."""
    out: dict[str, Any] = {}
    for added_in, old_values in _ADDED_CONFIG.items():
        if added_in > engine:
            out.update(old_values)
    return out


def as_version(state: dict[str, Any], engine: int) -> dict[str, Any]:
    """``state`` as a run of version ``engine`` would have written it: without the config fields
    added since (their values are the ones that version restores with) and with its number."""
    if engine == STATE_VERSION:
        return state
    added = engine_overrides(engine)
    config = dict(state["config"])
    for k, v in added.items():
        if config.get(k) != v:
            raise ValueError(f"config field {k} = {config.get(k)!r} is not version {engine}'s {v!r}")
        del config[k]
    return {**state, "version": engine, "config": config}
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


def run_case(name: str, engine: int = STATE_VERSION) -> dict[str, Any]:
    """Run case ``name`` to the end with the engine of state version ``engine`` (the current
    code with that version's settings): ``{"proposals": [[iteration, [hex floats]]...],
    "state": ...}``, the state as that version writes it."""
    space, overrides, seed, batch, kind = CASES[name]
    run = BORun(space, BOConfig(**{**engine_overrides(engine), **overrides}), seed=seed)
    out: list[list[Any]] = []
    while not run.done:
        props = run.ask(batch if run.phase.value == "infill" else 1)
        if not props:
            raise RuntimeError(f"case {name}: ask returned nothing with nothing pending")
        for p in props:
            out.append([p.iteration, [float(p.params[n]).hex() for n in space.names]])
        for p in props:
            run.tell(p.iteration, _score(space, p.params, p.iteration, kind))
    return {"proposals": out, "state": as_version(json.loads(json.dumps(run.to_state())), engine)}


def record(engine: int = STATE_VERSION) -> None:
    path = recording_path(engine)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {name: run_case(name, engine) for name in CASES}
    path.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    print(f"wrote {len(doc)} cases, {sum(len(c['proposals']) for c in doc.values())} proposals to {path}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if args == ["record"]:
        record()
    elif len(args) == 3 and args[:2] == ["record", "--engine"] and args[2].isdigit() and int(args[2]) in ENGINES:
        record(int(args[2]))
    else:
        raise SystemExit(f"usage: python -m tests.bo.proposal_cases record [--engine {{{','.join(map(str, ENGINES))}}}]")
