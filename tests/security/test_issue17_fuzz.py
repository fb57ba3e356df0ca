"""Issue 17: a small property-based fuzzer (hypothesis) of the wire decoders, the campaign
validator and the SQL gate. Each property holds for every input hypothesis generates: bad input
is a clear error of our own tree (never another exception), and what is accepted is bounded."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coordinator.campaign import MAX_EVALUATIONS, MAX_NUMBER, MAX_RUNS, parse_campaign
from shared import keys
from shared.errors import BofarmError, ProtocolError, ReadOnlyQueryError
from shared.evaluation import MAX_TIME_LIMIT_S
from shared.objects import MESH_FORMATS, is_object_name
from shared.protocol import Job, JobRejected, JobResult, decode, parse_hello
from shared.protocol_control import decode_request
from tests.security.attack import job_json

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

json_scalars = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=40)
json_values = st.recursive(json_scalars, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=10), c, max_size=4),
                           max_leaves=20)


# --- wire decoders --------------------------------------------------------------------------------
@FUZZ
@given(st.binary(max_size=300))
def test_decode_of_any_bytes_is_a_message_or_a_protocol_error(data: bytes) -> None:
    for expect in (None, Job, JobResult, JobRejected):
        try:
            decode(data, expect)
        except ProtocolError:
            pass


#: paths into a valid job where the fuzzer puts arbitrary values
_JOB_PATHS = [("obj", "mesh_format"), ("obj", "name"), ("obj", "family"), ("request", "settings", "time_limit_s"),
              ("request", "object_name"), ("deadline_s",), ("request", "params"), ("obj", "mesh_sha256"),
              ("request", "settings", "max_convex_pieces"), ("attempt_id",)]


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(_JOB_PATHS), json_values | st.sampled_from(
    ["obj/../../x", "..", "../obj", "stl", "obj", 700000.0, 1e300, float("inf"), "a" * 65, "ok_name"])), max_size=4))
def test_a_decoded_job_is_always_bounded(edits: list[tuple[tuple[str, ...], object]]) -> None:
    body = job_json("ab" * 32)
    for path, value in edits:
        d = body
        for k in path[:-1]:
            d = d[k]
        d[path[-1]] = value
    try:
        raw = json.dumps(body).encode()
    except (ValueError, TypeError):
        return
    try:
        job = decode(raw, Job)
    except ProtocolError:
        return
    assert job.obj is not None
    assert job.obj.mesh_format in MESH_FORMATS
    assert is_object_name(job.obj.name) and (job.obj.family is None or is_object_name(job.obj.family))
    assert 0 < job.request.settings.time_limit_s <= MAX_TIME_LIMIT_S
    assert math.isfinite(job.deadline_s) and job.time_limit_s <= MAX_TIME_LIMIT_S


@FUZZ
@given(json_values, st.sampled_from(list(keys.CONTROL_NAMES) + [None]))
def test_control_requests_decode_or_refuse(value: object, endpoint: str | None) -> None:
    for body in (value, {"v": 1, "kind": endpoint or "query", **(value if isinstance(value, dict) else {})}):
        try:
            raw = json.dumps(body).encode()
        except (ValueError, TypeError):
            continue
        try:
            decode_request(raw, endpoint)
        except ProtocolError:
            pass


@FUZZ
@given(st.text(max_size=80), st.text(alphabet="0123456789-+e. ٣x", max_size=12))
def test_liveliness_keys_parse_to_bounded_slots_or_refuse(worker: str, slots: str) -> None:
    for key in (f"{keys.PREFIX}/liveliness/worker/{worker}/slots/{slots}", worker):
        try:
            wid, n = keys.parse_worker_liveliness(key)
        except ProtocolError:
            continue
        assert 1 <= n <= keys.MAX_SLOTS and wid == keys.check_id(wid)


@FUZZ
@given(st.binary(max_size=200) | json_values.map(lambda v: json.dumps(v, default=str).encode()))
def test_hello_parses_or_refuses(data: bytes) -> None:
    try:
        v, role, peer = parse_hello(data)
    except ProtocolError:
        return
    assert isinstance(v, int) and (peer is None or len(peer) <= 128)


# --- campaign validator ---------------------------------------------------------------------------
_FIELDS = ["name", "objects", "known", "runs", "known_runs", "conditions", "budget", "attempts", "sim", "seed",
           "priority", "batch_size", "bo", "meta", "source", "sources_first"]
_SPECIAL = st.sampled_from([700000.0, 1e300, float("inf"), float("nan"), -1, 0, 1000, 10**30, "..", "elbow_small",
                            {"time_limit_s": 1e9}, {"n_init": 1000, "n_infill": 10000, "n_final": 1000},
                            ["elbow_large", "elbow_small", "pipe_long"], ["none", "bounds", "seed"], {"beta": 1e300}])


@FUZZ
@given(st.dictionaries(st.sampled_from(_FIELDS), json_values | _SPECIAL, max_size=5))
def test_campaign_validator_refuses_clearly_or_accepts_only_bounded(edits: dict[str, object]) -> None:
    doc: dict[str, object] = {"name": "fuzz", "objects": ["elbow_large"]}
    doc.update(edits)
    # JSON is YAML; YAML spells the non-finite floats .nan / .inf
    text = json.dumps(doc, allow_nan=True).replace("NaN", ".nan").replace("-Infinity", "-.inf").replace("Infinity", ".inf")
    try:
        c = parse_campaign(text, "yaml", known_objects={"elbow_large", "elbow_small", "pipe_long"})
    except BofarmError:
        return
    assert c.n_runs <= MAX_RUNS and c.n_runs * c.budget.total <= MAX_EVALUATIONS
    assert 0 < c.sim.time_limit_s <= MAX_TIME_LIMIT_S
    for v in json.loads(c.model_dump_json()).values():
        if isinstance(v, float):
            assert math.isfinite(v) and abs(v) <= MAX_NUMBER
    assert all(is_object_name(o) for o in c.objects + c.known)


# --- SQL gate -------------------------------------------------------------------------------------
SECRET = "s3cr3t-f1le-c0ntent"


@pytest.fixture(scope="module")
def stores(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    from memory import MemoryStore

    d = tmp_path_factory.mktemp("sqlfuzz")
    (d / "secret.csv").write_text(f"a,b\n1,{SECRET}\n")
    (d / "secret.json").write_text(json.dumps([{"a": SECRET}]))
    gate_only = MemoryStore.open(d / "gate.duckdb")  # no sandbox: the parser checks alone
    boxed = MemoryStore.open(d / "boxed.duckdb")
    boxed.sandbox(memory_limit="500MB")
    yield d, gate_only, boxed
    gate_only.close()
    boxed.close()


def _sources(d: Path) -> st.SearchStrategy[str]:
    files = [str(d / "secret.csv"), str(d / "secret.json"), str(d / "*.csv"), "secret.csv"]
    quoted = st.sampled_from(files).map(lambda f: f"'{f}'")
    idents = st.sampled_from(files).map(lambda f: f'"{f}"')
    funcs = st.sampled_from(files).flatmap(lambda f: st.sampled_from(
        [f"read_csv('{f}')", f"read_text('{f}')", f"glob('{f}')", f"read_json_auto('{f}')", f"sniff_csv('{f}')"]))
    return quoted | idents | funcs | st.sampled_from(["runs", "episodic", "information_schema.tables", "range(3)"])


def _query(d: Path) -> st.SearchStrategy[str]:
    src = _sources(d)

    def wrap(inner: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
        name = src | st.sampled_from(["x", "runs"])
        return st.one_of(
            st.tuples(name, inner).map(lambda t: f"(WITH {t[0]} AS (SELECT 1) SELECT * FROM {t[0]}) "),
            st.tuples(name, inner).map(lambda t: f"{t[1]} WHERE EXISTS (WITH {t[0]} AS (SELECT 1) SELECT 1)"),
            st.tuples(name, inner).map(lambda t: f"(WITH RECURSIVE {t[0]} AS (SELECT 1) SELECT * FROM {t[1]})"),
            inner.map(lambda s: f"(SELECT * FROM {s})"),
        )

    base = src.map(lambda s: f"SELECT * FROM {s}")
    from_items = st.recursive(src, lambda inner: wrap(inner), max_leaves=4)
    return base | from_items.map(lambda s: f"SELECT * FROM {s}") | st.tuples(src, from_items).map(
        lambda t: f"WITH {t[0]} AS (SELECT 1) SELECT * FROM {t[1]}")


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_sql_gate_never_reads_a_host_file(stores, data) -> None:  # type: ignore[no-untyped-def]
    d, gate_only, boxed = stores
    sql = data.draw(_query(d))
    for store in (gate_only, boxed):
        try:
            cols, rows, _ = store.query(sql, 10, timeout_s=10)
        except ReadOnlyQueryError:
            continue
        assert SECRET not in json.dumps(rows, default=str), f"{sql!r} read the secret through {store.path.name}"


@FUZZ
@given(st.text(max_size=120))
def test_sql_gate_refuses_garbage_with_its_own_error(stores, text: str) -> None:  # type: ignore[no-untyped-def]
    _d, gate_only, _boxed = stores
    try:
        gate_only.query(text, 5, timeout_s=5)
    except ReadOnlyQueryError:
        pass
