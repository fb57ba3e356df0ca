"""The cheaper-physics settings (docs/simulator.md, "Settings"): validated, fingerprinted so that
the old behaviour keeps its old fingerprint, read back from storage as what they were, and
deterministic when on. (That the old values reproduce the old scores bit for bit is
``test_sim_identity.py``'s legacy fixture.)"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import trimesh
from pydantic import ValidationError

from shared.errors import ConfigError
from shared.evaluation import LEGACY_VALUES, EvalRequest, EvalStatus, SimSettings
from worker.sim import DEFAULT_POINT, BinPickingSim, GraspParams, evaluate
from worker.sim.assets import MAX_HULL_VERTICES, MIN_HULL_VERTICES, piece_vertex_cap, prepare_assets

#: the fingerprint of the old default, as stored with every result before these settings existed
#: (docs/reproduce.md quotes it)
OLD_DEFAULT_FINGERPRINT = "2aaaeaede8370ce1"


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BOFARM_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.mark.parametrize("bad", [
    {"resettle_max_s": 0.0}, {"resettle_max_s": -1.0}, {"resettle_max_s": 60.0},
    {"settle_check_steps": 0}, {"settle_check_steps": 1000}, {"settle_check_steps": 2.5},
    {"freeze_when_clear": "sometimes"}, {"hull_vertex_budget": 3}, {"hull_vertex_budget": 10**6},
])
def test_bad_values_are_refused_with_the_field_named(bad: dict) -> None:
    with pytest.raises(ValidationError) as e:
        SimSettings(**bad)
    assert next(iter(bad)) in str(e.value)


def test_a_campaign_with_a_bad_sim_setting_is_a_config_error() -> None:
    from coordinator.campaign import parse_campaign

    text = "name: t\nobjects: [box_small]\nconditions: [none]\nsim: {resettle_max_s: -0.5}\n"
    with pytest.raises(ConfigError, match="resettle_max_s"):
        parse_campaign(text, "yaml")
    ok = parse_campaign("name: t\nobjects: [box_small]\nconditions: [none]\nsim: {resettle_max_s: 0.6}\n", "yaml")
    assert ok.sim.resettle_max_s == 0.6
    # the block docs/reproduce.md gives for repeating the old figures: the old fingerprint again
    old = parse_campaign("name: t\nobjects: [box_small]\nconditions: [none]\nsim: {sim_version: 2, resettle_max_s: 0.6, "
                         "settle_check_steps: 6, freeze_when_clear: false, hull_vertex_budget: null}\n", "yaml")
    assert old.settings == SimSettings.legacy() and old.settings.fingerprint() == OLD_DEFAULT_FINGERPRINT
    assert parse_campaign("name: t\nobjects: [box_small]\nconditions: [none]\n", "yaml").settings == SimSettings()


def test_old_behaviour_keeps_its_old_fingerprint_and_the_new_default_has_another() -> None:
    legacy = SimSettings.legacy()
    assert legacy.fingerprint() == OLD_DEFAULT_FINGERPRINT
    assert all(getattr(legacy, k) == v for k, v in LEGACY_VALUES.items())
    new = SimSettings()
    assert new.fingerprint() != OLD_DEFAULT_FINGERPRINT
    # every new field but freeze_when_clear (measured, not worth it) differs from its old value by default
    assert {k for k, v in LEGACY_VALUES.items() if getattr(new, k) != v} == set(LEGACY_VALUES) - {"freeze_when_clear"}
    # each new field on its own changes the fingerprint; another old field still counts
    for k in set(LEGACY_VALUES) - {"freeze_when_clear"}:
        one = SimSettings.legacy(**{k: getattr(new, k)})
        assert one.fingerprint() not in (OLD_DEFAULT_FINGERPRINT, new.fingerprint()), k
    assert SimSettings.legacy(freeze_when_clear=True).fingerprint() != OLD_DEFAULT_FINGERPRINT
    assert SimSettings.legacy(attempts=6).fingerprint() != OLD_DEFAULT_FINGERPRINT


def test_stored_settings_read_back_as_what_they_were() -> None:
    # a result stored before the fields existed has none of them: it ran the old behaviour
    old_row = {k: v for k, v in SimSettings.legacy(attempts=6).model_dump(mode="json").items() if k not in LEGACY_VALUES}
    back = SimSettings.from_stored(old_row)
    assert back == SimSettings.legacy(attempts=6) and back.fingerprint() == SimSettings.legacy(attempts=6).fingerprint()
    # a result stored now has every field: it reads back unchanged
    new = SimSettings(attempts=6)
    assert SimSettings.from_stored(json.loads(json.dumps(new.model_dump(mode="json")))) == new


def test_piece_vertex_cap() -> None:
    assert piece_vertex_cap(6, None) == MAX_HULL_VERTICES  # no budget: the old cap
    assert [piece_vertex_cap(n, 96) for n in (1, 2, 3, 4, 6)] == [32, 32, 32, 24, 16]
    assert piece_vertex_cap(64, 96) == MIN_HULL_VERTICES


def _dumbbell(tmp_path: Path) -> Path:
    """Two separate balls in one mesh: two convex pieces of 32 hull vertices each (quick to
    decompose, unlike a catalogue elbow)."""
    a = trimesh.creation.icosphere(subdivisions=2, radius=0.02)
    b = a.copy()
    b.apply_translation([0.06, 0.0, 0.0])
    mesh = tmp_path / "dumbbell.obj"
    trimesh.util.concatenate([a, b]).export(mesh)
    return mesh


def test_the_budget_cuts_the_pieces_only_where_it_binds(tmp_path: Path) -> None:
    mesh = _dumbbell(tmp_path)  # V-HACD gives two 64-vertex pieces, cut to 32 without a budget
    old = prepare_assets(mesh, 6)
    assert len(old.hull_files) == 2
    assert all(len(trimesh.load(f, force="mesh").vertices) == MAX_HULL_VERTICES for f in old.hull_files)
    tight = prepare_assets(mesh, 6, hull_vertex_budget=16)  # 16 // 2 pieces = 8 each
    assert tight.visual_file != old.visual_file  # a separate cache entry
    assert [len(trimesh.load(f, force="mesh").vertices) for f in tight.hull_files] == [8, 8]
    loose = prepare_assets(mesh, 6, hull_vertex_budget=64)  # 32 each: the same hulls as without a budget
    assert [f.read_bytes() for f in loose.hull_files] == [f.read_bytes() for f in old.hull_files]


def test_the_heap_freezes_during_the_lift_once_the_load_is_clear(tmp_path: Path) -> None:
    """freeze_when_clear: the freeze happens before the lift's last step, at a check step."""
    from shared import catalogue

    spec = catalogue.get("box_small")
    mesh = catalogue.write_mesh("box_small", tmp_path)
    good = {**DEFAULT_POINT, "p3": 80.0, "p4": 12.0, "p7": 250.0}
    for on in (True, False):
        settings = SimSettings(sim_version=2, attempts=4, n_instances=4, freeze_when_clear=on)
        with BinPickingSim(spec, mesh, settings, seed=5) as sim:
            w = sim.world
            at = []
            orig = w.freeze_heap

            def spy(load=None, w=w, orig=orig, at=at):
                at.append(w.clock.steps)
                orig(load)

            w.freeze_heap = spy  # type: ignore[method-assign]
            orig_lift = w._lift_freezing_when_clear
            starts = []

            def lift(*a, w=w, orig_lift=orig_lift, starts=starts):
                starts.append(w.clock.steps)
                orig_lift(*a)

            w._lift_freezing_when_clear = lift  # type: ignore[method-assign]
            outs = [sim.attempt(i, GraspParams.from_point(good)).outcome for i in range(4)]
        grasped = [o for o in outs if o.status.value != "no_candidate"]
        assert grasped and len(at) == len(grasped)  # one freeze per executed grasp
        if on:
            n_lift = round(0.25 / settings.dt)  # LIFT_HEIGHT / LIFT_SPEED
            early = [f - s for s, f in zip(starts, at)]
            assert len(starts) == len(at) and any(d < n_lift for d in early), early
            assert all(d % settings.settle_check_steps == 0 for d in early if d < n_lift)
        else:
            assert not starts  # the old path: _move, then the freeze


