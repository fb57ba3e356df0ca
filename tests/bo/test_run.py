"""BORun: the ask/tell state machine, failure policies, bad input and bit-exact resume."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from coordinator.bo import BOConfig, BORun, Phase, Proposal
from coordinator.bo.config import ALLOWED_TRANSITIONS
from coordinator.bo.run import STATE_VERSION
from shared.errors import (
    BOError,
    ConfigError,
    InvalidTellError,
    RunAbortedError,
    RunFinishedError,
    SearchSpaceError,
)
from shared.space import DEFAULT_SPACE, SearchSpace

SPACE3 = SearchSpace.from_bounds({"a": (-1.0, 1.0), "b": (0.0, 10.0), "c": (5.0, 6.0)})
FAST = dict(n_init=4, n_infill=4, n_final=2, n_restarts=5, lhs_candidates=10, cma_screen_size=50)


def true_p(space: SearchSpace, params: dict[str, float]) -> float:
    """Success probability: a bump at 30 % of the range of the first 3 parameters."""
    u = space.to_unit(np.array([params[n] for n in space.names]))[:3]
    return float(0.05 + 0.9 * np.exp(-4.0 * np.sum((u - 0.3) ** 2)))


def score_of(space: SearchSpace, params: dict[str, float], iteration: int) -> float:
    """Noisy success %: 100·Binomial(15, p)/15, noise seeded by the iteration."""
    return 100.0 * np.random.default_rng(iteration).binomial(15, true_p(space, params)) / 15.0


# -- the whole protocol ----------------------------------------------------------------------
def test_default_run_end_to_end() -> None:
    """The paper's protocol in the default 9-D space: 10 + 20 + 5, numbering and phases."""
    run = BORun(DEFAULT_SPACE, BOConfig(), seed=7)
    seen: list[Proposal] = []
    phases = []
    while not run.done:
        props = run.ask()
        assert len(props) == 1
        p = props[0]
        seen.append(p)
        phases.append(run.phase)
        DEFAULT_SPACE.validate_point(p.params)  # raw units, inside the bounds
        run.tell(p.iteration, score_of(DEFAULT_SPACE, p.params, p.iteration))
    assert [p.iteration for p in seen] == list(range(35))
    assert [p.phase for p in seen] == [Phase.INITIAL] * 10 + [Phase.INFILL] * 20 + [Phase.FINAL] * 5
    assert run.phase is Phase.DONE
    res = run.result
    assert len(res.final_scores) == 5 and res.final_mean == pytest.approx(np.mean(res.final_scores))
    assert 0 <= res.best_iteration < 30
    assert all(p.params == res.best_params for p in seen[30:])  # final phase repeats one point
    assert res.best_params == seen[res.best_iteration].params
    assert len(run.observations) == 30  # finals kept apart from the search iterations
    rand = np.random.default_rng(0).random((30, 9))
    best_random = max(true_p(DEFAULT_SPACE, dict(zip(DEFAULT_SPACE.names, DEFAULT_SPACE.from_unit(u)))) for u in rand)
    assert true_p(DEFAULT_SPACE, res.best_params) > best_random  # beats the best of 30 random points


def test_batch_ask_uses_kriging_believer() -> None:
    run = BORun(SPACE3, BOConfig(**FAST), seed=1)
    first = run.ask(10)
    assert [p.iteration for p in first] == [0, 1, 2, 3]  # never crosses into infill unasked
    assert run.ask() == []  # wait for tells
    for p in first:  # noise-free scores: the fitted nugget is ~0, a fantasised point is "known"
        run.tell(p.iteration, 100.0 * true_p(SPACE3, p.params))
    assert run.phase is Phase.INFILL
    batch = run.ask(3)
    assert [p.iteration for p in batch] == [4, 5, 6]
    pts = np.array([[p.params[n] for n in SPACE3.names] for p in batch])
    assert np.min(np.abs(pts[:, None, :] - pts[None, :, :]).max(axis=2)[np.triu_indices(3, 1)]) > 1e-6
    more = run.ask(3)  # one infill slot left; the 3 pending ones are fantasised
    assert [p.iteration for p in more] == [7]
    assert [p.iteration for p in run.pending] == [4, 5, 6, 7]
    assert run.ask() == []


