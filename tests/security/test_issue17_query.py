"""Issue 17, findings 2 and 3: `farm query` is sandboxed.

A real `farm coordinator` process; the attacker is a plain zenoh client without credentials
sending raw ``query`` requests on the control key."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import duckdb
import pytest

from memory import MemoryStore
from shared.errors import QueryTimeoutError, ReadOnlyQueryError
from shared.transport import TransportConfig, open_session
from tests.security.attack import control_get, coordinator_process

pytestmark = pytest.mark.timeout(180)

SECRET = "user,token\nroot,s3cr3t-0f-the-h0st\n"


def _q(sql: str, limit: int = 100) -> bytes:
    return json.dumps({"v": 1, "kind": "query", "sql": sql, "limit": limit}).encode()


def test_scoped_cte_does_not_open_host_files(tmp_path: Path) -> None:
    secret = tmp_path / "secret.csv"
    secret.write_text(SECRET)
    with coordinator_process(tmp_path) as (ep, _p, _log):
        s = open_session(TransportConfig.client(ep))
        try:
            for sql in (
                f"SELECT * FROM '{secret}' WHERE EXISTS (WITH \"{secret}\" AS (SELECT 1) SELECT 1)",
                f"WITH a AS (SELECT 1) SELECT * FROM '{secret}', (WITH \"{secret}\" AS (SELECT 2) SELECT 1)",
                f"SELECT * FROM '{tmp_path}/*.csv'",
                "SELECT * FROM 'https://example.invalid/x.parquet'",
            ):
                rep, _ = control_get(s, "query", _q(sql))
                assert rep is not None, sql
                assert "s3cr3t" not in json.dumps(rep), f"{sql} read the host file: {rep}"
                assert rep["ok"] is False and rep["error"], rep
            ok, _ = control_get(s, "query", _q("WITH x AS (SELECT 41 AS a) SELECT a + 1 FROM x"))
            assert ok is not None and ok["ok"] and ok["rows"] == [[42]]
        finally:
            s.close()


def test_long_query_is_stopped_and_never_blocks_status(tmp_path: Path) -> None:
    """A cross join that would take minutes: the client is told it hit the time limit, and the
    coordinator answers status meanwhile (on main: both waited for the query)."""
    with coordinator_process(tmp_path, "--query-timeout", "3") as (ep, _p, _log):
        s = open_session(TransportConfig.client(ep))
        try:
            out: dict[str, object] = {}

            def attack() -> None:
                out["rep"], out["t"] = control_get(
                    s, "query", _q("SELECT sum(a.range * b.range) FROM range(200000) a, range(200000) b"), timeout=20)

            th = threading.Thread(target=attack)
            th.start()
            time.sleep(1.0)
            status, t_status = control_get(s, "status", json.dumps({"v": 1, "kind": "status"}).encode(), timeout=5)
            th.join(30)
            assert status is not None and status["ok"], "status got no reply while the query ran"
            assert t_status < 2.0, f"status took {t_status:.1f} s while a query ran"
            rep = out.get("rep")
            assert isinstance(rep, dict), "the long query got no reply within 20 s"
            assert rep["ok"] is False and "time limit" in rep["error"], rep
            assert float(out["t"]) < 10  # type: ignore[arg-type]
        finally:
            s.close()


def test_sandbox_closes_files_extensions_and_configuration(tmp_path: Path) -> None:
    """The second line: even SQL that got past the parser checks cannot reach files, load
    extensions or unlock the configuration of a sandboxed memory."""
    secret = tmp_path / "secret.csv"
    secret.write_text(SECRET)
    with MemoryStore.open(tmp_path / "m.duckdb") as store:
        store.sandbox(memory_limit="200MB")
        cur = store._conn.cursor()
        for sql in (f"SELECT * FROM read_csv('{secret}')", f"SELECT * FROM '{secret}'",
                    f"ATTACH '{tmp_path / 'other.duckdb'}' AS o", "INSTALL httpfs", "LOAD httpfs",
                    "SET enable_external_access = true", "SET lock_configuration = false",
                    "SET memory_limit = '100GB'"):
            with pytest.raises(duckdb.Error):
                cur.execute(sql).fetchall()
        # memory limit: a query that needs more is refused with a message, the store still works
        with pytest.raises(ReadOnlyQueryError, match="memory"):
            store.query("SELECT string_agg(x::VARCHAR || repeat('x', 100), ',') FROM range(20000000) t(x)", 1, timeout_s=60)
        assert store.query("SELECT 1", 1)[1] == [(1,)]


def test_query_time_limit_and_read_only_transaction(tmp_path: Path) -> None:
    with MemoryStore.open(tmp_path / "m.duckdb") as store:
        t0 = time.monotonic()
        with pytest.raises(QueryTimeoutError, match="time limit of 0.5 s"):
            store.query("SELECT sum(a.range * b.range) FROM range(200000) a, range(200000) b", 1, timeout_s=0.5)
        assert time.monotonic() - t0 < 5
        # recording goes on while a query runs on its own connection
        done = threading.Event()

        def long_query() -> None:
            with pytest.raises(QueryTimeoutError):
                store.query("SELECT sum(a.range * b.range) FROM range(200000) a, range(200000) b", 1, timeout_s=3)
            done.set()

        th = threading.Thread(target=long_query)
        th.start()
        time.sleep(0.3)
        t0 = time.monotonic()
        assert store.list_campaigns() == []
        assert time.monotonic() - t0 < 1.0, "the store was blocked by a query"
        th.join(10)
        assert done.is_set()
