"""Campaign files: parsing YAML/TOML, field-pointing errors, run expansion, seeds."""

from __future__ import annotations

import pytest

from coordinator.campaign import Condition, derive_seed, expand_runs, load_campaign, parse_campaign
from shared.errors import ConfigError, UnknownObjectError

YAML = """
name: elbow transfer
known: [elbow_a]
objects: [elbow_b]
runs: 2
known_runs: 1
conditions: [none, bounds, seed]
sources_first: true
budget: {n_init: 4, n_infill: 3, n_final: 2}
attempts: 5
sim: {n_instances: 3}
seed: 11
priority: 3
"""

TOML = """
name = "elbow transfer"
known = ["elbow_a"]
objects = ["elbow_b"]
runs = 2
known_runs = 1
conditions = ["none", "bounds", "seed"]
sources_first = true
attempts = 5
seed = 11
priority = 3
[budget]
n_init = 4
n_infill = 3
n_final = 2
[sim]
n_instances = 3
"""


def test_yaml_and_toml_give_the_same_campaign():
    a = parse_campaign(YAML, "yaml")
    b = parse_campaign(TOML, "toml")
    assert a == b
    assert a.settings.attempts == 5 and a.settings.n_instances == 3
    assert a.budget.total == 9


def test_defaults_follow_the_paper():
    c = parse_campaign("name: x\nobjects: [a]\n")
    assert (c.budget.n_init, c.budget.n_infill, c.budget.n_final) == (10, 20, 5)
    assert c.attempts == 15 and c.settings.attempts == 15
    assert c.conditions == [Condition.NONE]


def test_expand_runs_order_roles_and_waiting():
    c = parse_campaign(YAML)
    runs = expand_runs(c, "cid")
    assert [r.run_id for r in runs] == [f"cid/r{i:03d}" for i in range(7)]
    assert runs[0].object_name == "elbow_a" and runs[0].role == "known" and not runs[0].wait_for_sources
    tgt = runs[1:]
    assert [r.condition.value for r in tgt] == ["none", "none", "bounds", "bounds", "seed", "seed"]
    assert all(r.wait_for_sources and r.role == "target" for r in tgt)
    assert len({r.bo_seed for r in runs}) == 7


def test_eval_seed_depends_on_campaign_run_iteration_only():
    c = parse_campaign(YAML)
    r = expand_runs(c, "cid")[2]
    assert r.eval_seed(3) == derive_seed(11, 2, 3) == expand_runs(c, "other-id")[2].eval_seed(3)
    assert r.eval_seed(3) != r.eval_seed(4)
    assert 0 <= r.eval_seed(3) < 2**31


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("name: x\nobjects: [a]\nbudget: {n_init: 1}\n", "budget.n_init: Input should be greater than or equal to 2 (got 1)"),
        ("name: x\nobjects: [a]\nconditions: [none, magic]\n", "conditions[1]: Input should be 'none', 'bounds', 'seed', 'bounds+seed', 'box', 'extend', 'consensus' or 'transfer'"),
        ("name: x\nobjects: [a]\nbugdet: {}\n", "bugdet: Extra inputs are not permitted"),
        ("name: x\n", "objects: Field required"),
        ("name: x\nobjects: [a]\nsim: {attempts: 3}\nattempts: 4\n", "sim.attempts (3) conflicts with attempts (4)"),
        ("name: x\nobjects: [a]\nsources_first: true\n", "needs a `known` list"),
        ("name: x\nobjects: [a]\nsource: {b: c}\n", "source: 'b' is not one of the target objects"),
        ("name: x\nobjects: [a, a]\n", "objects listed twice"),
        ("- just\n- a list\n", "expected a mapping"),
        ("name: [unclosed\n", "not valid YAML"),
    ],
)
def test_errors_point_at_the_field(text, fragment):
    with pytest.raises(ConfigError) as e:
        parse_campaign(text, where="camp.yaml")
    assert fragment in str(e.value)
    assert str(e.value).startswith("camp.yaml")


def test_unknown_objects_listed_with_the_known_ones():
    with pytest.raises(UnknownObjectError) as e:
        parse_campaign("name: x\nknown: [a]\nobjects: [b, foo]\n", known_objects={"a", "b"})
    assert "objects[1]: unknown object 'foo' (known: a, b)" in str(e.value)


def test_load_file_by_extension(tmp_path):
    (tmp_path / "c.toml").write_text(TOML)
    (tmp_path / "c.yml").write_text(YAML)
    assert load_campaign(tmp_path / "c.toml") == load_campaign(tmp_path / "c.yml")
    with pytest.raises(ConfigError, match="cannot read campaign file"):
        load_campaign(tmp_path / "missing.yaml")