def test_phase_transitions_are_explicit() -> None:
    run = BORun(SPACE3, BOConfig(**FAST), seed=0)
    with pytest.raises(BOError, match="impossible phase transition initial -> done"):
        run._transition(Phase.DONE)
    assert Phase.DONE not in ALLOWED_TRANSITIONS[Phase.INITIAL]
    assert ALLOWED_TRANSITIONS[Phase.DONE] == frozenset()
    assert Phase.ABORTED.is_finished() and not Phase.FINAL.is_finished()


def test_no_infill_goes_straight_to_final() -> None:
    run = BORun(SPACE3, BOConfig(**{**FAST, "n_infill": 0}), seed=0)
    for p in run.ask(4):
        run.tell(p.iteration, 50.0 + p.iteration)
    assert run.phase is Phase.FINAL
    props = run.ask(5)
    assert [p.iteration for p in props] == [4, 5]


def test_seed_points_count_toward_the_initial_design() -> None:
    seeds = [{"a": 0.5, "b": 1.0, "c": 5.5}, {"a": -0.2, "b": 9.0, "c": 5.1}]
    run = BORun(SPACE3, BOConfig(**FAST), seed=3, seed_points=seeds)
    props = run.ask(4)
    assert [p.params for p in props[:2]] == seeds
    assert len(props) == 4
    with pytest.raises(ConfigError, match="at most n_init"):
        BORun(SPACE3, BOConfig(**FAST), seed=3, seed_points=seeds * 3)
    with pytest.raises(SearchSpaceError, match="outside its bounds"):
        BORun(SPACE3, BOConfig(**FAST), seed=3, seed_points=[{"a": 2.0, "b": 1.0, "c": 5.5}])
    with pytest.raises(SearchSpaceError, match="missing"):
        BORun(SPACE3, BOConfig(**FAST), seed=3, seed_points=[{"a": 0.0, "b": 1.0}])
    with pytest.raises(SearchSpaceError, match="unknown"):
        BORun(SPACE3, BOConfig(**FAST), seed=3, seed_points=[{"a": 0.0, "b": 1.0, "c": 5.5, "z": 1}])


# -- bad input -------------------------------------------------------------------------------
def test_bad_tells_raise_typed_errors() -> None:
    run = BORun(SPACE3, BOConfig(**FAST), seed=0)
    p = run.ask()[0]
    for bad in (float("nan"), float("inf")):
        with pytest.raises(InvalidTellError, match="tell_failure"):
            run.tell(p.iteration, bad)
    with pytest.raises(InvalidTellError, match="outside"):
        run.tell(p.iteration, 101.0)
    with pytest.raises(InvalidTellError, match="outside"):
        run.tell(p.iteration, -0.5)
    with pytest.raises(InvalidTellError, match="never asked"):
        run.tell(3, 50.0)
    with pytest.raises(InvalidTellError, match="must be a number"):
        run.tell(p.iteration, "x")  # type: ignore[arg-type]
    with pytest.raises(InvalidTellError, match="non-empty reason"):
        run.tell_failure(p.iteration, "")
    run.tell(p.iteration, 40.0)  # nothing was consumed by the bad tells
    with pytest.raises(InvalidTellError, match="already told"):
        run.tell(p.iteration, 40.0)
    with pytest.raises(BOError, match="positive int"):
        run.ask(0)
    with pytest.raises(BOError, match="result exists once"):
        _ = run.result


def test_bad_construction() -> None:
    with pytest.raises(SearchSpaceError):
        SearchSpace.from_bounds({"a": (1.0, 1.0)})
    with pytest.raises(ConfigError):
        BORun(SPACE3, BOConfig(), seed=-1)
    with pytest.raises(ConfigError, match="invalid BO config"):
        BOConfig.parse({"n_init": 1})
    with pytest.raises(ConfigError, match="invalid BO config"):
        BOConfig.parse({"kernel": "rbf"})
    with pytest.raises(ConfigError):
        BOConfig.parse({"unknown_field": 1})
    cfg = BOConfig.parse({"n_init": 5, "eqi_variant": "mlrmbo"})
    assert cfg.n_init == 5 and cfg.eqi_variant == "mlrmbo"
    with pytest.raises(Exception):
        cfg.n_init = 3  # type: ignore[misc]  # frozen


