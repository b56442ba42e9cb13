"""Durable task memory: one SQLite database per state directory.

The file is ``<state_dir>/task_memory.sqlite3``, in WAL mode with
``synchronous=FULL`` so a committed transaction survives SIGKILL and power loss.

A working copy (``working_copy=True``: a fleet worker's, whose durable copy is the memory image the
robot's edge keeps, stored before every goal) is opened with ``synchronous=OFF``, no fsync per commit: a
commit still survives the process's SIGKILL (it is in the OS's page cache), and a power loss may lose or
tear a file that is never read again (the next owner starts from the edge's image). No other connection
opens a working copy, so its reads are answered from memory until a transaction that wrote their table
commits: the planner reads the same rows many times an iteration, and each SQLite call hands the GIL to
the worker's other robots and waits to get it back.
Every change that must be atomic (a result recorded together with the subtask
status it implies, the in-flight goal cleared) runs in one ``BEGIN IMMEDIATE``
transaction. Tables::

    meta(key, value)            task id, instruction, counters (JSON values)
    subtasks(id, ord, ...)      TTP nodes with SS: status, attempts, failures, params (JSON: the
                                categories and goal text, and the fields of :class:`~progvlm.cloud.state.Progress`)
    motions(n, goal_id, ...)    MSH: one row per executed (or refused) goal, newest last
    inflight(goal_id, ...)      the goal prepared or sent but not yet resolved (at most one)

Rows are read back through pydantic against the types of :mod:`progvlm.cloud.state`: a row this build
cannot read (an unknown status, a ``params`` key it does not know) raises :class:`MemoryStoreError`
naming the table, the row and the field.
"""

from __future__ import annotations

import functools
import json
import sqlite3
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any

from progvlm.cloud.state import (
    INFLIGHT_ADAPTER,
    MOTION_ADAPTER,
    SUBTASK_ADAPTER,
    InflightRow,
    InflightState,
    MotionRow,
    SubtaskRow,
)
from progvlm.common.errors import MemoryStoreError
from progvlm.common.messages import ActionCall

SCHEMA_VERSION = 1
FILENAME = "task_memory.sqlite3"

