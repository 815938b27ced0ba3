"""Durable history in SQLite: readings, alarms, missions and legs, inspections with frames, events.

Times are stored as epoch seconds (REAL, UTC) from the engine's clock: they sort and compare
exactly, index cheaply and never carry a time zone; `core.clock.iso_utc` and `parse_iso` convert
at the edges (export, command line). The database runs in WAL mode with `synchronous=FULL`, so a
write that has returned (the engine's acknowledgement) is on disk and survives a power cut, not
only a crash of the process; `add_readings` puts a whole batch in one transaction, which is how
high reading rates stay cheap (one sync per batch).

One `Store` is used by one task at a time (the engine); it may be handed to a worker thread
(`check_same_thread` is off) but must not be used from two threads at once. Other processes
(`fieldwatch export`) read concurrently through WAL with `readonly=True`.
"""

from __future__ import annotations

import json
import math
import os
import re
import sqlite3
import time as _time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol
from urllib.parse import quote

import cv2
import numpy as np

from core.devices import MoveOutcome
from core.errors import FieldwatchError, InputError
from core.grid import Cell, Pose
from core.motion import Rotate
from core.paths import DB_NAME, FRAMES_DIR
from core.sensors import AlarmChange, SensorReading

MissionState = Literal["queued", "running", "done", "aborted", "failed", "interrupted"]
Verdict = Literal["confirmed", "false-alarm", "ok", "incomplete"]

READING_STATES: tuple[str, ...] = ("ok", "dry", "stale", "fault", "unknown")
MISSION_STATES: tuple[str, ...] = ("queued", "running", "done", "aborted", "failed", "interrupted")
FINAL_MISSION_STATES: frozenset[str] = frozenset({"done", "aborted", "failed", "interrupted"})
VERDICTS: tuple[str, ...] = ("confirmed", "false-alarm", "ok", "incomplete")


class StoreError(FieldwatchError):
    """The database could not be read or written at run time (disk full, locked, I/O error)."""


class StoreSchemaError(InputError):
    """The file is not a fieldwatch database, or was written by a newer fieldwatch."""


# ---------------------------------------------------------------------------------------------
# Schema. Each migration takes the database from version i to i + 1 and is applied, with the new
# `user_version`, in one transaction. Never edit a migration that has shipped: append a new one.
# ---------------------------------------------------------------------------------------------