def test_after_done_everything_raises() -> None:
    run = BORun(SPACE3, BOConfig(**{**FAST, "n_infill": 0, "n_final": 1}), seed=0)
    for p in run.ask(4):
        run.tell(p.iteration, 10.0 * p.iteration)
    fin = run.ask()[0]
    run.tell(fin.iteration, 55.0)
    assert run.done and run.result.final_mean == 55.0
    assert run.result.best_params == run.observations[run.result.best_iteration]["params"]
    with pytest.raises(RunFinishedError):
        run.ask()
    with pytest.raises(RunFinishedError):
        run.tell(fin.iteration, 1.0)
    with pytest.raises(RunFinishedError):
        run.tell_failure(fin.iteration, "x")


# -- failure policies ------------------------------------------------------------------------
def test_repropose_policy() -> None:
    run = BORun(SPACE3, BOConfig(**FAST, failure_policy="repropose"), seed=0)
    props = run.ask(4)
    run.tell_failure(props[1].iteration, "simulation error")
    with pytest.raises(InvalidTellError, match="re-proposed"):
        run.tell(props[1].iteration, 10.0)
    again = run.ask(4)
    assert [p.iteration for p in again] == [1]
    assert again[0].params == props[1].params  # the same design point
    assert run.failures == [
        {"iteration": 1, "phase": "initial", "reason": "simulation error", "action": "repropose",
         "params": props[1].params}
    ]


def test_impute_worst_policy() -> None:
    run = BORun(SPACE3, BOConfig(**FAST, failure_policy="impute_worst"), seed=0)
    props = run.ask(4)
    run.tell(0, 30.0)
    run.tell(1, 60.0)
    run.tell_failure(2, "NaN score")
    run.tell(3, 90.0)
    assert run.phase is Phase.INFILL
    obs = {o["iteration"]: o for o in run.observations}
    assert obs[2]["score"] == 30.0 and obs[2]["imputed"] is True
    assert run.failures[0]["action"] == "impute_worst"
    assert props[2].params == obs[2]["params"]


def test_impute_worst_without_successes_uses_score_min() -> None:
    run = BORun(SPACE3, BOConfig(**FAST, failure_policy="impute_worst"), seed=0)
    p = run.ask()[0]
    run.tell_failure(p.iteration, "worker lost")
    assert run.observations[0]["score"] == 0.0


def test_abort_policy_and_max_failures() -> None:
    run = BORun(SPACE3, BOConfig(**FAST, failure_policy="abort"), seed=0)
    p = run.ask()[0]
    run.tell_failure(p.iteration, "simulation error")
    assert run.phase is Phase.ABORTED and run.done
    assert "simulation error" in (run.abort_reason or "")
    with pytest.raises(RunAbortedError, match="aborted"):
        _ = run.result
    with pytest.raises(RunFinishedError):
        run.ask()

    run = BORun(SPACE3, BOConfig(**FAST, failure_policy="repropose", max_failures=2), seed=0)
    for _ in range(2):
        q = run.ask()[0]
        run.tell_failure(q.iteration, "boom")
        assert run.phase is Phase.INITIAL
    q = run.ask()[0]
    run.tell_failure(q.iteration, "boom")
    assert run.phase is Phase.ABORTED and "max_failures" in (run.abort_reason or "")
    assert [f["action"] for f in run.failures] == ["repropose", "repropose", "abort_max_failures"]


# -- resume, bit for bit ---------------------------------------------------------------------
FAIL_ONCE = {1, 5, 8}  # first attempt fails: one initial, one infill, one final iteration


