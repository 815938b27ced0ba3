"""The SQLite connection: opening it (WAL, sync level, migration), one transaction per write,
reads that fail as `StoreError`, and the REAL codec every table shares."""

from __future__ import annotations

import math
import sqlite3
import time as _time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from urllib.parse import quote

from core.store.errors import StoreError, StoreSchemaError
from core.store.schema import SCHEMA_VERSION, migrate, too_new, user_version

_WAL_RETRIES = 100  # x 50 ms: as long as the 5 s busy timeout


def connect(p: Path, *, readonly: bool, synchronous: str) -> sqlite3.Connection:
    """The database file `p` opened, configured and migrated (a reader: a migrated private
    copy when the file is older); store errors for files that cannot be used."""
    try:
        if readonly:
            return _connect_readonly(p)
        p.parent.mkdir(parents=True, exist_ok=True)
        conn = sqlite3.connect(str(p), isolation_level=None, check_same_thread=False, timeout=5.0)
        try:
            # Refuse a newer file before touching it (WAL mode rewrites its header).
            version = user_version(conn)
            if version > SCHEMA_VERSION:
                raise too_new(version)
            _configure(conn, synchronous)
            migrate(conn)
        except BaseException:
            conn.close()
            raise
        return conn
    except sqlite3.OperationalError as exc:
        raise StoreError(f"{p}: cannot open the database ({exc})") from None
    except sqlite3.DatabaseError as exc:
        raise StoreSchemaError(f"{p}: not a fieldwatch database ({exc})") from None
    except OSError as exc:
        raise StoreError(f"{p}: cannot open the database ({exc.strerror})") from None


def _configure(conn: sqlite3.Connection, synchronous: str) -> None:
    # Switching a new file to WAL needs an exclusive lock and SQLite answers "locked"
    # at once, without its busy handler, when another process is doing the same: retry.
    for attempt in range(_WAL_RETRIES):
        try:
            mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            break
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or attempt == _WAL_RETRIES - 1:
                raise
            _time.sleep(0.05)
    if str(mode).lower() != "wal":
        raise StoreError(f"the database could not be put in WAL mode (got {mode!r})")
    # FULL in WAL mode syncs the log on every commit: an acknowledged write survives a power
    # cut. NORMAL would only survive a crash of this process.
    conn.execute(f"PRAGMA synchronous = {synchronous}")
    conn.execute("PRAGMA foreign_keys = ON")
    conn.execute("PRAGMA busy_timeout = 5000")


def _connect_readonly(p: Path) -> sqlite3.Connection:
    if not p.is_file():
        raise StoreError(f"{p}: no such database")
    uri = f"file:{quote(str(p.resolve()))}?mode=ro"
    conn = sqlite3.connect(uri, uri=True, isolation_level=None, check_same_thread=False)
    conn.execute("PRAGMA busy_timeout = 5000")
    conn.execute("PRAGMA query_only = ON")
    version = user_version(conn)
    if version > SCHEMA_VERSION:
        conn.close()
        raise too_new(version)
    if version < SCHEMA_VERSION:
        # Never migrate someone else's file from a reader: query a migrated private copy.
        memory = sqlite3.connect(":memory:", isolation_level=None, check_same_thread=False)
        conn.backup(memory)
        conn.close()
        migrate(memory)
        memory.execute("PRAGMA query_only = ON")
        return memory
    return conn


class Db:
    """An open connection as the table modules use it: `tx`, `write`, `query`."""

    def __init__(self, conn: sqlite3.Connection, path: Path) -> None:
        self.conn = conn
        self.path = path
        """The database file, named in every error."""

    @contextmanager
    def tx(self) -> Iterator[sqlite3.Connection]:
        """One write transaction (`BEGIN IMMEDIATE` .. `COMMIT`), rolled back on any error."""
        try:
            self.conn.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot write ({exc})") from None
        try:
            yield self.conn
        except BaseException:
            self.conn.execute("ROLLBACK")
            raise
        try:
            self.conn.execute("COMMIT")
        except sqlite3.Error as exc:
            if self.conn.in_transaction:
                self.conn.execute("ROLLBACK")
            raise StoreError(f"{self.path}: cannot write ({exc})") from None

    def write(self, sql: str, params: Sequence[Any]) -> int:
        """One statement in its own transaction; returns the new row id. A row SQLite refuses
        (a constraint) is a `ValueError`, a database that cannot be written a `StoreError`."""
        with self.tx() as conn:
            try:
                cur = conn.execute(sql, params)
            except sqlite3.IntegrityError as exc:
                raise ValueError(str(exc)) from None
            except sqlite3.Error as exc:
                raise StoreError(f"{self.path}: cannot write ({exc})") from None
            return int(cur.lastrowid or 0)

    def write_many(
        self, statements: Sequence[tuple[str, Sequence[Sequence[Any]]]], what: str
    ) -> None:
        """Each (sql, rows) pair run over its rows, all in ONE transaction (one sync), all or
        none; a refused row is a `ValueError` saying `what` was rejected."""
        with self.tx() as conn:
            try:
                for sql, rows in statements:
                    conn.executemany(sql, rows)
            except sqlite3.IntegrityError as exc:
                raise ValueError(f"{what} rejected, nothing stored: {exc}") from None
            except sqlite3.Error as exc:
                raise StoreError(f"{self.path}: cannot write ({exc})") from None

    def query(self, sql: str, params: Sequence[Any] = ()) -> sqlite3.Cursor:
        """A read; a database that cannot be read is a `StoreError`."""
        try:
            return self.conn.execute(sql, params)
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot read ({exc})") from None


def since_clause(since: float | None, column: str = "time") -> tuple[str, tuple[Any, ...]]:
    """` WHERE column >= ?` and its parameter, or nothing when `since` is None."""
    if since is None:
        return "", ()
    return f" WHERE {column} >= ?", (float(since),)


def real(x: float | None) -> float | None:
    """A float for SQLite, with NaN stored as NULL (SQLite would store NaN as NULL anyway,
    but silently; here it is the documented meaning: no value)."""
    if x is None:
        return None
    f = float(x)
    return None if math.isnan(f) else f