MIGRATIONS: tuple[tuple[str, tuple[str, ...]], ...] = (
    (
        "readings, alarms, missions with legs, inspections with viewpoints, events",
        (
            """CREATE TABLE readings (
                id INTEGER PRIMARY KEY,
                time REAL NOT NULL,
                subfield TEXT NOT NULL,
                node TEXT NOT NULL,
                channel TEXT NOT NULL,
                raw INTEGER,
                pin_v REAL,
                sensor_v REAL,
                vwc_pct REAL,
                state TEXT NOT NULL
            )""",
            "CREATE INDEX readings_time ON readings (time)",
            """CREATE TABLE alarms (
                id INTEGER PRIMARY KEY,
                time REAL NOT NULL,
                subfield TEXT NOT NULL,
                from_state TEXT NOT NULL,
                to_state TEXT NOT NULL,
                vwc_pct REAL
            )""",
            """CREATE TABLE missions (
                id INTEGER PRIMARY KEY AUTOINCREMENT,
                subfields TEXT NOT NULL,
                state TEXT NOT NULL CHECK (state IN
                    ('queued', 'running', 'done', 'aborted', 'failed', 'interrupted')),
                reason TEXT,
                created REAL NOT NULL,
                started REAL,
                ended REAL
            )""",
            """CREATE TABLE legs (
                id INTEGER PRIMARY KEY,
                mission INTEGER NOT NULL REFERENCES missions (id) ON DELETE CASCADE,
                idx INTEGER NOT NULL,
                op TEXT NOT NULL CHECK (op IN ('rotate', 'forward')),
                amount REAL NOT NULL,
                done REAL NOT NULL,
                completed INTEGER NOT NULL,
                reason TEXT,
                x_mm REAL,
                y_mm REAL,
                heading_deg REAL,
                time REAL NOT NULL,
                UNIQUE (mission, idx)
            )""",
            """CREATE TABLE inspections (
                id INTEGER PRIMARY KEY,
                mission INTEGER REFERENCES missions (id),
                subfield TEXT NOT NULL,
                verdict TEXT NOT NULL CHECK (verdict IN
                    ('confirmed', 'false-alarm', 'incomplete')),
                mean_vwc_pct REAL,
                min_vwc_pct REAL,
                max_vwc_pct REAL,
                sensor_vwc_pct REAL,
                time REAL NOT NULL
            )""",
            """CREATE TABLE viewpoints (
                inspection INTEGER NOT NULL REFERENCES inspections (id) ON DELETE CASCADE,
                idx INTEGER NOT NULL,
                row INTEGER NOT NULL,
                col INTEGER NOT NULL,
                vwc_pct REAL,
                mean_gray REAL,
                frame TEXT,
                PRIMARY KEY (inspection, idx)
            )""",
            """CREATE TABLE events (
                id INTEGER PRIMARY KEY,
                time REAL NOT NULL,
                kind TEXT NOT NULL,
                payload TEXT NOT NULL
            )""",
        ),
    ),
    (
        "radio link quality on readings; why an inspection or viewpoint has no value; indexes",
        (
            "ALTER TABLE readings ADD COLUMN supply_v REAL",
            "ALTER TABLE readings ADD COLUMN rssi_dbm REAL",
            "ALTER TABLE inspections ADD COLUMN threshold_pct REAL",
            "ALTER TABLE inspections ADD COLUMN reason TEXT",
            "ALTER TABLE viewpoints ADD COLUMN soil_fraction REAL",
            "ALTER TABLE viewpoints ADD COLUMN in_range INTEGER NOT NULL DEFAULT 1",
            "ALTER TABLE viewpoints ADD COLUMN reason TEXT",
            "CREATE INDEX readings_subfield_time ON readings (subfield, time)",
            "CREATE INDEX alarms_time ON alarms (time)",
            "CREATE INDEX missions_state ON missions (state)",
            "CREATE INDEX inspections_time ON inspections (time)",
            "CREATE INDEX events_time ON events (time)",
        ),
    ),
    (
        "verdict 'ok': an operator's check of a subfield whose sensor did not read dry",
        # SQLite cannot change a CHECK in place: the table is rebuilt (foreign keys are off
        # while migrating, so the viewpoints that reference it stay; checked before commit).
        (
            """CREATE TABLE inspections_new (
                id INTEGER PRIMARY KEY,
                mission INTEGER REFERENCES missions (id),
                subfield TEXT NOT NULL,
                verdict TEXT NOT NULL CHECK (verdict IN
                    ('confirmed', 'false-alarm', 'ok', 'incomplete')),
                mean_vwc_pct REAL,
                min_vwc_pct REAL,
                max_vwc_pct REAL,
                sensor_vwc_pct REAL,
                time REAL NOT NULL,
                threshold_pct REAL,
                reason TEXT
            )""",
            "INSERT INTO inspections_new (id, mission, subfield, verdict, mean_vwc_pct,"
            " min_vwc_pct, max_vwc_pct, sensor_vwc_pct, time, threshold_pct, reason)"
            " SELECT id, mission, subfield, verdict, mean_vwc_pct, min_vwc_pct, max_vwc_pct,"
            " sensor_vwc_pct, time, threshold_pct, reason FROM inspections",
            "DROP TABLE inspections",
            "ALTER TABLE inspections_new RENAME TO inspections",
            "CREATE INDEX inspections_time ON inspections (time)",
        ),
    ),
)

SCHEMA_VERSION = len(MIGRATIONS)


def _too_new(version: int) -> StoreSchemaError:
    return StoreSchemaError(
        f"database schema version {version} is newer than this fieldwatch knows "
        f"({SCHEMA_VERSION}); upgrade fieldwatch or point --data-dir elsewhere"
    )


def _version(conn: sqlite3.Connection) -> int:
    return int(conn.execute("PRAGMA user_version").fetchone()[0])


def migrate(conn: sqlite3.Connection, target: int = SCHEMA_VERSION) -> int:
    """Apply the migrations from the database's `user_version` up to `target`; returns the
    version it started at. Each step is one transaction, so a crash leaves a valid version."""
    start = _version(conn)
    if start > SCHEMA_VERSION:
        raise _too_new(start)
    if start >= target:
        return start
    # Table rebuilds must not cascade deletes: keys are off while migrating (the pragma is
    # a no-op inside a transaction, so here), checked before each step commits.
    keys = int(conn.execute("PRAGMA foreign_keys").fetchone()[0])
    conn.execute("PRAGMA foreign_keys = OFF")
    try:
        return _migrate_steps(conn, target, start)
    finally:
        conn.execute(f"PRAGMA foreign_keys = {'ON' if keys else 'OFF'}")


def _migrate_steps(conn: sqlite3.Connection, target: int, start: int) -> int:
    while True:
        conn.execute("BEGIN IMMEDIATE")
        # Read again under the write lock: another process may have migrated meanwhile.
        version = _version(conn)
        if version >= target:
            conn.execute("COMMIT")
            return start
        _description, statements = MIGRATIONS[version]
        try:
            for statement in statements:
                conn.execute(statement)
            broken = conn.execute("PRAGMA foreign_key_check").fetchall()
            if broken:
                raise sqlite3.IntegrityError(f"{len(broken)} rows lost their references")
            # PRAGMA takes no parameters; the value is an int we computed.
            conn.execute(f"PRAGMA user_version = {version + 1}")
            conn.execute("COMMIT")
        except sqlite3.Error as exc:
            conn.execute("ROLLBACK")
            raise StoreSchemaError(
                f"database migration to schema version {version + 1} failed, the database is "
                f"left at version {version}: {exc}"
            ) from None
        except BaseException:
            conn.execute("ROLLBACK")
            raise


