"""``MemoryStore``: the DuckDB long-term memory (one file, one writer).

Usage::

    from memory import MemoryStore
    with MemoryStore.open("farm.duckdb") as mem:            # creates or migrates the file
        mem.put_campaign(CampaignRecord(campaign_id="c1", name="demo"))
        mem.put_run(RunRecord(run_id="c1/r0", campaign_id="c1", object_name="elbow",
                              condition="default", seed=0))
        inserted = mem.record_evaluation(rec, run_state=bo_run.to_state())
    with MemoryStore.open("farm.duckdb", read_only=True) as mem:
        cols, rows, truncated = mem.query("SELECT * FROM best_params", limit=100)

Every write is one transaction. DuckDB errors are translated here, once, into
:class:`shared.errors.MemoryStoreError` (and its subclasses). A store object serialises its own
calls with a lock, so several threads of one process may share it; DuckDB allows one writing
process per file (a second process cannot open it, not even read-only, while the writer holds it).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import re
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Literal

import duckdb

from memory.records import (
    PARAM_NAMES,
    Bounds,
    CampaignRecord,
    EvalPhase,
    EvaluationRecord,
    FeatureRecord,
    ObjectRecord,
    ReducedBoundsRecord,
    RunRecord,
    RunResultRecord,
    SearchIteration,
    utcnow,
)
from memory.schema import CURRENT_VERSION, MIGRATIONS
from shared.errors import (
    MemoryLockedError,
    MemoryStoreError,
    QueryTimeoutError,
    ReadOnlyQueryError,
    SchemaVersionError,
    UnknownObjectError,
)
from shared.evaluation import AttemptOutcome, EvalOutcome, EvalStatus, SimSettings
from shared.objects import ObjectSpec
from shared.space import DEFAULT_SPACE

log = logging.getLogger(__name__)

#: bytes 8..12 of every DuckDB database file
_DUCKDB_MAGIC = b"DUCK"
#: the most rows :meth:`MemoryStore.query` returns in one call
MAX_QUERY_ROWS = 1_000_000
#: table functions a read-only query may call (generators and metadata; no file or network access)
QUERY_TABLE_FUNCTIONS = frozenset({
    "range", "generate_series", "unnest", "json_each", "json_tree", "duckdb_tables",
    "duckdb_views", "duckdb_columns", "duckdb_constraints", "duckdb_indexes", "duckdb_schemas",
    "duckdb_types", "duckdb_functions",
})
#: scalar functions with side effects (sequence advance, session RNG state)
QUERY_FORBIDDEN_FUNCTIONS = frozenset({"nextval", "setseed"})
#: a user query is stopped after this many seconds (coordinator: ``--query-timeout``)
QUERY_TIMEOUT_S = 30.0
#: the DuckDB memory limit and spill cap of a sandboxed (coordinator's) database
QUERY_MEMORY_LIMIT = "2GB"
QUERY_MAX_TEMP = "4GB"
#: longest SQL text accepted
MAX_QUERY_CHARS = 100_000
#: schemas a read-only query may name besides the memory's own ``main``
QUERY_SCHEMAS = frozenset({"", "main", "information_schema", "pg_catalog"})


def _cte_names(node: dict[str, Any]) -> list[str]:
    cm = node.get("cte_map")
    if not isinstance(cm, dict):
        return []
    return [str(e["key"]).lower() for e in cm.get("map", []) if isinstance(e, dict) and "key" in e]


def _walk_scoped(node: Any) -> Iterator[tuple[dict[str, Any], frozenset[str]]]:
    """Every JSON object of a ``json_serialize_sql`` tree with the CTE names in scope there: a
    node's ``cte_map`` names are visible in that node and below it (a CTE body sees the CTEs
    defined before it and itself, for ``WITH RECURSIVE``), never in its parents or siblings."""
    stack: list[tuple[Any, frozenset[str]]] = [(node, frozenset())]
    while stack:
        cur, scope = stack.pop()
        if isinstance(cur, dict):
            names = _cte_names(cur)
            inner = scope | frozenset(names)
            yield cur, inner
            for k, v in cur.items():
                if k == "cte_map" and isinstance(v, dict):
                    seen = set(scope)
                    for e in v.get("map", []):
                        if isinstance(e, dict) and "key" in e:
                            seen.add(str(e["key"]).lower())
                            stack.append((e.get("value"), frozenset(seen)))
                        else:
                            stack.append((e, inner))
                else:
                    stack.append((v, inner))
        elif isinstance(cur, list):
            stack.extend((v, scope) for v in cur)


def _wal(path: Path) -> Path:
    return path.with_name(path.name + ".wal")


def _remove_new(path: Path) -> None:
    """Remove a memory file (and its WAL) that this process just created and could not finish."""
    for p in (path, _wal(path)):
        with contextlib.suppress(OSError):
            p.unlink()


#: an existing file this small whose every byte is zero holds nothing: a start that failed before
#: DuckDB wrote its header (a full disk, a crash) left it, and it is initialised in place
_EMPTY_MAX_BYTES = 64 << 20


def _never_initialised(path: Path) -> bool:
    """True if ``path`` (an existing file) is empty or all zero bytes, up to _EMPTY_MAX_BYTES:
    no DuckDB header and no data of any kind (nothing to lose by initialising it)."""
    if path.stat().st_size > _EMPTY_MAX_BYTES:
        return False
    with path.open("rb") as f:
        while chunk := f.read(1 << 20):
            if chunk.count(0) != len(chunk):
                return False
    return True


def _replace_empty(path: Path) -> None:
    """Remove the never-initialised file ``path`` so that DuckDB creates a fresh memory there,
    unless another process holds it open (DuckDB's lock) or a write-ahead log lies beside it."""
    import fcntl

    wal = _wal(path)
    if wal.exists() and wal.stat().st_size > 0:
        raise MemoryStoreError(
            f"{path} is empty but a write-ahead log {wal} lies beside it: it was left untouched; move both "
            "aside (they may hold data) or pass another path")
    with path.open("rb+") as f:
        try:
            fcntl.lockf(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            raise MemoryStoreError(f"{path} is held open by another process: stop it or query through it ({e})") from e
        if not _never_initialised(path):  # written meanwhile: not ours to replace
            raise MemoryStoreError(f"{path} changed while it was being opened; try again")
        path.unlink()
        with contextlib.suppress(OSError):
            wal.unlink()


def _size(text: str) -> str:
    """A DuckDB size setting (``2GB``, ``500MiB``), checked so it can be put in a SET statement."""
    if not isinstance(text, str) or not re.fullmatch(r"\d+(\.\d+)?\s*(B|KB|MB|GB|TB|KiB|MiB|GiB|TiB)", text.strip()):
        raise MemoryStoreError(f"{text!r} is not a size such as 2GB or 512MiB")
    return text.strip()


def _walk(node: Any) -> Iterator[dict[str, Any]]:
    """Every JSON object in a ``json_serialize_sql`` tree."""
    stack = [node]
    while stack:
        n = stack.pop()
        if isinstance(n, dict):
            yield n
            stack.extend(n.values())
        elif isinstance(n, list):
            stack.extend(n)

_EPISODIC_COLS = (
    "campaign_id", "run_id", "object_name", "condition", "phase", "iteration", "attempt_id",
    *PARAM_NAMES, "score", "attempt_values", "attempt_statuses", "attempts",
    "seed", "sim_fingerprint", "sim_settings", "evaluator", "worker_id", "status",
    "failure_reason", "cpu_s", "wall_s", "created_at",
)

_EPISODIC_COL_LIST = ", ".join(_EPISODIC_COLS)
_EPISODIC_MARKS = "(" + ", ".join("?" for _ in _EPISODIC_COLS) + ")"
#: rows per INSERT statement of :meth:`MemoryStore.record_evaluations`
_INSERT_CHUNK = 64


def _json(v: Any) -> str | None:
    if v is None:
        return None
    try:
        return json.dumps(v, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as e:
        raise MemoryStoreError(f"value is not storable as JSON ({e}); pass plain JSON data") from e


def _bounds_json(b: Bounds | None) -> str | None:
    return None if b is None else _json({k: [float(lo), float(hi)] for k, (lo, hi) in b.items()})


def _bounds_load(s: str | None) -> Bounds | None:
    if s is None:
        return None
    return {k: (float(v[0]), float(v[1])) for k, v in json.loads(s).items()}


class _TableStream:
    """All rows of one table of an open read transaction (or those after a row id), as an Arrow C
    stream (PyCapsule interface) that another DuckDB database can scan; see
    :meth:`MemoryStore.reading_snapshot`."""

    def __init__(self, cur: duckdb.DuckDBPyConnection, table: str, after_rowid: int | None = None) -> None:
        self._cur, self.table, self.after_rowid = cur, table, after_rowid
        self.columns: list[str] = list(cur.sql(f'SELECT * FROM "{table}" LIMIT 0').columns)

    def _sql(self) -> str:
        where = "" if self.after_rowid is None else f" WHERE rowid > {int(self.after_rowid)}"
        return f'SELECT * FROM "{self.table}"{where}'

    def __arrow_c_stream__(self, requested_schema: object | None = None) -> object:
        return self._cur.sql(self._sql()).__arrow_c_stream__(requested_schema)

    def count_and_last_rowid(self) -> tuple[int, int]:
        """``(rows, largest row id)`` of the whole table in this transaction (-1: empty)."""
        n, last = self._cur.execute(f'SELECT count(*), coalesce(max(rowid), -1) FROM "{self.table}"').fetchall()[0]
        return int(n), int(last)

    def after(self, rowid: int) -> _TableStream:
        """The rows with a larger row id (what an append-only table gained since ``rowid``)."""
        return _TableStream(self._cur, self.table, rowid)


class MemoryStore:
    """The long-term memory in one DuckDB file. Create with :meth:`open`, not the constructor."""

    def __init__(self, conn: duckdb.DuckDBPyConnection, path: Path, read_only: bool) -> None:
        self._conn = conn
        self.path = path
        self.read_only = read_only
        self._lock = threading.RLock()
        self._closed = False
        self._sandboxed = False
        #: transactions committed by this store (the live copy refreshes only when it grew)
        self.changes = 0

    # ------------------------------------------------------------------ open / close
    @classmethod
    def open(cls, path: str | Path, read_only: bool = False) -> MemoryStore:
        """Open (or create) the memory at ``path``.

        - missing file: created with the current schema (``read_only=True`` refuses instead);
        - older schema: migrated forward, one transaction per version (not when read-only:
          then :class:`SchemaVersionError` says to open it writable once);
        - newer or unknown schema version: :class:`SchemaVersionError`;
        - an existing file that was never initialised (0 bytes, or only zero bytes, up to 64
          MiB: left by a start that failed on a full disk): initialised as a new memory, with a
          warning in the log (``read_only=True`` refuses; so does a file another process holds);
        - a file that is not a DuckDB database, or a DuckDB database that is not a bofarm
          memory, or a corrupt one: :class:`MemoryStoreError`. An existing file that holds
          anything is never recreated or overwritten.
        - a file another process holds open for writing: :class:`MemoryStoreError`.
        """
        path = Path(path)
        if path.exists() and path.is_file() and _never_initialised(path):
            # 0 bytes or only zero bytes (a start that failed on a full disk, a crash before
            # DuckDB wrote its header): nothing in it, so it is initialised (issue 17, finding 9)
            if read_only:
                raise MemoryStoreError(
                    f"{path} is an empty file ({path.stat().st_size} bytes, never initialised, e.g. left by a "
                    "start that failed on a full disk): there is nothing to read; start the coordinator on it "
                    "(it initialises it) or pass another path")
            log.warning("memory file %s is empty (%d bytes, never initialised: left by a start that failed, e.g. "
                        "on a full disk); initialising it", path, path.stat().st_size)
            _replace_empty(path)
        if path.exists():
            if not path.is_file():
                raise MemoryStoreError(f"{path} is not a file; give the path of a memory file")
            with path.open("rb") as f:
                head = f.read(12)
            if len(head) < 12 or head[8:12] != _DUCKDB_MAGIC:
                raise MemoryStoreError(
                    f"{path} exists but is not a DuckDB database (foreign or corrupt file); "
                    "it was left untouched: pass another path for the memory"
                )
        elif read_only:
            raise MemoryStoreError(
                f"memory file {path} does not exist (check the path; a read-only open never creates one)")
        elif not path.parent.is_dir():
            raise MemoryStoreError(f"directory {path.parent} does not exist; create it first")
        created = not path.exists()
        try:
            conn = duckdb.connect(str(path), read_only=read_only)
        except duckdb.Error as e:
            if created:  # a failed start leaves no file behind (it would block the next start)
                _remove_new(path)
            if "No space left" in str(e):
                raise MemoryStoreError(f"cannot create memory file {path}: no space left on its disk; free some and "
                                       f"start again (nothing was left behind) ({e})") from e
            msg = str(e)
            if "lock" in msg.lower():
                live = path.with_name(path.stem + ".live.duckdb")
                hint = f"; or open its live copy {live}" if live.exists() and live != path else ""
                raise MemoryLockedError(
                    f"{path} is held open by another process (DuckDB allows one writer and no "
                    f"concurrent readers across processes): stop it or query through it{hint}. ({msg})"
                ) from e
            raise MemoryStoreError(f"cannot open memory file {path}: {msg}") from e
        store = cls(conn, path, read_only)
        try:
            store._prepare()
        except BaseException:
            with contextlib.suppress(Exception):
                conn.close()
            if created:
                _remove_new(path)
            raise
        return store

    def _prepare(self) -> None:
        """Check the schema version and run the missing migrations."""
        with self._translate("reading the schema version"):
            objs = self._conn.execute(
                "SELECT table_name FROM information_schema.tables WHERE table_catalog = current_database()"
            ).fetchall()
        names = {r[0] for r in objs}
        if not names:
            version = 0  # empty DuckDB file (e.g. a crash before the first migration committed)
        elif "schema_version" not in names:
            raise MemoryStoreError(
                f"{self.path} is a DuckDB database but not a bofarm memory (no schema_version "
                f"table; it has {sorted(names)[:5]}); it was left untouched: pass another path"
            )
        else:
            with self._translate("reading the schema version"):
                versions = sorted(r[0] for r in self._conn.execute("SELECT version FROM schema_version").fetchall())
            if not versions:
                raise SchemaVersionError(f"{self.path}: schema_version table is empty; the file is damaged")
            version = versions[-1]
            if version > CURRENT_VERSION:
                raise SchemaVersionError(
                    f"{self.path} has schema version {version}, newer than this bofarm knows "
                    f"({CURRENT_VERSION}); upgrade bofarm to open it"
                )
            known = [m.version for m in MIGRATIONS]
            if versions != known[: len(versions)]:
                raise SchemaVersionError(
                    f"{self.path} records schema versions {versions}, which is not a known "
                    f"migration history ({known}); the file was not written by bofarm or is damaged"
                )
        pending = [m for m in MIGRATIONS if m.version > version]
        if pending and self.read_only:
            raise SchemaVersionError(
                f"{self.path} has schema version {version}; this bofarm needs {CURRENT_VERSION}. "
                "Open it writable once to migrate it (MemoryStore.open(path), or start the coordinator on it)"
            )
        for m in pending:
            with self._tx(f"migrating {self.path} to schema version {m.version}"):
                for stmt in m.statements:
                    self._conn.execute(stmt)
                self._conn.execute(
                    "INSERT INTO schema_version (version, description, applied_at) VALUES (?, ?, ?)",
                    [m.version, m.description, utcnow()],
                )
            log.info("memory %s migrated to schema version %d", self.path, m.version)

    def close(self) -> None:
        """Close the file (checkpointing the write-ahead log). Idempotent."""
        with self._lock:
            if not self._closed:
                self._closed = True
                with self._translate("closing the memory"):
                    self._conn.close()

    def __enter__(self) -> MemoryStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def schema_version(self) -> int:
        """The file's schema version (always :data:`memory.schema.CURRENT_VERSION` once open)."""
        return int(self._one("SELECT max(version) FROM schema_version")[0])

    # ------------------------------------------------------------------ plumbing
    @contextmanager
    def _translate(self, what: str) -> Iterator[None]:
        try:
            yield
        except duckdb.Error as e:
            raise MemoryStoreError(f"{what} failed: {e}") from e

    @contextmanager
    def _tx(self, what: str) -> Iterator[None]:
        """One transaction: commit on success, roll back on any exception."""
        if self.read_only:
            raise MemoryStoreError(f"{what}: the memory was opened read-only")
        with self._lock:
            self._check_open()
            with self._translate(what):
                self._conn.execute("BEGIN TRANSACTION")
            try:
                with self._translate(what):
                    yield
                    self._conn.execute("COMMIT")
                self.changes += 1
            except BaseException:
                try:
                    self._conn.execute("ROLLBACK")
                except duckdb.Error:
                    pass  # the transaction is already aborted
                raise

    def _check_open(self) -> None:
        if self._closed:
            raise MemoryStoreError("the memory store is closed; open it again")

    def _rows(self, sql: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        with self._lock, self._translate("reading the memory"):
            self._check_open()
            cur = self._conn.execute(sql, list(params))
            cols = [d[0] for d in cur.description]
            return [dict(zip(cols, r)) for r in cur.fetchall()]

    def _one(self, sql: str, params: Sequence[Any] = ()) -> tuple[Any, ...]:
        with self._lock, self._translate("reading the memory"):
            self._check_open()
            rows = self._conn.execute(sql, list(params)).fetchall()
        row = rows[0] if rows else None
        if row is None:
            raise MemoryStoreError(f"query returned no row: {sql}")
        return row

    # ------------------------------------------------------------------ campaigns and runs
    def put_campaign(self, rec: CampaignRecord) -> None:
        """Insert or replace a campaign (its status/priority/config are updated)."""
        with self._tx(f"storing campaign {rec.campaign_id!r}"):
            self._conn.execute(
                """INSERT INTO campaigns (campaign_id, name, status, priority, config, created_at, updated_at)
                   VALUES (?, ?, ?, ?, ?, ?, ?)
                   ON CONFLICT (campaign_id) DO UPDATE SET name = excluded.name,
                     status = excluded.status, priority = excluded.priority,
                     config = excluded.config, updated_at = excluded.updated_at""",
                [rec.campaign_id, rec.name, rec.status, rec.priority, _json(rec.config),
                 rec.created_at, rec.updated_at],
            )

    def set_campaign_status(self, campaign_id: str, status: str) -> None:
        with self._tx(f"updating campaign {campaign_id!r}"):
            n = self._conn.execute(
                "UPDATE campaigns SET status = ?, updated_at = ? WHERE campaign_id = ? RETURNING 1",
                [status, utcnow(), campaign_id],
            ).fetchall()
            if not n:
                raise MemoryStoreError(f"unknown campaign {campaign_id!r}; store it with put_campaign first")

    def get_campaign(self, campaign_id: str) -> CampaignRecord | None:
        rows = self._rows("SELECT * FROM campaigns WHERE campaign_id = ?", [campaign_id])
        return self._campaign(rows[0]) if rows else None

    def list_campaigns(self, status: str | None = None) -> list[CampaignRecord]:
        """Campaigns, highest priority first, then oldest first."""
        where, params = ("WHERE status = ?", [status]) if status is not None else ("", [])
        rows = self._rows(f"SELECT * FROM campaigns {where} ORDER BY priority DESC, created_at, campaign_id", params)
        return [self._campaign(r) for r in rows]

    @staticmethod
    def _campaign(r: dict[str, Any]) -> CampaignRecord:
        return CampaignRecord(
            campaign_id=r["campaign_id"], name=r["name"], status=r["status"],
            priority=r["priority"] or 0, config=json.loads(r["config"]) if r["config"] else {},
            created_at=r["created_at"], updated_at=r["updated_at"] or r["created_at"],
        )

    _PUT_RUN = """INSERT INTO runs (run_id, campaign_id, object_name, condition, seed, status, bounds,
                                     similar_object, similar_distance, setup, bo_state, created_at,
                                     updated_at, status_reason)
                   VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)
                   ON CONFLICT (run_id) DO UPDATE SET campaign_id = excluded.campaign_id,
                     object_name = excluded.object_name, condition = excluded.condition,
                     seed = excluded.seed, status = excluded.status, bounds = excluded.bounds,
                     similar_object = excluded.similar_object,
                     similar_distance = excluded.similar_distance, setup = excluded.setup,
                     bo_state = excluded.bo_state, updated_at = excluded.updated_at,
                     status_reason = excluded.status_reason"""

    @staticmethod
    def _run_row(rec: RunRecord) -> list[Any]:
        return [rec.run_id, rec.campaign_id, rec.object_name, rec.condition, rec.seed, rec.status,
                _bounds_json(rec.bounds), rec.similar_object, rec.similar_distance,
                _json(rec.setup), _json(rec.bo_state), rec.created_at, rec.updated_at, rec.status_reason]

    def put_run(self, rec: RunRecord) -> None:
        """Insert or replace a run (every field but ``run_id`` and ``created_at`` is updated)."""
        self.put_runs([rec])

    def put_runs(self, recs: Sequence[RunRecord]) -> None:
        """:meth:`put_run` of several runs in one transaction (the loop's runs started in one step)."""
        if not recs:
            return
        what = f"storing run {recs[0].run_id!r}" if len(recs) == 1 else f"storing {len(recs)} runs"
        with self._tx(what):
            if len(recs) == 1:
                self._conn.execute(self._PUT_RUN, self._run_row(recs[0]))
            else:  # one statement (executemany of an upsert costs ~20 ms a row in DuckDB)
                cols = [list(c) for c in zip(*[self._run_row(r) for r in recs])]
                sql = self._PUT_RUN.replace(
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    "SELECT " + ", ".join(["unnest(?)"] * len(cols)))
                self._conn.execute(sql, cols)

    def end_campaign(self, campaign_id: str, status: str, run_status: str, reason: str | None,
                     new_runs: Sequence[RunRecord] = ()) -> int:
        """End a campaign in **one** transaction (cancel: issue 17, finding 6): the campaign's
        status, every one of its unfinished runs' status (``run_status``, ``reason``; their BO
        snapshots are kept), and the rows of runs that never started (``new_runs``, inserted
        with one statement). A crash leaves either all of it or none. Returns the runs updated."""
        now = utcnow()
        with self._tx(f"ending campaign {campaign_id!r}"):
            n = self._conn.execute(
                "UPDATE campaigns SET status = ?, updated_at = ? WHERE campaign_id = ? RETURNING 1",
                [status, now, campaign_id]).fetchall()
            if not n:
                raise MemoryStoreError(f"unknown campaign {campaign_id!r}; store it with put_campaign first")
            updated = self._conn.execute(
                "UPDATE runs SET status = ?, status_reason = ?, updated_at = ? WHERE campaign_id = ? "
                "AND status NOT IN ('done', 'aborted', 'cancelled') RETURNING 1",
                [run_status, reason, now, campaign_id]).fetchall()
            if new_runs:
                cols = list(zip(*[(r.run_id, r.campaign_id, r.object_name, r.condition, r.seed, r.status,
                                   r.status_reason, r.created_at, r.updated_at) for r in new_runs]))
                self._conn.execute(
                    """INSERT INTO runs (run_id, campaign_id, object_name, condition, seed, status,
                                         status_reason, created_at, updated_at)
                       SELECT unnest(?), unnest(?), unnest(?), unnest(?), unnest(?), unnest(?),
                              unnest(?), unnest(?), unnest(?)""",
                    [list(c) for c in cols])
        return len(updated) + len(new_runs)

    def set_run_status(self, run_id: str, status: str, run_state: dict[str, Any] | None = None,
                       reason: str | None = None) -> None:
        """Change a run's status, its ``status_reason`` (``reason``; None clears it) and, if
        given, its BO state snapshot, in one transaction."""
        with self._tx(f"updating run {run_id!r}"):
            if run_state is None:
                n = self._conn.execute(
                    "UPDATE runs SET status = ?, status_reason = ?, updated_at = ? WHERE run_id = ? RETURNING 1",
                    [status, reason, utcnow(), run_id]).fetchall()
            else:
                n = self._conn.execute(
                    "UPDATE runs SET status = ?, status_reason = ?, bo_state = ?, updated_at = ? "
                    "WHERE run_id = ? RETURNING 1",
                    [status, reason, _json(run_state), utcnow(), run_id]).fetchall()
            if not n:
                raise MemoryStoreError(f"unknown run {run_id!r}; store it with put_run first")

    def get_run(self, run_id: str) -> RunRecord | None:
        rows = self._rows("SELECT * FROM runs WHERE run_id = ?", [run_id])
        return self._run(rows[0]) if rows else None

    def list_runs(self, campaign_id: str | None = None, status: str | None = None,
                  object_name: str | None = None) -> list[RunRecord]:
        """Runs filtered by campaign / status / object, ordered by creation then id."""
        conds, params = [], []
        for col, v in (("campaign_id", campaign_id), ("status", status), ("object_name", object_name)):
            if v is not None:
                conds.append(f"{col} = ?")
                params.append(v)
        where = ("WHERE " + " AND ".join(conds)) if conds else ""
        rows = self._rows(f"SELECT * FROM runs {where} ORDER BY created_at, run_id", params)
        return [self._run(r) for r in rows]

    @staticmethod
    def _run(r: dict[str, Any]) -> RunRecord:
        return RunRecord(
            run_id=r["run_id"], campaign_id=r["campaign_id"], object_name=r["object_name"],
            condition=r["condition"], seed=r["seed"], status=r["status"],
            bounds=_bounds_load(r["bounds"]), similar_object=r["similar_object"],
            similar_distance=r["similar_distance"],
            setup=json.loads(r["setup"]) if r.get("setup") else None,
            status_reason=r.get("status_reason"),
            bo_state=json.loads(r["bo_state"]) if r["bo_state"] else None,
            created_at=r["created_at"] or r["updated_at"], updated_at=r["updated_at"],
        )

    # ------------------------------------------------------------------ episodic memory
    def record_evaluation(self, rec: EvaluationRecord, run_state: dict[str, Any] | None = None) -> bool:
        """Store one evaluation and, in the same transaction, the run's new BO state snapshot.

        Idempotent on ``(run_id, iteration, attempt_id)``: a second write of the same key stores
        nothing (neither row nor state) and returns False; the first returns True. The run must
        exist (:meth:`put_run`), else :class:`MemoryStoreError` and nothing is written.
        """
        return self.record_evaluations([(rec, run_state)])[0]

    def record_evaluations(
        self, items: Sequence[tuple[EvaluationRecord, dict[str, Any] | None]]
    ) -> list[bool]:
        """Store several evaluations, each with the BO state snapshot after its tell, in ONE transaction.

        ``items``: ``[(record, run_state), ...]`` in the order the results were told. Equivalent to
        calling :meth:`record_evaluation` on each item in order, with the same guarantees, but
        all-or-nothing and much cheaper per evaluation (one commit, one multi-row INSERT, one
        UPDATE of the runs' snapshots):

        - idempotent on ``(run_id, iteration, attempt_id)``: an item whose key is already stored
          (or appears earlier in ``items``) stores nothing, neither row nor state, and gets False;
        - a run's snapshot becomes the ``run_state`` of its last inserted item that has one;
        - every run must exist (:meth:`put_run`), else :class:`MemoryStoreError` and nothing at all
          is written.

        Returns one bool per item: True when its row was inserted.
        """
        items = list(items)
        if not items:
            return []
        recs = [rec for rec, _ in items]
        if len(recs) == 1:
            r0 = recs[0]
            what = f"recording evaluation (run {r0.run_id!r}, iteration {r0.iteration}, attempt {r0.attempt_id})"
        else:
            what = f"recording {len(recs)} evaluations (runs {sorted({r.run_id for r in recs})[:5]}...)"
        # a key repeated within the batch: only its first occurrence may be inserted
        first: dict[tuple[str, int, int], int] = {}
        for i, rec in enumerate(recs):
            first.setdefault((rec.run_id, rec.iteration, rec.attempt_id), i)
        candidates = sorted(first.values())
        rows = [self._episodic_values(recs[i]) for i in candidates]
        run_ids = sorted({rec.run_id for rec in recs})
        inserted = [False] * len(recs)
        with self._tx(what):
            known = {r[0] for r in self._conn.execute(
                f"SELECT run_id FROM runs WHERE run_id IN ({', '.join('?' for _ in run_ids)})", run_ids).fetchall()}
            missing = [r for r in run_ids if r not in known]
            if missing:
                raise MemoryStoreError(f"{what}: unknown run {missing[0]!r}; store it with put_run first")
            stored = set()
            for k in range(0, len(rows), _INSERT_CHUNK):
                chunk = rows[k:k + _INSERT_CHUNK]
                stored.update(tuple(r) for r in self._conn.execute(
                    f"INSERT INTO episodic ({_EPISODIC_COL_LIST}) VALUES {', '.join([_EPISODIC_MARKS] * len(chunk))} "
                    "ON CONFLICT DO NOTHING RETURNING run_id, iteration, attempt_id",
                    [v for row in chunk for v in row]).fetchall())
            states: dict[str, dict[str, Any]] = {}
            for i in candidates:
                rec = recs[i]
                if (rec.run_id, rec.iteration, rec.attempt_id) in stored:
                    inserted[i] = True
                    if items[i][1] is not None:
                        states[rec.run_id] = items[i][1]  # later items of the run win
            for i, rec in enumerate(recs):
                if not inserted[i]:
                    self._warn_if_different(rec, what)
            if states:
                now = utcnow()
                vals = [v for run_id, st in states.items() for v in (run_id, _json(st), now)]
                self._conn.execute(
                    "UPDATE runs SET bo_state = v.bo_state, updated_at = v.updated_at FROM (VALUES "
                    + ", ".join("(?, ?, ?)" for _ in states)
                    + ") AS v(run_id, bo_state, updated_at) WHERE runs.run_id = v.run_id",
                    vals)
        return inserted

    def _warn_if_different(self, rec: EvaluationRecord, what: str) -> None:
        """A result not inserted because its key is stored: warn when its score differs."""
        prev = self._conn.execute(
            "SELECT score, status FROM episodic WHERE run_id = ? AND iteration = ? AND attempt_id = ?",
            [rec.run_id, rec.iteration, rec.attempt_id]).fetchall()
        if prev and prev[0] != (rec.score, rec.outcome.status.value):
            log.warning("%s: (run %r, iteration %d, attempt %d) already stored with score %s (%s); the new "
                        "score %s (%s) is ignored", what, rec.run_id, rec.iteration, rec.attempt_id,
                        prev[0][0], prev[0][1], rec.score, rec.outcome.status.value)

    @staticmethod
    def _episodic_values(rec: EvaluationRecord) -> list[Any]:
        """The episodic row of ``rec``, in :data:`_EPISODIC_COLS` order."""
        o = rec.outcome
        return [
            rec.campaign_id, rec.run_id, rec.object_name, rec.condition, rec.phase.value,
            rec.iteration, rec.attempt_id, *(rec.params[n] for n in PARAM_NAMES), rec.score,
            [a.value for a in o.attempts], [a.status.value for a in o.attempts],
            _json([a.model_dump(mode="json") for a in o.attempts]), rec.seed,
            o.settings_fingerprint or (rec.sim_settings.fingerprint() if rec.sim_settings else None),
            _json(rec.sim_settings.model_dump(mode="json")) if rec.sim_settings else None,
            o.evaluator, rec.worker_id, o.status.value, o.failure_reason, o.cpu_s, o.wall_s,
            rec.created_at,
        ]

    def evaluations(self, run_id: str | None = None, object_name: str | None = None,
                    phases: Sequence[EvalPhase | str] | None = None) -> list[EvaluationRecord]:
        """Episodic rows as records, ordered by run, iteration, attempt."""
        conds, params = [], []
        if run_id is not None:
            conds.append("run_id = ?")
            params.append(run_id)
        if object_name is not None:
            conds.append("object_name = ?")
            params.append(object_name)
        if phases is not None:
            conds.append("list_contains(?, phase)")
            params.append([EvalPhase(p).value for p in phases])
        where = ("WHERE " + " AND ".join(conds)) if conds else ""
        rows = self._rows(f"SELECT * FROM episodic {where} ORDER BY run_id, iteration, attempt_id", params)
        return [self._evaluation(r) for r in rows]

    @staticmethod
    def _evaluation(r: dict[str, Any]) -> EvaluationRecord:
        attempts = [AttemptOutcome(**a) for a in json.loads(r["attempts"])] if r["attempts"] else []
        outcome = EvalOutcome(
            status=EvalStatus(r["status"]), score=r["score"], attempts=attempts,
            failure_reason=r["failure_reason"], cpu_s=r["cpu_s"] or 0.0, wall_s=r["wall_s"] or 0.0,
            settings_fingerprint=r["sim_fingerprint"], evaluator=r["evaluator"] or "pybullet",
        )
        return EvaluationRecord(
            campaign_id=r["campaign_id"], run_id=r["run_id"], object_name=r["object_name"],
            condition=r["condition"], phase=EvalPhase(r["phase"]), iteration=r["iteration"],
            attempt_id=r["attempt_id"], params={n: r[n] for n in PARAM_NAMES}, outcome=outcome,
            seed=r["seed"],
            sim_settings=SimSettings.from_stored(json.loads(r["sim_settings"])) if r["sim_settings"] else None,
            worker_id=r["worker_id"], created_at=r["created_at"],
        )

    def search_iterations(self, object_name: str, runs: Sequence[str] | None = None) -> list[SearchIteration]:
        """Scored initial + infill evaluations of ``object_name`` (final repeats and failures
        excluded), each with the bounds its run used, ordered by run, iteration, attempt."""
        params: list[Any] = [object_name]
        extra = ""
        if runs is not None:
            extra = "AND list_contains(?, s.run_id)"
            params.append(list(runs))
        rows = self._rows(
            f"""SELECT s.*, r.bounds AS run_bounds FROM search_iterations s
                LEFT JOIN runs r USING (run_id)
                WHERE s.object_name = ? {extra}
                ORDER BY s.run_id, s.iteration, s.attempt_id""", params)
        default = DEFAULT_SPACE.bounds()
        return [
            SearchIteration(
                run_id=r["run_id"], iteration=r["iteration"], attempt_id=r["attempt_id"],
                phase=EvalPhase(r["phase"]), params={n: r[n] for n in PARAM_NAMES},
                score=r["score"], bounds=_bounds_load(r["run_bounds"]) or default,
            )
            for r in rows
        ]

    # ------------------------------------------------------------------ semantic memory
    def put_asset(self, data: bytes, fmt: str) -> str:
        """Store bytes content-addressed; return their sha256 (idempotent)."""
        sha = hashlib.sha256(data).hexdigest()
        with self._tx(f"storing asset {sha[:12]}"):
            self._put_asset(sha, data, fmt)
        return sha

    def _put_asset(self, sha: str, data: bytes, fmt: str) -> None:
        self._conn.execute(
            "INSERT INTO assets (sha256, format, size_bytes, bytes, created_at) VALUES (?, ?, ?, ?, ?) "
            "ON CONFLICT DO NOTHING", [sha, fmt, len(data), data, utcnow()])

    def get_asset(self, sha256: str) -> bytes:
        """The bytes stored under ``sha256``; :class:`MemoryStoreError` when absent."""
        rows = self._rows("SELECT bytes FROM assets WHERE sha256 = ?", [sha256])
        if not rows:
            raise MemoryStoreError(f"no asset with sha256 {sha256} in {self.path}")
        return bytes(rows[0]["bytes"])

    def has_asset(self, sha256: str) -> bool:
        return bool(self._rows("SELECT 1 FROM assets WHERE sha256 = ?", [sha256]))

    def put_object(self, rec: ObjectRecord, mesh_bytes: bytes | None = None,
                   decomposition_bytes: bytes | None = None, features: Sequence[FeatureRecord] = ()) -> None:
        """Insert or replace an object, storing its mesh (and decomposition) bytes as assets and
        its ``features`` in the same transaction: all of it is stored or none. ``mesh_bytes`` must
        hash to ``rec.spec.mesh_sha256``; every feature must name this object."""
        s = rec.spec
        strays = sorted({f.object_name for f in features} - {s.name})
        if strays:
            raise MemoryStoreError(
                f"object {s.name!r}: features of other objects {strays} passed with it; store those with put_feature")
        if mesh_bytes is not None and hashlib.sha256(mesh_bytes).hexdigest() != s.mesh_sha256:
            raise MemoryStoreError(
                f"object {s.name!r}: mesh bytes do not hash to mesh_sha256 {s.mesh_sha256[:12]}...; "
                "pass the mesh the spec describes")
        if decomposition_bytes is not None and (
            rec.decomposition_sha256 != hashlib.sha256(decomposition_bytes).hexdigest()
        ):
            raise MemoryStoreError(
                f"object {s.name!r}: decomposition bytes do not hash to decomposition_sha256")
        with self._tx(f"storing object {s.name!r}"):
            if mesh_bytes is not None:
                self._put_asset(s.mesh_sha256, mesh_bytes, s.mesh_format)
            if decomposition_bytes is not None and rec.decomposition_sha256:
                self._put_asset(rec.decomposition_sha256, decomposition_bytes, s.mesh_format)
            self._conn.execute("DELETE FROM objects WHERE name = ?", [s.name])
            self._conn.execute(
                """INSERT INTO objects (name, role, family, sibling, mass_kg, friction, mesh_sha256,
                        mesh_format, mesh_path, decomposition_sha256, extents, point_cloud, created_at)
                   VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)""",
                [s.name, s.role.value, s.family, s.sibling, s.mass_kg, s.friction, s.mesh_sha256,
                 s.mesh_format, rec.mesh_path, rec.decomposition_sha256,
                 list(rec.extents) if rec.extents is not None else None,
                 [list(p) for p in rec.point_cloud] if rec.point_cloud is not None else None,
                 rec.created_at])
            for f in features:
                self._insert_feature(f)

    def get_object(self, name: str) -> ObjectRecord:
        """The object called ``name``; :class:`UnknownObjectError` when the memory lacks it."""
        rows = self._rows("SELECT * FROM objects WHERE name = ?", [name])
        if not rows:
            known = [r["name"] for r in self._rows("SELECT name FROM objects ORDER BY name LIMIT 20")]
            raise UnknownObjectError(f"object {name!r} is not in the memory {self.path}; known: {known}")
        return self._object(rows[0])

    def list_objects(self) -> list[ObjectRecord]:
        return [self._object(r) for r in self._rows("SELECT * FROM objects ORDER BY name")]

    @staticmethod
    def _object(r: dict[str, Any]) -> ObjectRecord:
        spec = ObjectSpec(name=r["name"], role=r["role"], family=r["family"], sibling=r["sibling"],
                          mass_kg=r["mass_kg"], friction=r["friction"], mesh_sha256=r["mesh_sha256"],
                          mesh_format=r["mesh_format"])
        return ObjectRecord(
            spec=spec, extents=tuple(r["extents"]) if r["extents"] is not None else None,
            point_cloud=[tuple(p) for p in r["point_cloud"]] if r["point_cloud"] is not None else None,
            mesh_path=r["mesh_path"], decomposition_sha256=r["decomposition_sha256"],
            created_at=r["created_at"])

    def put_feature(self, rec: FeatureRecord) -> None:
        """Insert or replace the ``rec.descriptor`` feature of a known object."""
        with self._tx(f"storing the {rec.descriptor} feature of {rec.object_name!r}"):
            if not self._conn.execute("SELECT 1 FROM objects WHERE name = ?", [rec.object_name]).fetchall():
                raise UnknownObjectError(
                    f"object {rec.object_name!r} is not in the memory; put_object before its features")
            self._insert_feature(rec)

    def _insert_feature(self, rec: FeatureRecord) -> None:
        """Replace the ``rec.descriptor`` feature of its object (caller holds a transaction)."""
        self._conn.execute(
            "DELETE FROM object_features WHERE object_name = ? AND descriptor = ?",
            [rec.object_name, rec.descriptor])
        self._conn.execute(
            """INSERT INTO object_features (object_name, descriptor, model_version, dim, feature, created_at)
               VALUES (?, ?, ?, ?, ?, ?)""",
            [rec.object_name, rec.descriptor, rec.model_version, len(rec.feature),
             list(rec.feature), rec.created_at])

    def get_features(self, descriptor: str, model_version: str | None = None) -> list[FeatureRecord]:
        """All stored features of one descriptor (optionally one model version), by object name."""
        params: list[Any] = [descriptor]
        extra = ""
        if model_version is not None:
            extra = "AND model_version = ?"
            params.append(model_version)
        rows = self._rows(
            f"SELECT * FROM object_features WHERE descriptor = ? {extra} ORDER BY object_name", params)
        return [FeatureRecord(object_name=r["object_name"], descriptor=r["descriptor"],
                              model_version=r["model_version"], feature=list(r["feature"]),
                              created_at=r["created_at"]) for r in rows]

    # ------------------------------------------------------------------ procedural memory
    def put_run_result(self, rec: RunResultRecord) -> None:
        """Insert or replace the optimised parameters and final scores of a finished run."""
        with self._tx(f"storing the result of run {rec.run_id!r}"):
            self._conn.execute("DELETE FROM run_results WHERE run_id = ?", [rec.run_id])
            self._conn.execute(
                f"""INSERT INTO run_results (run_id, campaign_id, object_name, condition,
                        {", ".join(PARAM_NAMES)}, final_scores, final_mean, n_search, created_at)
                    VALUES ({", ".join("?" for _ in range(4 + len(PARAM_NAMES) + 4))})""",
                [rec.run_id, rec.campaign_id, rec.object_name, rec.condition,
                 *(rec.best_params[n] for n in PARAM_NAMES), list(rec.final_scores),
                 rec.final_mean, rec.n_search, rec.created_at])

    def get_run_result(self, run_id: str) -> RunResultRecord | None:
        rows = self._rows("SELECT * FROM run_results WHERE run_id = ?", [run_id])
        return self._run_result(rows[0]) if rows else None

    def runs_with_other_settings(self, settings: SimSettings) -> set[str]:
        """Run ids with at least one evaluation recorded under simulator settings of another
        score level than ``settings`` (``SimSettings.level_fingerprint``: attempts and the time
        limit do not count); evaluations stored without settings are not counted against a run.
        Meta-learning leaves these runs out for a target measured under ``settings``."""
        want = settings.level_fingerprint()
        rows = self._rows("SELECT DISTINCT run_id, sim_settings FROM episodic WHERE sim_settings IS NOT NULL")
        return {r["run_id"] for r in rows
                if SimSettings.from_stored(json.loads(r["sim_settings"])).level_fingerprint() != want}

    def run_results(self, object_name: str | None = None) -> list[RunResultRecord]:
        where, params = ("WHERE object_name = ?", [object_name]) if object_name else ("", [])
        return [self._run_result(r) for r in self._rows(f"SELECT * FROM run_results {where} ORDER BY run_id", params)]

    @staticmethod
    def _run_result(r: dict[str, Any]) -> RunResultRecord:
        return RunResultRecord(
            run_id=r["run_id"], campaign_id=r["campaign_id"], object_name=r["object_name"],
            condition=r["condition"], best_params={n: r[n] for n in PARAM_NAMES},
            final_scores=list(r["final_scores"]), final_mean=r["final_mean"],
            n_search=r["n_search"], created_at=r["created_at"])

    def put_reduced_bounds(self, rec: ReducedBoundsRecord) -> int:
        """Append reduced bounds with provenance (history is kept); return the new ``bounds_id``."""
        with self._tx(f"storing reduced bounds of {rec.object_name!r}"):
            row = self._conn.execute(
                """INSERT INTO reduced_bounds (object_name, method, bounds, source_bounds, source_runs,
                        n_total, n_best, provenance, code_version, created_at)
                   VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING bounds_id""",
                [rec.object_name, rec.method, _bounds_json(rec.bounds), _bounds_json(rec.source_bounds),
                 list(rec.source_runs), rec.n_total, rec.n_best, _json(rec.provenance),
                 rec.code_version, rec.created_at]).fetchall()
        if not row:
            raise MemoryStoreError("storing reduced bounds returned no id")
        return int(row[0][0])

    def latest_reduced_bounds(self, object_name: str, method: str | None = None) -> ReducedBoundsRecord | None:
        """The most recent reduced bounds of an object (of one method, or of any)."""
        params: list[Any] = [object_name]
        extra = ""
        if method is not None:
            extra = "AND method = ?"
            params.append(method)
        rows = self._rows(
            f"""SELECT * FROM reduced_bounds WHERE object_name = ? {extra}
                ORDER BY created_at DESC, bounds_id DESC LIMIT 1""", params)
        if not rows:
            return None
        r = rows[0]
        return ReducedBoundsRecord(
            bounds_id=r["bounds_id"], object_name=r["object_name"], method=r["method"],
            bounds=_bounds_load(r["bounds"]) or {}, source_bounds=_bounds_load(r["source_bounds"]) or {},
            source_runs=list(r["source_runs"]), n_total=r["n_total"], n_best=r["n_best"],
            provenance=json.loads(r["provenance"]), code_version=r["code_version"],
            created_at=r["created_at"])

    # ------------------------------------------------------------------ read-only access
    def sandbox(self, memory_limit: str = QUERY_MEMORY_LIMIT, max_temp: str = QUERY_MAX_TEMP) -> None:
        """Lock this process's DuckDB database down for user SQL (the coordinator calls it once at
        start): no file, URL or other-database access (``enable_external_access=false``), no
        extension installed or loaded on demand, no Python-variable scans, a ``memory_limit``
        and a cap on spilled temporary files, and the configuration **locked** so that no
        statement can change it back. Every connection of the database is affected (DuckDB's
        settings are per database): after it, :meth:`export` (``COPY ... TO``) fails, so the
        coordinator never exports; ``farm memory export`` opens the file in its own process.
        Idempotent."""
        with self._lock:
            self._check_open()
            if self._sandboxed:
                return
            with self._translate("locking the memory's query configuration"):
                for stmt in (
                    "SET enable_external_access = false",
                    "SET autoinstall_known_extensions = false",
                    "SET autoload_known_extensions = false",
                    "SET python_enable_replacements = false",
                    f"SET memory_limit = '{_size(memory_limit)}'",
                    f"SET max_temp_directory_size = '{_size(max_temp)}'",
                    "SET lock_configuration = true",
                ):
                    self._conn.execute(stmt)
            self._sandboxed = True

    def query(
        self, sql: str, limit: int = 1000, *, timeout_s: float | None = QUERY_TIMEOUT_S
    ) -> tuple[list[str], list[tuple[Any, ...]], bool]:
        """Run one read-only statement; return ``(columns, rows, truncated)``.

        Only a single ``SELECT`` (including ``WITH ...``, ``VALUES``, ``FROM t``) is accepted,
        decided by DuckDB's own parser, reading only the memory's own tables and views (CTE
        names count only inside their scope); anything else raises :class:`ReadOnlyQueryError`.
        It runs on a connection of its own (a cursor: never the connection, nor the lock, that
        records results) inside a ``READ ONLY`` transaction, and is interrupted after
        ``timeout_s`` seconds (:class:`QueryTimeoutError`; ``None``: no limit). At most ``limit``
        rows come back (1 <= limit <= 1,000,000); ``truncated`` says more existed. The file
        system, network and configuration are closed by :meth:`sandbox` (the coordinator's).
        """
        if not isinstance(limit, int) or not 1 <= limit <= MAX_QUERY_ROWS:
            raise ReadOnlyQueryError(f"limit must be an integer in 1..{MAX_QUERY_ROWS}, got {limit!r}")
        if not isinstance(sql, str) or len(sql) > MAX_QUERY_CHARS:
            raise ReadOnlyQueryError(f"the query is longer than {MAX_QUERY_CHARS} characters; shorten it")
        try:
            stmts = duckdb.extract_statements(sql)
        except duckdb.Error as e:
            raise ReadOnlyQueryError(f"the query does not parse: {e}") from e
        if len(stmts) != 1:
            raise ReadOnlyQueryError(f"give exactly one statement; got {len(stmts)}")
        st = stmts[0]
        if st.type != duckdb.StatementType.SELECT:
            raise ReadOnlyQueryError(
                f"only read-only SELECT queries are allowed; this is a {st.type.name} statement")
        with self._lock:  # only to make the cursor; the query runs without the recording lock
            self._check_open()
            with self._translate("opening a query connection"):
                cur = self._conn.cursor()
        timer = None
        timed_out = threading.Event()
        if timeout_s is not None:
            def stop() -> None:
                timed_out.set()
                with contextlib.suppress(Exception):
                    cur.interrupt()

            timer = threading.Timer(timeout_s, stop)
            timer.daemon = True
            timer.start()
        try:
            try:
                cur.execute("BEGIN TRANSACTION READ ONLY")
                self._check_sources(st.query, cur)
                rel = cur.sql(st.query)
                cols = list(rel.columns)
                rows = rel.limit(limit + 1).fetchall()
            except duckdb.Error as e:
                if timed_out.is_set() or isinstance(e, duckdb.InterruptException):
                    raise QueryTimeoutError(
                        f"the query ran longer than the time limit of {timeout_s:g} s and was stopped; "
                        "narrow it (WHERE, LIMIT, fewer joins) or aggregate in smaller steps") from None
                if isinstance(e, duckdb.OutOfMemoryException):
                    raise ReadOnlyQueryError(
                        f"the query needed more memory than the query memory limit; narrow it ({e})") from None
                raise ReadOnlyQueryError(f"the query failed: {e}") from e
        finally:
            if timer is not None:
                timer.cancel()
            with contextlib.suppress(Exception):
                cur.execute("ROLLBACK")
            with contextlib.suppress(Exception):
                cur.close()
        truncated = len(rows) > limit
        return cols, rows[:limit], truncated

    def _check_sources(self, sql: str, conn: duckdb.DuckDBPyConnection | None = None) -> None:
        """Refuse a SELECT that reads anything but the memory's tables/views, CTEs in scope,
        generators and metadata: no ``read_csv``/``read_text``/``glob``, no ``FROM
        'file.parquet'`` or URL (DuckDB replacement scans), no other attached catalog. Decided on
        DuckDB's parse tree. A CTE name is a table only inside the query node that defines it
        (and its subqueries): ``SELECT * FROM 'x.csv' WHERE EXISTS (WITH "x.csv" AS (...) ...)``
        is refused (issue 17, finding 2). A second line behind :meth:`sandbox`."""
        c = conn if conn is not None else self._conn
        try:
            raw = c.execute("SELECT json_serialize_sql(?)", [sql]).fetchall()[0][0]
            tree = json.loads(raw)
        except (duckdb.Error, ValueError) as e:
            raise ReadOnlyQueryError(f"the query could not be analysed: {e}") from e
        if tree.get("error"):
            raise ReadOnlyQueryError(f"the query could not be analysed: {tree.get('error_message', tree)}")
        rels = self._relations(c)
        known = {k.lower() for k in rels}
        catalog = str(c.execute("SELECT current_database()").fetchall()[0][0]).lower()
        for n, scope in _walk_scoped(tree["statements"]):
            kind = n.get("type")
            if n.get("class") == "FUNCTION" and str(n.get("function_name", "")).lower() in QUERY_FORBIDDEN_FUNCTIONS:
                raise ReadOnlyQueryError(f"{n['function_name']}() changes state; it is not allowed in a memory query")
            if kind == "TABLE_FUNCTION":
                name = str((n.get("function") or {}).get("function_name", "?")).lower()
                if name not in QUERY_TABLE_FUNCTIONS:
                    raise ReadOnlyQueryError(
                        f"table function {name}() is not allowed in a memory query (only "
                        f"{', '.join(sorted(QUERY_TABLE_FUNCTIONS))}); query the memory's tables and views")
            elif kind == "BASE_TABLE":
                name = str(n.get("table_name", ""))
                schema = str(n.get("schema_name", "")).lower()
                cat = str(n.get("catalog_name", "")).lower()
                if cat not in ("", catalog) or schema not in QUERY_SCHEMAS:
                    raise ReadOnlyQueryError(
                        f"{cat + '.' if cat else ''}{schema}.{name} is outside the memory; "
                        "query its own tables and views")
                if schema in ("", "main") and name.lower() not in known and (schema or name.lower() not in scope):
                    raise ReadOnlyQueryError(
                        f"no table or view {name[:200]!r} in the memory (files and URLs cannot be read by "
                        f"a memory query); known: {sorted(rels)}")

    @contextmanager
    def reading_snapshot(self) -> Iterator[tuple[dict[str, _TableStream], dict[str, int]]]:
        """One consistent point of the whole memory, for copying it: inside the ``with``, ONE
        ``READ ONLY`` transaction on a connection of its own (a cursor: never the recording
        connection nor its lock, so recording goes on meanwhile) is open, and this yields
        ``({table: stream}, {sequence: last value})``. A stream is read by another DuckDB database
        through the Arrow C stream interface (``con.register(name, stream)``: no pandas or
        pyarrow, and DuckDB converts the rows without the GIL) and has ``columns``. What the live
        copy and the online backup write (:mod:`memory.live`): no run is ever ahead of its rows.
        The tables are those of :meth:`relations` (what ``farm query`` may read)."""
        with self._lock:
            self._check_open()
            with self._translate("opening a snapshot connection"):
                cur = self._conn.cursor()
        try:
            with self._translate("reading a snapshot of the memory"):
                cur.execute("BEGIN TRANSACTION READ ONLY")
                names = [n for n, kind in self._relations(cur).items() if kind == "table"]
                seqs = {str(r[0]): int(r[1]) for r in cur.execute(
                    "SELECT sequence_name, last_value FROM duckdb_sequences() "
                    "WHERE database_name = current_database() AND last_value IS NOT NULL").fetchall()}
                streams = {n: _TableStream(cur, n) for n in names}
            with self._translate("reading a snapshot of the memory"):
                yield streams, seqs
        finally:
            with contextlib.suppress(Exception):
                cur.execute("ROLLBACK")
            with contextlib.suppress(Exception):
                cur.close()

    @property
    def _catalog(self) -> str:
        rows = self._conn.execute("SELECT current_database()").fetchall()
        return str(rows[0][0]).lower()

    def relations(self) -> dict[str, Literal["table", "view"]]:
        """Every table and view of the memory (what :meth:`export` accepts)."""
        rows = self._rows(
            """SELECT table_name, table_type FROM information_schema.tables
               WHERE table_catalog = current_database() ORDER BY table_name""")
        return {r["table_name"]: ("view" if r["table_type"] == "VIEW" else "table") for r in rows}

    @staticmethod
    def _relations(c: duckdb.DuckDBPyConnection) -> dict[str, str]:
        rows = c.execute(
            """SELECT table_name, table_type FROM information_schema.tables
               WHERE table_catalog = current_database() ORDER BY table_name""").fetchall()
        return {r[0]: ("view" if r[1] == "VIEW" else "table") for r in rows}

    def export(self, relation: str, out: str | Path, fmt: Literal["parquet", "csv"] = "parquet",
               overwrite: bool = False) -> int:
        """Write a table or view to a Parquet or CSV file with DuckDB ``COPY``; return the row count."""
        known = self.relations()
        if relation not in known:
            raise MemoryStoreError(f"no table or view {relation!r}; choose one of {sorted(known)}")
        if fmt not in ("parquet", "csv"):
            raise MemoryStoreError(f"unknown export format {fmt!r}; use 'parquet' or 'csv'")
        out = Path(out)
        if out.exists() and not overwrite:
            raise MemoryStoreError(f"{out} exists; remove it or pass overwrite=True (--force)")
        if not out.parent.is_dir():
            raise MemoryStoreError(f"directory {out.parent} does not exist")
        target = str(out).replace("'", "''")
        opts = "FORMAT parquet" if fmt == "parquet" else "FORMAT csv, HEADER true"
        with self._lock, self._translate(f"exporting {relation} to {out}"):
            self._check_open()
            self._conn.execute(f"COPY (SELECT * FROM \"{relation}\") TO '{target}' ({opts})")
            n = self._conn.execute(f"SELECT count(*) FROM \"{relation}\"").fetchall()
        return int(n[0][0])
