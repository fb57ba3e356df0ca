"""The live copy and online backups: a consistent, read-only copy of the memory that any DuckDB
client can open while the coordinator holds the file (DuckDB lets no other process open it).

- :func:`write_snapshot` ``(store, dest)`` reads every table in one ``READ ONLY`` transaction
  (:meth:`MemoryStore.reading_snapshot`: a cursor, never the recording connection or its lock;
  the rows pass as Arrow C streams, converted by DuckDB without the GIL) and
  writes them into a fresh memory file with the same schema (tables, views, sequences, migration
  history), next to ``dest``, then renames it over ``dest`` (``os.replace``): a reader opens the
  old file or the new one, never half of one. The copy is a bofarm memory itself: it opens with
  ``MemoryStore.open(path, read_only=True)``, ``farm report`` reads it, and a backup of it can be
  resumed from.
- :class:`LiveCopy` keeps ``farm.live.duckdb`` (:func:`live_path`) beside ``farm.duckdb``: a
  thread that rewrites it when the memory changed, at most every ``interval_s`` seconds and never
  more than ``max_load`` of one core on average (the wait after a snapshot is at least
  ``duration * (1 - max_load) / max_load``). Each refresh reads one snapshot the same way but
  copies only what changed into a private mirror (``.farm.live.duckdb.work/``: the new rows of
  the append-only tables, the small tables whole), then copies the mirror's file beside the live
  copy and renames it over it.
- :func:`copy_file` copies a closed DuckDB file (the live copy) to a backup atomically.

The copy holds the memory's tables and views and nothing else: no DuckDB settings, secrets or
other catalogs; exactly what ``farm query`` may read. It keeps the memory file's permission bits.

Imports ``shared``, ``memory`` and ``duckdb`` only.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from shared.errors import MemoryStoreError

if TYPE_CHECKING:  # pragma: no cover
    from memory.store import MemoryStore

log = logging.getLogger(__name__)

#: seconds between refreshes of the live copy (``farm coordinator --live-copy-interval``)
LIVE_COPY_INTERVAL_S = 2.0
#: the live copy uses at most this fraction of one core on average (it waits longer after a slow snapshot)
LIVE_COPY_MAX_LOAD = 0.2


def live_path(db: str | Path) -> Path:
    """The live copy of memory ``db``: ``farm.duckdb`` -> ``farm.live.duckdb`` (same directory)."""
    db = Path(db)
    return db.with_name(db.stem + ".live.duckdb")


@dataclass(frozen=True)
class SnapshotInfo:
    """One snapshot written: where, when (epoch seconds), how long it took, and its row counts."""

    path: Path
    taken_at: float
    seconds: float
    rows: dict[str, int]


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):  # not every file system lets a directory be fsynced
        _fsync(path)


def _tmp_beside(dest: Path) -> Path:
    return dest.with_name(f".{dest.name}.{os.getpid()}.{threading.get_ident()}.tmp")


def _publish(tmp: Path, dest: Path, mode: int | None) -> None:
    """fsync ``tmp``, give it ``mode``, rename it over ``dest`` (atomic), fsync the directory."""
    if mode is not None:
        os.chmod(tmp, mode)
    _fsync(tmp)
    os.replace(tmp, dest)
    _fsync_dir(dest.parent)


def make_template(directory: Path) -> Path:
    """An empty memory file with the current schema (the start of every snapshot), in ``directory``."""
    from memory.store import MemoryStore

    tpl = directory / "template.duckdb"
    MemoryStore.open(tpl).close()
    return tpl


def write_snapshot(store: MemoryStore, dest: str | Path, *, template: Path | None = None,
                   mode: int | None = None) -> SnapshotInfo:
    """Write a consistent copy of ``store`` to ``dest``, replacing it atomically.

    ``template``: an empty memory (:func:`make_template`) to start from (made, and removed, here
    when not given); ``mode``: the copy's permission bits (default: the memory file's). Raises
    :class:`MemoryStoreError` (nothing is left behind: ``dest`` is the old copy or absent)."""
    import duckdb

    dest = Path(dest)
    t0 = time.monotonic()
    if not dest.parent.is_dir():
        raise MemoryStoreError(f"directory {dest.parent} does not exist; create it first")
    if dest.resolve() == Path(store.path).resolve():
        raise MemoryStoreError(f"{dest} is the memory file itself; give another path")
    own_tpl = None
    if template is None:
        own_tpl = Path(tempfile.mkdtemp(prefix="bofarm-snap-"))
        template = make_template(own_tpl)
    if mode is None:
        with contextlib.suppress(OSError):
            mode = os.stat(store.path).st_mode & 0o777
    taken_at = time.time()
    tmp = _tmp_beside(dest)
    rows: dict[str, int] = {}
    try:
        shutil.copyfile(template, tmp)
        con = duckdb.connect(str(tmp))  # a database of its own: the memory's sandbox is not involved
        try:
            con.execute("SET threads = 1")  # the copy is not in a hurry; the coordinator's cores are
            have = {r[0] for r in con.execute(
                "SELECT table_name FROM information_schema.tables WHERE table_type = 'BASE TABLE'").fetchall()}
            with store.reading_snapshot() as (tables, sequences):
                extra = sorted(set(tables) - have)
                if extra:
                    raise MemoryStoreError(f"the memory has tables this bofarm's schema lacks ({extra}); "
                                           "upgrade bofarm before copying it")
                con.execute("BEGIN TRANSACTION")
                con.execute("DELETE FROM schema_version")
                for name, stream in tables.items():
                    names = ", ".join(f'"{c}"' for c in stream.columns)
                    con.register("_bofarm_snapshot_src", stream)
                    try:
                        con.execute(f'INSERT INTO "{name}" ({names}) SELECT {names} FROM _bofarm_snapshot_src')
                    finally:
                        con.unregister("_bofarm_snapshot_src")
                    rows[name] = int(con.execute(f'SELECT count(*) FROM "{name}"').fetchall()[0][0])
            for seq, last in sequences.items():
                if last > 0:  # the copy's sequence goes on after the source's (a restored backup inserts)
                    con.execute(f"SELECT nextval('{seq.replace(chr(39), '')}') FROM range(?)", [last])
            con.execute("COMMIT")
            con.execute("CHECKPOINT")
        finally:
            con.close()
        _publish(tmp, dest, mode)
    except duckdb.Error as e:
        raise MemoryStoreError(f"writing a copy of the memory to {dest} failed: {e}") from e
    except OSError as e:
        raise MemoryStoreError(f"writing a copy of the memory to {dest} failed: {e}") from e
    finally:
        for p in (tmp, tmp.with_name(tmp.name + ".wal")):
            with contextlib.suppress(OSError):
                p.unlink()
        if own_tpl is not None:
            shutil.rmtree(own_tpl, ignore_errors=True)
    return SnapshotInfo(path=dest, taken_at=taken_at, seconds=time.monotonic() - t0, rows=rows)


def copy_file(src: str | Path, dest: str | Path) -> float:
    """Copy the closed DuckDB file ``src`` (a live copy: replaced by rename, never written in
    place) to ``dest`` atomically: one open file is read whole, so a refresh of ``src`` during the
    copy does not mix two snapshots. Returns the modification time of what was copied (epoch
    seconds: when that snapshot was written). Raises :class:`MemoryStoreError`."""
    src, dest = Path(src), Path(dest)
    tmp = _tmp_beside(dest)
    try:
        with src.open("rb") as f, tmp.open("wb") as out:
            shutil.copyfileobj(f, out, 1 << 20)
            st = os.fstat(f.fileno())
        _publish(tmp, dest, st.st_mode & 0o777)
    except OSError as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise MemoryStoreError(f"copying {src} to {dest} failed: {e}") from e
    return st.st_mtime


#: tables the memory only ever appends to (no UPDATE, no DELETE): the live copy takes only
#: their new rows (by row id; a count that does not add up reloads the table whole)
APPEND_ONLY = frozenset({"episodic", "assets"})


class _Mirror:
    """The live copy's private memory file (kept open), brought up to date from one snapshot
    of the memory by copying what changed: the rows the :data:`APPEND_ONLY` tables gained since
    the last update, every other table whole (they are small: campaigns, runs, results, objects,
    bounds). All in one transaction of the mirror, then checkpointed, so that its file is whole and
    quiet between updates and can be copied as it is. Any failure: the mirror is thrown away and
    rebuilt from the template at the next update."""

    def __init__(self, directory: Path, template: Path) -> None:
        import duckdb

        self.path = directory / "mirror.duckdb"
        shutil.copyfile(template, self.path)
        self.con = duckdb.connect(str(self.path))
        self.con.execute("SET threads = 1")  # the copy is not in a hurry; the coordinator's cores are
        self.tables = {r[0] for r in self.con.execute(
            "SELECT table_name FROM information_schema.tables WHERE table_type = 'BASE TABLE'").fetchall()}
        self._copied: dict[str, tuple[int, int]] = {}  # table -> (rows, last row id) in the mirror
        self._sequences: dict[str, int] = {}  # sequence -> last value in the mirror

    def _insert(self, name: str, stream: Any) -> None:
        names = ", ".join(f'"{c}"' for c in stream.columns)
        self.con.register("_bofarm_snapshot_src", stream)
        try:
            self.con.execute(f'INSERT INTO "{name}" ({names}) SELECT {names} FROM _bofarm_snapshot_src')
        finally:
            self.con.unregister("_bofarm_snapshot_src")

    def _count(self, name: str) -> int:
        return int(self.con.execute(f'SELECT count(*) FROM "{name}"').fetchall()[0][0])

    def update(self, store: MemoryStore) -> dict[str, int]:
        """Bring the mirror to one snapshot of ``store``; return its row counts."""
        copied = dict(self._copied)
        with store.reading_snapshot() as (tables, sequences):
            extra = sorted(set(tables) - self.tables)
            if extra:
                raise MemoryStoreError(f"the memory has tables this bofarm's schema lacks ({extra}); "
                                       "upgrade bofarm before copying it")
            self.con.execute("BEGIN TRANSACTION")
            for name, stream in tables.items():
                n_src, last_src = stream.count_and_last_rowid()
                prev = copied.get(name)
                if name in APPEND_ONLY and prev is not None and n_src >= prev[0] and last_src >= prev[1]:
                    if last_src > prev[1]:
                        self._insert(name, stream.after(prev[1]))
                    if self._count(name) == n_src:
                        copied[name] = (n_src, last_src)
                        continue
                    log.warning("live copy: %s did not add up (%d rows, %d in the memory); copying it whole",
                                name, self._count(name), n_src)
                self.con.execute(f'DELETE FROM "{name}"')
                self._insert(name, stream)
                copied[name] = (self._count(name), last_src)
            for seq, last in sequences.items():
                ahead = last - self._sequences.get(seq, 0)
                if ahead > 0:  # the copy's sequence goes on after the source's (a restored backup inserts)
                    self.con.execute(f"SELECT nextval('{seq.replace(chr(39), '')}') FROM range(?)", [ahead])
                    self._sequences[seq] = last
            self.con.execute("COMMIT")
        self.con.execute("CHECKPOINT")
        self._copied = copied
        return {k: v[0] for k, v in copied.items()}

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.con.close()


class LiveCopy:
    """Keeps a live copy of ``store`` at ``path`` (default :func:`live_path`), refreshed by a
    thread of its own (see the module docstring). :meth:`start`, :meth:`close`; :meth:`refresh`
    writes one now. Failures are logged and kept in :attr:`error`; they never reach the writer
    of the memory, and the next refresh tries again."""

    def __init__(self, store: MemoryStore, path: str | Path | None = None, *,
                 interval_s: float = LIVE_COPY_INTERVAL_S, max_load: float = LIVE_COPY_MAX_LOAD,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not interval_s > 0:
            raise MemoryStoreError(f"the live copy's interval must be > 0 s, got {interval_s!r}")
        if not 0 < max_load <= 1:
            raise MemoryStoreError(f"max_load must be in (0, 1], got {max_load!r}")
        self.store = store
        self.path = Path(path) if path is not None else live_path(store.path)
        self.interval_s = interval_s
        self.max_load = max_load
        self._clock = clock
        self._stop = threading.Event()
        self._lock = threading.Lock()  # one snapshot at a time
        self._thread: threading.Thread | None = None
        self._dir: Path | None = None
        self._template: Path | None = None
        self._seen: int | None = None  # store.changes at the last snapshot
        self._mirror: _Mirror | None = None
        #: the last snapshot written (None before the first)
        self.last: SnapshotInfo | None = None
        #: why the last refresh failed (None: it did not)
        self.error: str | None = None
        self.snapshots = 0

    def start(self) -> LiveCopy:
        """Write the first copy in the background and keep it fresh until :meth:`close`."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="bofarm-live-copy", daemon=True)
            self._thread.start()
        return self

    def _ensure_template(self) -> Path:
        """The working directory beside the live copy (same file system as the memory: the mirror
        is as large as the memory, more than a small /tmp may hold), with an empty memory in it."""
        if self._template is None:
            self._dir = self.path.with_name(f".{self.path.name}.work")
            shutil.rmtree(self._dir, ignore_errors=True)  # left by a coordinator that was killed
            self._dir.mkdir()
            self._template = make_template(self._dir)
        return self._template

    def refresh(self, *, force: bool = False) -> SnapshotInfo | None:
        """Write a copy now when the memory changed since the last one (``force``: always);
        return it (None: nothing changed). Raises :class:`MemoryStoreError`."""
        import duckdb

        with self._lock:
            changes = self.store.changes
            if not force and self._seen == changes and self.path.exists():
                return None
            t0, taken_at = time.monotonic(), time.time()
            mode = None
            with contextlib.suppress(OSError):
                mode = os.stat(self.store.path).st_mode & 0o777
            if not self.path.parent.is_dir():
                raise MemoryStoreError(f"directory {self.path.parent} of the live copy does not exist; create it")
            tmp = _tmp_beside(self.path)
            try:
                if self._mirror is None:
                    self._ensure_template()
                    assert self._dir is not None and self._template is not None  # noqa: S101
                    self._mirror = _Mirror(self._dir, self._template)
                rows = self._mirror.update(self.store)
                shutil.copyfile(self._mirror.path, tmp)
                _publish(tmp, self.path, mode)
            except (duckdb.Error, OSError, MemoryStoreError) as e:
                if self._mirror is not None:  # rebuilt whole at the next refresh
                    self._mirror.close()
                    self._mirror = None
                self._template = None  # and its directory made again (it may be what vanished)
                with contextlib.suppress(OSError):
                    tmp.unlink()
                if isinstance(e, MemoryStoreError):
                    raise
                raise MemoryStoreError(f"writing the live copy {self.path} failed: {e}") from e
            info = SnapshotInfo(path=self.path, taken_at=taken_at, seconds=time.monotonic() - t0, rows=rows)
            self._seen = changes
            self.last = info
            self.snapshots += 1
            return info

    def _run(self) -> None:
        wait = 0.0
        while not self._stop.wait(wait):
            wait = self.interval_s
            try:
                info = self.refresh()
            except Exception as e:  # noqa: BLE001 - never out of the thread; the memory is unaffected
                if self.error is None:
                    log.error("could not refresh the live copy %s (the memory itself is not affected; "
                              "retried every %g s): %s", self.path, self.interval_s, e)
                self.error = str(e)
                continue
            if self.error is not None:
                log.warning("the live copy %s is refreshed again", self.path)
                self.error = None
            if info is not None:
                wait = max(self.interval_s, info.seconds * (1 - self.max_load) / self.max_load)

    def close(self, *, final: bool = True) -> None:
        """Stop the thread; with ``final``, write a last copy of what changed since (call it before
        the store is closed). Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=60)
            self._thread = None
            if final:
                try:
                    self.refresh()
                except Exception as e:  # noqa: BLE001 - closing anyway
                    log.warning("the last refresh of the live copy %s failed: %s", self.path, e)
        if self._mirror is not None:
            self._mirror.close()
            self._mirror = None
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = self._template = None


def _age(path: Path) -> float:
    return max(0.0, time.time() - path.stat().st_mtime)


@contextlib.contextmanager
def open_readable(db: str | Path) -> Iterator[tuple[MemoryStore, str | None]]:
    """Open memory ``db`` read-only, or, while a running coordinator holds it, its live copy:
    ``(store, note)`` where ``note`` says which copy and how old it is (None: the memory itself).
    Raises :class:`MemoryStoreError` (:class:`shared.errors.MemoryLockedError` when the file is held
    and has no live copy)."""
    from memory.store import MemoryStore
    from shared.errors import MemoryLockedError

    db = Path(db)
    try:
        store = MemoryStore.open(db, read_only=True)
        note = None
    except MemoryLockedError as e:
        live = live_path(db)
        if not live.exists():
            raise MemoryLockedError(
                f"{e}; it has no live copy {live}: start the coordinator with --live-copy-interval > 0 "
                "(the default is 2 s)") from None
        store = MemoryStore.open(live, read_only=True)
        note = (f"{db} is held by a running coordinator: read its live copy {live} "
                f"(written {_age(live):.0f} s ago)")
    try:
        yield store, note
    finally:
        store.close()


@dataclass(frozen=True)
class BackupInfo:
    """A backup written: from which file (the memory or its live copy), how old its content is
    (seconds before the backup finished), and what it holds."""

    dest: Path
    source: Path
    age_s: float
    campaigns: int
    runs: int
    evaluations: int


def backup(db: str | Path, dest: str | Path, *, overwrite: bool = False) -> BackupInfo:
    """An online backup of memory ``db`` to ``dest``: a consistent memory file that a coordinator
    can be started on (it resumes from that point). When no process holds ``db`` it is copied
    through one read-only transaction (:func:`write_snapshot`); while a coordinator holds it, its
    live copy (at most a few seconds behind) is copied (:func:`copy_file`). Either way ``dest``
    appears whole or not at all, and is checked by opening it. Raises :class:`MemoryStoreError`."""
    from memory.store import MemoryStore
    from shared.errors import MemoryLockedError

    db, dest = Path(db), Path(dest)
    if dest.exists() and not overwrite:
        raise MemoryStoreError(f"{dest} exists; remove it or pass --force")
    if dest.exists() and not dest.is_file():
        raise MemoryStoreError(f"{dest} is not a file; give the path of the backup file")
    if not dest.parent.is_dir():
        raise MemoryStoreError(f"directory {dest.parent} does not exist; create it first")
    if not db.exists():
        raise MemoryStoreError(f"memory file {db} does not exist (check the path or --db)")
    live = live_path(db)
    for p in (db, live):
        if p.exists() and dest.resolve() == p.resolve():
            raise MemoryStoreError(f"{dest} is {p} itself; give another path for the backup")
    try:
        with MemoryStore.open(db, read_only=True) as store:
            write_snapshot(store, dest)
        source, age = db, 0.0
    except MemoryLockedError as e:
        if not live.exists():
            raise MemoryLockedError(
                f"{e}; it has no live copy {live} to back up: start the coordinator with "
                "--live-copy-interval > 0 (the default is 2 s)") from None
        source, age = live, max(0.0, time.time() - copy_file(live, dest))
    try:
        with MemoryStore.open(dest, read_only=True) as check:
            counts = [check.query(f"SELECT count(*) FROM {t}", timeout_s=None)[1][0][0]
                      for t in ("campaigns", "runs", "episodic")]
    except MemoryStoreError as e:
        with contextlib.suppress(OSError):
            dest.unlink()
        raise MemoryStoreError(f"the backup {dest} does not open ({e}); it was removed") from e
    return BackupInfo(dest=dest, source=source, age_s=age, campaigns=int(counts[0]), runs=int(counts[1]),
                      evaluations=int(counts[2]))