# ---------------------------------------------------------------------------------------------
# Time at the edges.
# ---------------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------------
# Records.
# ---------------------------------------------------------------------------------------------


class ViewpointLike(Protocol):
    """What `add_inspection` reads from each viewpoint (core.mission.ViewpointValue fits)."""

    cell: Cell
    vwc_pct: float | None
    mean_gray: float | None
    soil_fraction: float | None
    in_range: bool
    reason: str | None


class InspectionLike(Protocol):
    """What `add_inspection` reads from a result (core.mission.InspectionResult fits)."""

    mission: int | None
    subfield: str
    verdict: str
    mean_vwc_pct: float | None
    min_vwc_pct: float | None
    max_vwc_pct: float | None
    viewpoints: Sequence[ViewpointLike]
    sensor_vwc_pct: float | None
    time_s: float
    threshold_pct: float | None
    reason: str | None


@dataclass(frozen=True)
class Mission:
    """A trip of the robot to inspect one or more subfields, as stored."""

    id: int
    subfields: tuple[str, ...]
    state: MissionState
    reason: str | None
    created_s: float
    started_s: float | None
    ended_s: float | None


@dataclass(frozen=True)
class LegRecord:
    """One executed motion command of a mission and where it left the robot."""

    mission: int
    index: int
    op: Literal["rotate", "forward"]
    amount: float
    """Commanded: degrees for rotate (positive left), mm for forward."""
    done: float
    """Executed, same unit as `amount`."""
    completed: bool
    reason: str | None
    pose: Pose | None
    time_s: float


@dataclass(frozen=True)
class StoredViewpoint:
    """What one viewpoint of a stored inspection saw, and its saved frame."""

    cell: Cell
    vwc_pct: float | None
    mean_gray: float | None
    soil_fraction: float | None
    in_range: bool
    reason: str | None
    frame: Path | None
    """The camera frame saved as PNG, None when there was none."""


@dataclass(frozen=True)
class StoredInspection:
    """An inspection result as stored, with its row id and frame files."""

    id: int
    mission: int | None
    subfield: str
    verdict: Verdict
    mean_vwc_pct: float | None
    min_vwc_pct: float | None
    max_vwc_pct: float | None
    sensor_vwc_pct: float | None
    """The sensor reading that raised the alarm (or was current when asked)."""
    threshold_pct: float | None
    reason: str | None
    viewpoints: tuple[StoredViewpoint, ...]
    time_s: float


@dataclass(frozen=True)
class Event:
    """One engine event as published (kind, time, JSON payload)."""

    id: int
    kind: str
    time_s: float
    payload: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# The store.
# ---------------------------------------------------------------------------------------------

_WAL_RETRIES = 100  # x 50 ms: as long as the 5 s busy timeout
_SAFE_NAME = re.compile(r"[^A-Za-z0-9_-]+")

_READING_COLUMNS = (
    "subfield, node, channel, raw, pin_v, sensor_v, vwc_pct, state, time, supply_v, rssi_dbm"
)


_INSERT_READING = f"INSERT INTO readings ({_READING_COLUMNS}) VALUES (?,?,?,?,?,?,?,?,?,?,?)"
_INSERT_ALARM = (
    "INSERT INTO alarms (time, subfield, from_state, to_state, vwc_pct) VALUES (?,?,?,?,?)"
)
_INSERT_EVENT = "INSERT INTO events (time, kind, payload) VALUES (?,?,?)"


def _alarm_row(change: AlarmChange) -> tuple[Any, ...]:
    return (
        float(change.time_s),
        change.subfield,
        change.previous,
        change.state,
        _num(change.vwc_pct),
    )


def _event_row(kind: str, time: float, payload: dict[str, Any]) -> tuple[Any, ...]:
    try:
        text = json.dumps(payload, ensure_ascii=False, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"event payload is not JSON: {exc}") from None
    return (float(time), kind, text)


def _num(x: float | None) -> float | None:
    """A float for SQLite, with NaN stored as NULL (SQLite would store NaN as NULL anyway,
    but silently; here it is the documented meaning: no value)."""
    if x is None:
        return None
    f = float(x)
    return None if math.isnan(f) else f