@pytest.mark.parametrize("version", [2, 3])
def test_new_default_is_bit_identical_in_a_fresh_process(tmp_path: Path, version: int) -> None:
    """Every new mechanism on (a multi-piece object cut by a vertex budget, frequent rest checks,
    the short re-settle, and early freezing too in version 2; version 3's friction-limited
    hold): a fresh interpreter gives the same outcome."""
    from shared.objects import ObjectSpec
    from tests.worker.sim.fresh_process import evaluate_elsewhere
    from worker.sim.assets import sha256_file

    mesh = _dumbbell(tmp_path)
    spec = ObjectSpec(name="dumbbell", mass_kg=0.1, friction=0.6, mesh_sha256=sha256_file(mesh))
    settings = SimSettings(sim_version=version, attempts=4, n_instances=5, hull_vertex_budget=32,  # 16 per piece
                           freeze_when_clear=version == 2)
    params = {**DEFAULT_POINT, "p3": 50.0, "p4": 12.0, "p7": 250.0}
    req = EvalRequest(object_name=spec.name, params=params, seed=4, settings=settings)
    there = evaluate_elsewhere(spec, req, mesh, "999")
    here = evaluate(req, spec, mesh)
    assert here.status is EvalStatus.OK and here.settings_fingerprint == req.settings.fingerprint()
    assert "delivered" in {a.status.value for a in here.attempts}  # grasps ran: lift, freeze, re-settle
    assert there[0] == here.score
    assert [tuple(x) for x in there[1]] == [(a.status.value, a.reason, a.sim_time_s) for a in here.attempts]