def _drive(run: BORun, trace: list[Any], snapshots: list[tuple[int, str]] | None, batch: int) -> None:
    """Deterministic driver: tell every pending proposal (failing FAIL_ONCE's first attempts),
    then ask. The trace records every proposal's exact floats."""
    while not run.done:
        for p in run.pending:
            if p.iteration in FAIL_ONCE and not any(f["iteration"] == p.iteration for f in run.failures):
                run.tell_failure(p.iteration, "simulated failure")
            else:
                run.tell(p.iteration, score_of(run.space, p.params, p.iteration))
            trace.append(("tell", p.iteration))
            if snapshots is not None:
                snapshots.append((len(trace), json.dumps(run.to_state())))
            if run.done:
                return
        props = run.ask(batch)
        trace.append(("ask", [(p.iteration, p.phase.value, tuple(p.params.items())) for p in props]))
        if snapshots is not None:
            snapshots.append((len(trace), json.dumps(run.to_state())))
        if not props and not run.pending:
            raise AssertionError("stuck: nothing pending and nothing proposed")


@pytest.mark.parametrize(
    ("policy", "kernel", "batch"),
    [("repropose", "matern32", 1), ("impute_worst", "matern32", 2), ("repropose", "sklearn_ard_matern", 1)],
)
def test_resume_after_any_number_of_tells_is_bit_exact(policy: str, kernel: str, batch: int) -> None:
    cfg = BOConfig(**FAST, failure_policy=policy, kernel=kernel, sklearn_restarts=0)
    ref = BORun(SPACE3, cfg, seed=11)
    trace: list[Any] = []
    snaps: list[tuple[int, str]] = []
    _drive(ref, trace, snaps, batch)
    assert ref.done and len(ref.failures) >= 2
    final_state = json.dumps(ref.to_state())
    phases_cut = set()
    for pos, snap in snaps:
        run = BORun.from_state(json.loads(snap))
        assert json.dumps(run.to_state()) == snap  # the state round-trips exactly
        phases_cut.add(run.phase)
        rest: list[Any] = []
        _drive(run, rest, None, batch)
        assert rest == trace[pos:], f"resumed run diverged after trace position {pos}"
        assert json.dumps(run.to_state()) == final_state
    assert {Phase.INITIAL, Phase.INFILL, Phase.FINAL, Phase.DONE} <= phases_cut


def test_state_is_plain_json_and_versioned() -> None:
    run = BORun(SPACE3, BOConfig(**FAST), seed=5)
    run.ask(2)
    state = run.to_state()
    doc = json.loads(json.dumps(state))
    assert doc == state
    assert isinstance(doc["rng"]["state"], str)  # 128-bit ints as hex strings
    with pytest.raises(BOError, match="version"):
        BORun.from_state({**doc, "version": 99})
    with pytest.raises(BOError, match="corrupt"):
        BORun.from_state({k: v for k, v in doc.items() if k != "design"})
    same = BORun.from_state(doc)
    assert same.pending == run.pending and same.phase is Phase.INITIAL


def test_same_seed_same_run_different_seed_different_design() -> None:
    a, b, c = (BORun(SPACE3, BOConfig(**FAST), seed=s) for s in (4, 4, 5))
    assert a.ask(4) == b.ask(4)
    assert a.to_state() == b.to_state()
    assert c.ask(4) != BORun(SPACE3, BOConfig(**FAST), seed=4).ask(4)


def test_final_choice_is_best_posterior_mean_with_seeded_ties() -> None:
    """Two identical evaluated points share the best posterior mean: the run's RNG breaks the tie."""
    twin = {"a": 0.1, "b": 3.0, "c": 5.3}
    chosen = set()
    for seed in range(8):
        run = BORun(SPACE3, BOConfig(**{**FAST, "n_infill": 0}), seed=seed, seed_points=[twin, twin])
        for p in run.ask(4):
            run.tell(p.iteration, 90.0 if p.iteration < 2 else 10.0)
        assert run.phase is Phase.FINAL
        finals = run.ask(2)
        assert all(p.params == twin for p in finals)
        for p in finals:
            run.tell(p.iteration, 80.0)
        chosen.add(run.result.best_iteration)
        again = BORun(SPACE3, BOConfig(**{**FAST, "n_infill": 0}), seed=seed, seed_points=[twin, twin])
        for p in again.ask(4):
            again.tell(p.iteration, 90.0 if p.iteration < 2 else 10.0)
        assert again.to_state()["final_iteration"] == run.result.best_iteration  # seeded, repeatable
    assert chosen == {0, 1}