def _encode_png(frame: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", np.ascontiguousarray(frame))
    if not ok:
        raise ValueError(f"frame of shape {frame.shape} / {frame.dtype} cannot be saved as PNG")
    return data.tobytes()


def _reading_row(r: SensorReading) -> tuple[Any, ...]:
    if r.state not in READING_STATES:
        raise ValueError(f"reading state {r.state!r}: expected one of {', '.join(READING_STATES)}")
    return (
        r.subfield,
        r.node,
        r.channel,
        None if r.raw is None else int(r.raw),
        _num(r.pin_v),
        _num(r.sensor_v),
        _num(r.vwc_pct),
        r.state,
        float(r.time_s),
        _num(r.supply_v),
        _num(r.rssi_dbm),
    )


class Store:
    """The fieldwatch database; open it with `Store.open`."""

    def __init__(
        self,
        conn: sqlite3.Connection,
        path: Path,
        *,
        clock: Callable[[], float],
        readonly: bool,
        durable: bool,
    ) -> None:
        self._conn = conn
        self.path = path
        """The database file."""
        self.frames_dir = path.parent / FRAMES_DIR
        """Where inspection frames are saved as PNG files."""
        self.readonly = readonly
        self._clock = clock
        self._durable = durable

    # -- opening -------------------------------------------------------------------------------

    @classmethod
    def open(
        cls,
        path: str | Path,
        *,
        readonly: bool = False,
        clock: Callable[[], float] = _time.time,
        synchronous: Literal["FULL", "NORMAL"] = "FULL",
    ) -> Store:
        """Open (creating and migrating as needed) the database at `path`: a database file
        (an existing file, or a new path with a suffix such as `.db`), or else a data directory
        holding `fieldwatch.db`.

        `readonly=True` never creates or changes anything: a database at an older schema is
        migrated in a private in-memory copy. `clock` timestamps mission state changes made
        without an explicit time. `synchronous="NORMAL"` exists for comparison in benchmarks;
        it loses the last commits on a power cut.
        """
        if synchronous not in ("FULL", "NORMAL"):
            raise ValueError(f"synchronous must be FULL or NORMAL, not {synchronous!r}")
        p = Path(path)
        # An existing directory, or a new path without a suffix, is a data directory.
        if p.is_dir() or (not p.exists() and not p.suffix):
            p = p / DB_NAME
        try:
            if readonly:
                conn = cls._connect_readonly(p)
            else:
                p.parent.mkdir(parents=True, exist_ok=True)
                conn = sqlite3.connect(
                    str(p), isolation_level=None, check_same_thread=False, timeout=5.0
                )
                try:
                    # Refuse a newer file before touching it (WAL mode rewrites its header).
                    version = int(conn.execute("PRAGMA user_version").fetchone()[0])
                    if version > SCHEMA_VERSION:
                        raise _too_new(version)
                    cls._configure(conn, synchronous)
                    migrate(conn)
                except BaseException:
                    conn.close()
                    raise
        except sqlite3.OperationalError as exc:
            raise StoreError(f"{p}: cannot open the database ({exc})") from None
        except sqlite3.DatabaseError as exc:
            raise StoreSchemaError(f"{p}: not a fieldwatch database ({exc})") from None
        except OSError as exc:
            raise StoreError(f"{p}: cannot open the database ({exc.strerror})") from None
        return cls(conn, p, clock=clock, readonly=readonly, durable=synchronous == "FULL")

    @staticmethod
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

    @staticmethod
    def _connect_readonly(p: Path) -> sqlite3.Connection:
        if not p.is_file():
            raise StoreError(f"{p}: no such database")
        uri = f"file:{quote(str(p.resolve()))}?mode=ro"
        conn = sqlite3.connect(uri, uri=True, isolation_level=None, check_same_thread=False)
        conn.execute("PRAGMA busy_timeout = 5000")
        conn.execute("PRAGMA query_only = ON")
        version = int(conn.execute("PRAGMA user_version").fetchone()[0])
        if version > SCHEMA_VERSION:
            conn.close()
            raise _too_new(version)
        if version < SCHEMA_VERSION:
            # Never migrate someone else's file from a reader: query a migrated private copy.
            memory = sqlite3.connect(":memory:", isolation_level=None, check_same_thread=False)
            conn.backup(memory)
            conn.close()
            migrate(memory)
            memory.execute("PRAGMA query_only = ON")
            return memory
        return conn

    def close(self) -> None:
        """Close the database; every acknowledged write is already on disk."""
        self._conn.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def schema_version(self) -> int:
        return int(self._conn.execute("PRAGMA user_version").fetchone()[0])

    @property
    def synchronous(self) -> str:
        """The connection's sync level: `FULL` (the default) or `NORMAL`."""
        level = int(self._conn.execute("PRAGMA synchronous").fetchone()[0])
        return {0: "OFF", 1: "NORMAL", 2: "FULL", 3: "EXTRA"}.get(level, str(level))

    @property
    def journal_mode(self) -> str:
        return str(self._conn.execute("PRAGMA journal_mode").fetchone()[0]).lower()

    # -- writing -------------------------------------------------------------------------------

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        try:
            self._conn.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot write ({exc})") from None
        try:
            yield self._conn
        except BaseException:
            self._conn.execute("ROLLBACK")
            raise
        try:
            self._conn.execute("COMMIT")
        except sqlite3.Error as exc:
            if self._conn.in_transaction:
                self._conn.execute("ROLLBACK")
            raise StoreError(f"{self.path}: cannot write ({exc})") from None

    def _write(self, sql: str, params: Sequence[Any]) -> int:
        with self._tx() as conn:
            try:
                cur = conn.execute(sql, params)
            except sqlite3.IntegrityError as exc:
                raise ValueError(str(exc)) from None
            except sqlite3.Error as exc:
                raise StoreError(f"{self.path}: cannot write ({exc})") from None
            return int(cur.lastrowid or 0)

    def add_reading(self, reading: SensorReading) -> int:
        """Store one reading durably; returns its row id."""
        return self._write(_INSERT_READING, _reading_row(reading))

    def add_readings(self, batch: Iterable[SensorReading]) -> int:
        """Store many readings in one transaction (all or none); returns how many."""
        rows = [_reading_row(r) for r in batch]
        if not rows:
            return 0
        with self._tx() as conn:
            try:
                conn.executemany(_INSERT_READING, rows)
            except sqlite3.IntegrityError as exc:
                raise ValueError(f"reading batch rejected, nothing stored: {exc}") from None
            except sqlite3.Error as exc:
                raise StoreError(f"{self.path}: cannot write ({exc})") from None
        return len(rows)

    def add_alarm(self, change: AlarmChange) -> int:
        """Store one alarm transition (e.g. `ok` -> `dry`); returns its row id."""
        return self._write(_INSERT_ALARM, _alarm_row(change))

    def create_mission(
        self, subfields: Sequence[str], time: float | None = None, state: MissionState = "queued"
    ) -> int:
        """A new mission (normally `queued`); returns its id (ids are never reused)."""
        if state not in ("queued", "running"):
            raise ValueError(f"a new mission is queued or running, not {state!r}")
        t = self._clock() if time is None else float(time)
        return self._write(
            "INSERT INTO missions (subfields, state, created, started) VALUES (?,?,?,?)",
            (json.dumps(list(subfields)), state, t, t if state == "running" else None),
        )

    def set_mission_state(
        self,
        mission_id: int,
        state: MissionState,
        reason: str | None = None,
        time: float | None = None,
    ) -> None:
        """Move a mission to `state`; `running` sets its start time and a final state
        (done, aborted, failed, interrupted) its end time. A final state is never left."""
        if state not in MISSION_STATES:
            raise ValueError(
                f"mission state {state!r}: expected one of {', '.join(MISSION_STATES)}"
            )
        t = self._clock() if time is None else float(time)
        with self._tx() as conn:
            row = conn.execute("SELECT state FROM missions WHERE id = ?", (mission_id,)).fetchone()
            if row is None:
                raise KeyError(f"no mission {mission_id}")
            if row[0] in FINAL_MISSION_STATES and row[0] != state:
                raise ValueError(f"mission {mission_id} is {row[0]} already; it cannot be {state}")
            conn.execute(
                "UPDATE missions SET state = ?, reason = coalesce(?, reason),"
                " started = CASE WHEN ? = 'running' THEN coalesce(started, ?) ELSE started END,"
                " ended = CASE WHEN ? IN ('done', 'aborted', 'failed', 'interrupted')"
                " THEN coalesce(ended, ?) ELSE ended END"
                " WHERE id = ?",
                (state, reason, state, t, state, t, mission_id),
            )

    def set_mission_subfields(self, mission_id: int, subfields: Sequence[str]) -> None:
        """Replace the subfields of a mission not finished yet (requests merged into it)."""
        with self._tx() as conn:
            row = conn.execute("SELECT state FROM missions WHERE id = ?", (mission_id,)).fetchone()
            if row is None:
                raise KeyError(f"no mission {mission_id}")
            if row[0] in FINAL_MISSION_STATES:
                raise ValueError(
                    f"mission {mission_id} is {row[0]} already; its subfields are final"
                )
            conn.execute(
                "UPDATE missions SET subfields = ? WHERE id = ?",
                (json.dumps(list(subfields)), mission_id),
            )

    def add_leg(
        self,
        mission: int,
        index: int,
        outcome: MoveOutcome,
        pose: Pose | None,
        time: float,
    ) -> int:
        """Store one executed leg (the command, what became of it, the pose after)."""
        command = outcome.command
        if isinstance(command, Rotate):
            op, amount = "rotate", float(command.deg)
        else:
            op, amount = "forward", float(command.mm)
        return self._write(
            "INSERT INTO legs (mission, idx, op, amount, done, completed, reason,"
            " x_mm, y_mm, heading_deg, time) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
            (
                mission,
                int(index),
                op,
                amount,
                float(outcome.done),
                int(bool(outcome.completed)),
                outcome.reason,
                None if pose is None else float(pose.x_mm),
                None if pose is None else float(pose.y_mm),
                None if pose is None else float(pose.heading_deg),
                float(time),
            ),
        )

    def add_inspection(
        self, result: InspectionLike, frames: Sequence[np.ndarray | None] = ()
    ) -> int:
        """Store an inspection result (a `core.mission.InspectionResult`) and save its frames
        as PNG files in `frames/` (`m<mission>-<subfield>-i<inspection>-v<viewpoint>.png`);
        returns the inspection id.

        `frames` is empty or one BGR frame per viewpoint (None where the camera gave nothing).
        The files are written and synced before the row commits, so a stored row never
        points at a missing file (a crash in between leaves at most an unreferenced file).
        """
        if result.verdict not in VERDICTS:
            raise ValueError(f"verdict {result.verdict!r}: expected one of {', '.join(VERDICTS)}")
        viewpoints = list(result.viewpoints)
        if frames and len(frames) != len(viewpoints):
            raise ValueError(f"{len(frames)} frames for {len(viewpoints)} viewpoints")
        # Encode before taking the write lock: PNG compression is the slow part.
        pngs = [None if f is None else _encode_png(f) for f in frames] or [None] * len(viewpoints)
        written: list[Path] = []
        try:
            with self._tx() as conn:
                cur = conn.execute(
                    "INSERT INTO inspections (mission, subfield, verdict, mean_vwc_pct,"
                    " min_vwc_pct, max_vwc_pct, sensor_vwc_pct, threshold_pct, reason, time)"
                    " VALUES (?,?,?,?,?,?,?,?,?,?)",
                    (
                        result.mission,
                        result.subfield,
                        result.verdict,
                        _num(result.mean_vwc_pct),
                        _num(result.min_vwc_pct),
                        _num(result.max_vwc_pct),
                        _num(result.sensor_vwc_pct),
                        _num(getattr(result, "threshold_pct", None)),
                        getattr(result, "reason", None),
                        float(result.time_s),
                    ),
                )
                inspection = int(cur.lastrowid or 0)
                for k, (vp, png) in enumerate(zip(viewpoints, pngs, strict=True)):
                    name = None
                    if png is not None:
                        name = self._frame_name(result.mission, result.subfield, inspection, k)
                        self._save_file(self.frames_dir / name, png)
                        written.append(self.frames_dir / name)
                    conn.execute(
                        "INSERT INTO viewpoints (inspection, idx, row, col, vwc_pct, mean_gray,"
                        " soil_fraction, in_range, reason, frame) VALUES (?,?,?,?,?,?,?,?,?,?)",
                        (
                            inspection,
                            k,
                            int(vp.cell[0]),
                            int(vp.cell[1]),
                            _num(vp.vwc_pct),
                            _num(getattr(vp, "mean_gray", None)),
                            _num(getattr(vp, "soil_fraction", None)),
                            int(bool(getattr(vp, "in_range", True))),
                            getattr(vp, "reason", None),
                            None if name is None else f"{FRAMES_DIR}/{name}",
                        ),
                    )
        except sqlite3.IntegrityError as exc:
            self._unlink(written)
            raise ValueError(str(exc)) from None
        except BaseException:
            self._unlink(written)
            raise
        return inspection

    @staticmethod
    def _frame_name(mission: int | None, subfield: str, inspection: int, index: int) -> str:
        m = "none" if mission is None else f"{mission:06d}"
        s = _SAFE_NAME.sub("_", subfield) or "_"
        return f"m{m}-{s}-i{inspection:06d}-v{index + 1}.png"

    def _save_file(self, path: Path, data: bytes) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part")
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                if self._durable:
                    f.flush()
                    os.fsync(f.fileno())
            os.replace(tmp, path)
            if self._durable:
                fd = os.open(path.parent, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise StoreError(f"{path}: cannot save the frame ({exc.strerror})") from None

    @staticmethod
    def _unlink(paths: Iterable[Path]) -> None:
        for p in paths:
            p.unlink(missing_ok=True)

    def add_event(self, kind: str, time: float, payload: dict[str, Any]) -> int:
        """Store one event; the payload must be JSON-serialisable (no NaN)."""
        return self._write(_INSERT_EVENT, _event_row(kind, time, payload))

    def add_batch(
        self,
        readings: Sequence[SensorReading],
        alarms: Sequence[AlarmChange] = (),
        events: Sequence[tuple[str, float, dict[str, Any]]] = (),
    ) -> None:
        """Readings, alarm transitions and events in ONE transaction (one fsync), all or none.

        The engine flushes everything that arrived since its last write this way, so a burst of
        alarm changes (500 subfields leaving `unknown` at start-up) costs one commit, not 1,000."""
        reading_rows = [_reading_row(r) for r in readings]
        alarm_rows = [_alarm_row(a) for a in alarms]
        event_rows = [_event_row(kind, t, payload) for kind, t, payload in events]
        with self._tx() as conn:
            try:
                conn.executemany(_INSERT_READING, reading_rows)
                conn.executemany(_INSERT_ALARM, alarm_rows)
                conn.executemany(_INSERT_EVENT, event_rows)
            except sqlite3.IntegrityError as exc:
                raise ValueError(f"batch rejected, nothing stored: {exc}") from None
            except sqlite3.Error as exc:
                raise StoreError(f"{self.path}: cannot write ({exc})") from None

    def mark_interrupted(self, time: float | None = None) -> list[int]:
        """Missions left queued or running (by a crash) become `interrupted`; their ids.

        Call once at start-up, before anything moves."""
        t = self._clock() if time is None else float(time)
        with self._tx() as conn:
            ids = [
                int(r[0])
                for r in conn.execute(
                    "SELECT id FROM missions WHERE state IN ('queued', 'running') ORDER BY id"
                )
            ]
            conn.execute(
                "UPDATE missions SET state = 'interrupted', ended = ?,"
                " reason = coalesce(reason, 'fieldwatch stopped while the mission was ' || state)"
                " WHERE state IN ('queued', 'running')",
                (t,),
            )
        return ids

    # -- reading -------------------------------------------------------------------------------

    def _query(self, sql: str, params: Sequence[Any] = ()) -> sqlite3.Cursor:
        try:
            return self._conn.execute(sql, params)
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot read ({exc})") from None

    @staticmethod
    def _since(since: float | None, column: str = "time") -> tuple[str, tuple[Any, ...]]:
        if since is None:
            return "", ()
        return f" WHERE {column} >= ?", (float(since),)

    def iter_readings(self, since: float | None = None) -> Iterator[SensorReading]:
        """Readings at or after `since` (epoch s), oldest first, streamed."""
        where, params = self._since(since)
        cur = self._query(
            f"SELECT {_READING_COLUMNS} FROM readings{where} ORDER BY time, id", params
        )
        for row in cur:
            yield _reading_from(row)

    def readings(
        self, since: float | None = None, subfield: str | None = None
    ) -> list[SensorReading]:
        """Readings at or after `since` (epoch s), oldest first; optionally of one subfield."""
        if subfield is None:
            return list(self.iter_readings(since))
        sql = f"SELECT {_READING_COLUMNS} FROM readings WHERE subfield = ?"
        params: tuple[Any, ...] = (subfield,)
        if since is not None:
            sql += " AND time >= ?"
            params += (float(since),)
        return [_reading_from(r) for r in self._query(sql + " ORDER BY time, id", params)]

    def latest_readings(self) -> dict[str, SensorReading]:
        """The newest reading of each subfield (to restore the live state on restart)."""
        # Skip-scan over the (subfield, time) index: one probe per subfield, not a table scan.
        cur = self._query(
            f"""WITH RECURSIVE subs(s) AS (
                    SELECT min(subfield) FROM readings
                    UNION ALL
                    SELECT (SELECT min(subfield) FROM readings WHERE subfield > s)
                    FROM subs WHERE s IS NOT NULL)
                SELECT {_READING_COLUMNS} FROM readings WHERE id IN (
                    SELECT (SELECT id FROM readings WHERE subfield = s
                            ORDER BY time DESC, id DESC LIMIT 1)
                    FROM subs WHERE s IS NOT NULL)
                ORDER BY subfield"""
        )
        return {r.subfield: r for r in map(_reading_from, cur)}

    def alarms(self, since: float | None = None) -> list[AlarmChange]:
        """Alarm transitions at or after `since`, oldest first."""
        where, params = self._since(since)
        cur = self._query(
            "SELECT subfield, from_state, to_state, time, vwc_pct FROM alarms"
            f"{where} ORDER BY time, id",
            params,
        )
        return [AlarmChange(r[0], r[1], r[2], r[3], r[4]) for r in cur]

    def mission(self, mission_id: int) -> Mission:
        """One mission; `KeyError` when there is none with that id."""
        row = self._query(
            "SELECT id, subfields, state, reason, created, started, ended FROM missions"
            " WHERE id = ?",
            (mission_id,),
        ).fetchone()
        if row is None:
            raise KeyError(f"no mission {mission_id}")
        return _mission_from(row)

    def missions(
        self, since: float | None = None, states: Iterable[str] | None = None
    ) -> list[Mission]:
        """Missions created at or after `since`, optionally only in `states`, oldest first."""
        sql = "SELECT id, subfields, state, reason, created, started, ended FROM missions"
        clauses: list[str] = []
        params: list[Any] = []
        if since is not None:
            clauses.append("created >= ?")
            params.append(float(since))
        if states is not None:
            wanted = list(states)
            clauses.append(f"state IN ({', '.join('?' * len(wanted)) or 'NULL'})")
            params.extend(wanted)
        if clauses:
            sql += " WHERE " + " AND ".join(clauses)
        return [_mission_from(r) for r in self._query(sql + " ORDER BY id", params)]

    def legs(self, mission: int) -> list[LegRecord]:
        """The legs of one mission in order."""
        cur = self._query(
            "SELECT mission, idx, op, amount, done, completed, reason, x_mm, y_mm, heading_deg,"
            " time FROM legs WHERE mission = ? ORDER BY idx",
            (mission,),
        )
        return [
            LegRecord(
                mission=r[0],
                index=r[1],
                op=r[2],
                amount=r[3],
                done=r[4],
                completed=bool(r[5]),
                reason=r[6],
                pose=None if r[7] is None else Pose(r[7], r[8], r[9]),
                time_s=r[10],
            )
            for r in cur
        ]

    def inspections(
        self, since: float | None = None, limit: int | None = None
    ) -> list[StoredInspection]:
        """Inspections at or after `since`, oldest first; with `limit`, only the newest
        `limit` of them (still oldest first)."""
        where, params = self._since(since)
        sql = (
            "SELECT id, mission, subfield, verdict, mean_vwc_pct, min_vwc_pct, max_vwc_pct,"
            " sensor_vwc_pct, threshold_pct, reason, time"
            f" FROM inspections{where} ORDER BY time DESC, id DESC"
        )
        if limit is not None:
            sql += " LIMIT ?"
            params = (*params, max(0, int(limit)))
        heads = list(self._query(sql, params))
        heads.reverse()
        if not heads:
            return []
        ids = [h[0] for h in heads]
        vps: dict[int, list[StoredViewpoint]] = {i: [] for i in ids}
        # Chunked so a large export never exceeds SQLite's limit on bound parameters.
        for start in range(0, len(ids), 500):
            chunk = ids[start : start + 500]
            cur = self._query(
                "SELECT inspection, row, col, vwc_pct, mean_gray, soil_fraction, in_range,"
                " reason, frame FROM viewpoints"
                f" WHERE inspection IN ({', '.join('?' * len(chunk))}) ORDER BY inspection, idx",
                chunk,
            )
            for r in cur:
                frame = None if r[8] is None else self.path.parent / r[8]
                vps[r[0]].append(
                    StoredViewpoint((r[1], r[2]), r[3], r[4], r[5], bool(r[6]), r[7], frame)
                )
        return [
            StoredInspection(
                id=h[0],
                mission=h[1],
                subfield=h[2],
                verdict=h[3],
                mean_vwc_pct=h[4],
                min_vwc_pct=h[5],
                max_vwc_pct=h[6],
                sensor_vwc_pct=h[7],
                threshold_pct=h[8],
                reason=h[9],
                viewpoints=tuple(vps[h[0]]),
                time_s=h[10],
            )
            for h in heads
        ]

    def iter_events(self, since: float | None = None, kind: str | None = None) -> Iterator[Event]:
        """Events at or after `since`, oldest first, streamed; optionally of one kind."""
        where, params = self._since(since)
        if kind is not None:
            where += (" AND" if where else " WHERE") + " kind = ?"
            params = (*params, kind)
        cur = self._query(
            f"SELECT id, kind, time, payload FROM events{where} ORDER BY time, id", params
        )
        for r in cur:
            yield Event(r[0], r[1], r[2], json.loads(r[3]))

    def events(self, since: float | None = None, kind: str | None = None) -> list[Event]:
        """Events at or after `since`, oldest first; optionally of one kind."""
        return list(self.iter_events(since, kind))


def _reading_from(row: Sequence[Any]) -> SensorReading:
    return SensorReading(
        subfield=row[0],
        node=row[1],
        channel=row[2],
        raw=row[3],
        pin_v=row[4],
        sensor_v=row[5],
        vwc_pct=row[6],
        state=row[7],
        time_s=row[8],
        supply_v=row[9],
        rssi_dbm=row[10],
    )


def _mission_from(row: Sequence[Any]) -> Mission:
    return Mission(
        id=row[0],
        subfields=tuple(json.loads(row[1])),
        state=row[2],
        reason=row[3],
        created_s=row[4],
        started_s=row[5],
        ended_s=row[6],
    )