_DDL = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS subtasks (
    id TEXT PRIMARY KEY, ord INTEGER NOT NULL, parent TEXT NOT NULL, kind TEXT NOT NULL,
    objects TEXT NOT NULL, depends_on TEXT NOT NULL, params TEXT NOT NULL,
    status TEXT NOT NULL, attempts INTEGER NOT NULL, failures INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS motions (
    n INTEGER PRIMARY KEY AUTOINCREMENT, subtask_id TEXT NOT NULL, goal_id TEXT NOT NULL UNIQUE,
    mode TEXT NOT NULL, kind TEXT NOT NULL, category TEXT NOT NULL, calls TEXT NOT NULL,
    status TEXT NOT NULL, measured TEXT NOT NULL, error TEXT NOT NULL, stamp_ns INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS inflight (
    goal_id TEXT PRIMARY KEY, subtask_id TEXT NOT NULL, mode TEXT NOT NULL, calls TEXT NOT NULL,
    scene_seq INTEGER NOT NULL, state TEXT NOT NULL, stamp_ns INTEGER NOT NULL);
"""


def _params_json(row: SubtaskRow) -> str:
    """The ``params`` column: flat, so a store written when it was a free dict reads the same keys."""
    return json.dumps({"categories": list(row.categories), "goal": row.goal, **asdict(row.progress)})


def _calls_json(calls: tuple[ActionCall, ...]) -> str:
    return json.dumps([c.model_dump() for c in calls])


# Rows are parsed and validated once per distinct content: the planner re-reads the same rows many
# times an iteration, and a row's columns determine its value (the rows are frozen), so an LRU keyed
# by the raw column tuple is exact. A row that fails to parse raises and is not cached.
_ROW_CACHE = 4096


@functools.lru_cache(maxsize=_ROW_CACHE)
def _subtask_row(r: tuple[Any, ...]) -> SubtaskRow:
    params = json.loads(r[5])
    categories, goal = params.pop("categories", ()), params.pop("goal", "")
    return SUBTASK_ADAPTER.validate_python({
        "id": r[0], "kind": r[1], "objects": json.loads(r[2]), "parent": r[3], "depends_on": json.loads(r[4]),
        "categories": categories, "goal": goal, "progress": params, "status": r[6], "attempts": r[7],
        "failures": r[8], "ord": r[9]})


@functools.lru_cache(maxsize=_ROW_CACHE)
def _motion_row(r: tuple[Any, ...]) -> MotionRow:
    return MOTION_ADAPTER.validate_python({
        "subtask_id": r[0], "goal_id": r[1], "mode": r[2], "kind": r[3], "category": r[4], "calls": json.loads(r[5]),
        "status": r[6], "measured": json.loads(r[7]), "error": r[8], "stamp_ns": r[9], "n": r[10]})


@functools.lru_cache(maxsize=_ROW_CACHE)
def _inflight_row(r: tuple[Any, ...]) -> InflightRow:
    return INFLIGHT_ADAPTER.validate_python({
        "goal_id": r[0], "subtask_id": r[1], "mode": r[2], "calls": json.loads(r[3]), "scene_seq": r[4],
        "state": r[5], "stamp_ns": r[6]})


class MemoryStore:
    """SQLite persistence for :class:`~progvlm.cloud.memory.TaskMemory`. Use in ``with``."""

    def __init__(self, state_dir: Path | str, working_copy: bool = False) -> None:
        self.state_dir = Path(state_dir)
        self.working_copy = working_copy
        self._reads: dict[tuple[Any, ...], Any] | None = {} if working_copy else None
        """A working copy's read results, by table and query, since a commit last wrote that table (None: not
        a working copy)."""
        self._written: set[str] = set()
        """The tables the open transaction wrote."""
        self.path = self.state_dir / FILENAME
        self._lock = threading.RLock()
        try:
            self.state_dir.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False, timeout=10.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            # An fsync per commit costs 4-8 ms on a virtual disk, and a fleet worker's robots queue on it:
            # at 20 robots most of a plan's latency was waiting for other robots' fsyncs.
            self._db.execute(f"PRAGMA synchronous={'OFF' if working_copy else 'FULL'}")
            self._db.execute("PRAGMA foreign_keys=ON")
            with self.transaction():
                for stmt in _DDL.split(";"):  # executescript() would commit on its own
                    if stmt.strip():
                        self._db.execute(stmt)
                row = self._db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
                if row is None:
                    self._db.execute("INSERT INTO meta VALUES ('schema_version', ?)", (json.dumps(SCHEMA_VERSION),))
                elif json.loads(row[0]) != SCHEMA_VERSION:
                    raise MemoryStoreError(f"{self.path}: schema version {row[0]}, this build reads {SCHEMA_VERSION}")
        except sqlite3.Error as exc:
            raise MemoryStoreError(f"cannot open task memory at {self.path}: {exc}") from exc

    def __enter__(self) -> MemoryStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def image(self) -> bytes:
        """The whole database as bytes (committed state, WAL included): what the robot's edge keeps for
        whichever worker owns the robot next (:mod:`progvlm.cloud.fleet`)."""
        with self._lock:
            return self._db.serialize()

    @classmethod
    def from_image(cls, state_dir: Path | str, image: bytes, working_copy: bool = False) -> MemoryStore:
        """A store in ``state_dir`` holding ``image`` (from :meth:`image`), replacing what the directory held."""
        state_dir = Path(state_dir)
        state_dir.mkdir(parents=True, exist_ok=True)
        for suffix in ("", "-wal", "-shm"):
            (state_dir / (FILENAME + suffix)).unlink(missing_ok=True)
        (state_dir / FILENAME).write_bytes(image)
        return cls(state_dir, working_copy)

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """``BEGIN IMMEDIATE`` ... ``COMMIT`` (or ``ROLLBACK`` on error); re-entrant. Write through the store's
        methods, not the connection yielded: a working copy forgets the reads of the tables they wrote."""
        with self._lock:
            if self._db.in_transaction:
                yield self._db
                return
            self._written.clear()
            try:  # (until the commit or rollback every read goes to SQLite: in_transaction)
                self._db.execute("BEGIN IMMEDIATE")
                yield self._db
                self._db.execute("COMMIT")
            except BaseException:
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                if self._reads is not None:
                    self._reads.clear()
                raise
            if self._reads is not None:
                for key in [k for k in self._reads if k[0] in self._written]:
                    del self._reads[key]

    def _write(self, table: str) -> sqlite3.Connection:
        """The connection, inside the open transaction, noting that ``table`` changes (its reads are
        forgotten at the commit)."""
        self._written.add(table)
        return self._db

    def _read(self, key: tuple[Any, ...], query: Callable[[], Any]) -> Any:
        """``query()`` (the caller holds the lock), or a working copy's result of it since its last write."""
        if self._reads is None or self._db.in_transaction:
            return query()
        if key not in self._reads:
            self._reads[key] = query()
        return self._reads[key]

    # --- meta ---------------------------------------------------------------------
    def get_meta(self, key: str, default: Any = None) -> Any:
        with self._lock:
            if self._reads is None or self._db.in_transaction:
                row = self._db.execute("SELECT value FROM meta WHERE key=?", (key,)).fetchone()
                raw = None if row is None else row[0]
            else:  # the whole table at once: a task's counters are read together
                meta: dict[str, str] = self._read(("meta",), lambda: dict(
                    self._db.execute("SELECT key, value FROM meta").fetchall()))
                raw = meta.get(key)
        return default if raw is None else json.loads(raw)

    def set_meta(self, key: str, value: Any) -> None:
        with self.transaction():
            self._write("meta").execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, json.dumps(value)))

    def bump(self, key: str, by: int = 1) -> int:
        with self.transaction():
            value = int(self.get_meta(key, 0)) + by
            self.set_meta(key, value)
        return value

    # --- subtasks -----------------------------------------------------------------
    def put_subtasks(self, rows: list[SubtaskRow]) -> None:
        with self.transaction():
            db = self._write("subtasks")
            for k, r in enumerate(rows):
                db.execute(
                    "INSERT INTO subtasks VALUES (?,?,?,?,?,?,?,?,?,?)",
                    (r.id, k, r.parent, r.kind, json.dumps(list(r.objects)), json.dumps(list(r.depends_on)),
                     _params_json(r), r.status, r.attempts, r.failures),
                )

    def subtasks(self) -> list[SubtaskRow]:
        with self._lock:
            rows = self._read(("subtasks",), lambda: self._db.execute(
                "SELECT id, kind, objects, parent, depends_on, params, status, attempts, failures, ord "
                "FROM subtasks ORDER BY ord"
            ).fetchall())
        out = []
        for r in rows:
            with self._reading("subtasks", r[0]):
                out.append(_subtask_row(r))
        return out

    @contextmanager
    def _reading(self, table: str, key: str) -> Iterator[None]:
        """Turn a row this build cannot read (bad JSON, a wrong type, an unknown key) into a MemoryStoreError."""
        try:
            yield
        except (ValueError, TypeError, AttributeError) as exc:  # pydantic's ValidationError is a ValueError
            raise MemoryStoreError(f"{self.path}: {table} row {key!r} cannot be read by this build: {exc}") from exc

    def update_subtask(self, row: SubtaskRow) -> None:
        with self.transaction():
            cur = self._write("subtasks").execute(
                "UPDATE subtasks SET objects=?, params=?, status=?, attempts=?, failures=? WHERE id=?",
                (json.dumps(list(row.objects)), _params_json(row), row.status, row.attempts, row.failures, row.id),
            )
            if cur.rowcount != 1:
                raise MemoryStoreError(f"no subtask {row.id!r} in {self.path}")

    # --- motions (MSH) ------------------------------------------------------------
    def add_motion(self, m: MotionRow) -> None:
        with self.transaction():
            self._write("motions").execute(
                "INSERT INTO motions (subtask_id, goal_id, mode, kind, category, calls, status, measured, error, "
                "stamp_ns) VALUES (?,?,?,?,?,?,?,?,?,?)",
                (m.subtask_id, m.goal_id, m.mode, m.kind, m.category, _calls_json(m.calls), m.status,
                 json.dumps(m.measured), m.error, m.stamp_ns),
            )

    def motions(
        self, *, subtask_id: str | None = None, kind: str | None = None, category: str | None = None,
        limit: int | None = None,
    ) -> list[MotionRow]:
        """MSH entries matching every given filter, oldest first (the newest ``limit``)."""
        where, args = [], []
        for col, val in (("subtask_id", subtask_id), ("kind", kind), ("category", category)):
            if val is not None:
                where.append(f"{col}=?")
                args.append(val)
        sql = "SELECT subtask_id, goal_id, mode, kind, category, calls, status, measured, error, stamp_ns, n FROM motions"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY n DESC"
        if limit is not None:
            sql += f" LIMIT {int(limit)}"
        with self._lock:
            rows = self._read(("motions", sql, *args), lambda: self._db.execute(sql, args).fetchall())
        out = []
        for r in reversed(rows):
            with self._reading("motions", r[1]):
                out.append(_motion_row(r))
        return out

    def has_motion(self, goal_id: str) -> bool:
        with self._lock:
            return bool(self._read(("motions", "has", goal_id), lambda: self._db.execute(
                "SELECT 1 FROM motions WHERE goal_id=?", (goal_id,)).fetchone() is not None))

    # --- in-flight goal -----------------------------------------------------------
    def put_inflight(self, row: InflightRow) -> None:
        with self.transaction():
            self._write("inflight").execute(
                "INSERT INTO inflight VALUES (?,?,?,?,?,?,?)",
                (row.goal_id, row.subtask_id, row.mode, _calls_json(row.calls), row.scene_seq, row.state, row.stamp_ns),
            )

    def set_inflight_state(self, goal_id: str, state: InflightState) -> None:
        with self.transaction():
            self._write("inflight").execute("UPDATE inflight SET state=? WHERE goal_id=?", (state, goal_id))

    def inflight(self) -> list[InflightRow]:
        with self._lock:
            rows = self._read(("inflight",), lambda: self._db.execute(
                "SELECT goal_id, subtask_id, mode, calls, scene_seq, state, stamp_ns FROM inflight ORDER BY stamp_ns"
            ).fetchall())
        out = []
        for r in rows:
            with self._reading("inflight", r[0]):
                out.append(_inflight_row(r))
        return out

    def clear_inflight(self, goal_id: str) -> None:
        with self.transaction():
            self._write("inflight").execute("DELETE FROM inflight WHERE goal_id=?", (goal_id,))