@pytest.mark.parametrize("kernel", ["matern32", "sklearn_ard_matern"])
def test_constant_objective_still_explores_and_finishes(kernel: str) -> None:
    """All scores 0 (a hopeless object): the GP has no signal, the run still proposes distinct
    in-bounds points and finishes, instead of failing on a degenerate likelihood."""
    run = BORun(SPACE3, BOConfig(kernel=kernel, **FAST), seed=3)
    seen = []
    while not run.done:
        for p in run.ask():
            seen.append(tuple(p.params.values()))
            run.tell(p.iteration, 0.0)
    assert run.phase is Phase.DONE and run.result.final_mean == 0.0
    search = seen[: FAST["n_init"] + FAST["n_infill"]]
    assert len(set(search)) == len(search)


# the infill search's plateau and IPOP restart, and the L-BFGS-B ftol, before state version 5 (what
# older states restore with)
V4_SEARCH = {"cma_tol_fun_gens": 10, "cma_restart_sigma": None, "gp_ftol": 2.220446049250313e-09}


def _older_state(cfg: BOConfig, seed: int, version: int, drop: set[str]) -> tuple[list[Any], int, dict[str, Any]]:
    """A run's trace, and its first infill-phase state rewritten as a version-``version`` state
    (config fields ``drop`` removed, as that version never wrote them), with the trace position."""
    ref = BORun(SPACE3, cfg, seed=seed)
    trace: list[Any] = []
    snaps: list[tuple[int, str]] = []
    _drive(ref, trace, snaps, 1)
    pos, snap = next((p, s) for p, s in snaps if json.loads(s)["phase"] == "infill")
    old = json.loads(snap)
    old["version"] = version
    old["config"] = {k: v for k, v in old["config"].items() if k not in drop}
    return trace, pos, old


def test_version_1_state_loads_and_keeps_its_maximum_likelihood_fit() -> None:
    """A state saved before the MAP default (version 1, no gp_* / cma_snap_bounds fields) is
    restored with the fit it ran with, and continues exactly like that (ML) run."""
    new_fields = {"gp_fit", "gp_theta_prior_loc", "gp_theta_prior_scale", "gp_noise_prior_loc",
                  "gp_noise_prior_scale", "gp_theta_upper", "cma_snap_bounds",
                  "cma_restart_only_best", "infill_criterion", *V4_SEARCH}
    cfg = BOConfig(**FAST, gp_fit="ml", cma_restart_only_best=False, **V4_SEARCH)
    trace, pos, old = _older_state(cfg, 4, 1, new_fields)
    run = BORun.from_state(old)
    assert run.config.gp_fit == "ml" and run.config.cma_snap_bounds == 0.0
    rest: list[Any] = []
    _drive(run, rest, None, 1)
    assert rest == trace[pos:]
    assert run.to_state()["version"] == STATE_VERSION
    # the same state read as a version-2 state would silently switch to the MAP default: it
    # differs, which is why version 1 is read with its own defaults
    assert BOConfig.model_validate(old["config"]).gp_fit == "map"
    bad = {**old, "config": {**old["config"], "gp_fit": "map"}}
    with pytest.raises(BOError, match="version-1"):
        BORun.from_state(bad)


def test_version_2_state_keeps_its_infill_search() -> None:
    """A state saved before version 3 (no cma_restart_only_best; cma_max_resampling and
    cma_tol_fun stored with the old defaults 5 and 0.01) continues with the infill search it ran
    with, exactly like that run."""
    cfg = BOConfig(**FAST, cma_restart_only_best=False, cma_max_resampling=5, cma_tol_fun=0.01, **V4_SEARCH)
    trace, pos, old = _older_state(cfg, 6, 2, {"cma_restart_only_best", "infill_criterion", *V4_SEARCH})
    run = BORun.from_state(old)
    assert run.config.cma_restart_only_best is False
    assert (run.config.cma_max_resampling, run.config.cma_tol_fun) == (5, 0.01)
    rest: list[Any] = []
    _drive(run, rest, None, 1)
    assert rest == trace[pos:]
    # read with today's default instead, the same state would restart differently
    assert BOConfig.model_validate(old["config"]).cma_restart_only_best is True
    with pytest.raises(BOError, match="version-2"):
        BORun.from_state({**old, "config": {**old["config"], "cma_restart_only_best": True}})


def test_map_default_differs_from_ml_and_is_recorded() -> None:
    runs = {}
    for fit in ("map", "ml"):
        run = BORun(SPACE3, BOConfig(**FAST, gp_fit=fit), seed=2)
        trace: list[Any] = []
        _drive(run, trace, None, 1)
        runs[fit] = (trace, run.to_state())
    assert BOConfig().gp_fit == "map"
    assert runs["map"][1]["config"]["gp_fit"] == "map" and runs["ml"][1]["config"]["gp_fit"] == "ml"
    assert runs["map"][0][:8] == runs["ml"][0][:8]  # the same initial design
    assert runs["map"][0] != runs["ml"][0]  # different infill proposals


def test_version_3_state_restores_with_eqi() -> None:
    """A state saved before the EI option (version 3, no infill_criterion) runs EQI, as it did;
    such a state holding the field is refused."""
    trace, pos, old = _older_state(BOConfig(**FAST, **V4_SEARCH), 8, 3, {"infill_criterion", *V4_SEARCH})
    run = BORun.from_state(old)
    assert run.config.infill_criterion == "eqi"
    rest: list[Any] = []
    _drive(run, rest, None, 1)
    assert rest == trace[pos:]
    with pytest.raises(BOError, match="version-3"):
        BORun.from_state({**old, "config": {**old["config"], "infill_criterion": "ei"}})


def test_version_4_state_keeps_its_plateau_and_restarts() -> None:
    """A state saved before the cheaper proposals of version 5 (no cma_tol_fun_gens /
    cma_restart_sigma / gp_ftol) continues with the 10-generation plateau, restarts at cma_sigma0
    and scipy's ftol, exactly like that run; such a state holding any of those fields is refused;
    today's default proposes otherwise."""
    trace, pos, old = _older_state(BOConfig(**FAST, **V4_SEARCH), 5, 4, set(V4_SEARCH))
    run = BORun.from_state(old)
    assert (run.config.cma_tol_fun_gens, run.config.cma_restart_sigma, run.config.gp_ftol) == (10, None, 2.220446049250313e-09)
    rest: list[Any] = []
    _drive(run, rest, None, 1)
    assert rest == trace[pos:]
    for field in V4_SEARCH:
        with pytest.raises(BOError, match="version-4"):
            BORun.from_state({**old, "config": {**old["config"], field: BOConfig().model_dump()[field]}})
    new: list[Any] = []
    _drive(BORun(SPACE3, BOConfig(**FAST), seed=5), new, None, 1)
    assert new[:pos] == trace[:pos] and new != trace


def test_cheaper_proposal_settings_are_validated() -> None:
    assert (BOConfig().cma_tol_fun_gens, BOConfig().cma_restart_sigma, BOConfig().gp_ftol) == (7, 0.05, 1e-4)
    for bad in ({"cma_tol_fun_gens": 0}, {"cma_restart_sigma": 0.0}, {"cma_restart_sigma": -0.1},
                {"gp_ftol": 0.0}, {"gp_ftol": 1.0}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            BOConfig.parse({**bad})


def test_ei_criterion_proposes_otherwise_and_resumes_bit_exact() -> None:
    """infill_criterion="ei" changes the infill proposals (not the design), is recorded in the
    state, and a run restored after any tell continues exactly like the uninterrupted one."""
    runs = {}
    for crit in ("eqi", "ei"):
        run = BORun(SPACE3, BOConfig(**FAST, infill_criterion=crit), seed=2)
        trace: list[Any] = []
        snaps: list[tuple[int, str]] = []
        _drive(run, trace, snaps, 1)
        runs[crit] = (trace, run.to_state(), snaps)
    assert runs["ei"][1]["config"]["infill_criterion"] == "ei"
    assert runs["ei"][0][:8] == runs["eqi"][0][:8]  # the same initial design
    assert runs["ei"][0] != runs["eqi"][0]
    trace, _, snaps = runs["ei"]
    for pos, snap in snaps[:: max(1, len(snaps) // 6)]:
        rest: list[Any] = []
        _drive(BORun.from_state(json.loads(snap)), rest, None, 1)
        assert rest == trace[pos:]
