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

Modules: `schema` (migrations), `db` (the connection), one per table family (`readings`,
`missions`, `inspections`, `events`), and `store` (the `Store` that composes them).
"""

from core.store.errors import StoreError, StoreSchemaError
from core.store.events import Event
from core.store.inspections import (
    VERDICTS,
    InspectionLike,
    StoredInspection,
    StoredViewpoint,
    Verdict,
    ViewpointLike,
)
from core.store.missions import (
    FINAL_MISSION_STATES,
    MISSION_STATES,
    LegRecord,
    Mission,
    MissionState,
)
from core.store.readings import READING_STATES
from core.store.schema import MIGRATIONS, SCHEMA_VERSION, migrate
from core.store.store import Store

__all__ = [
    "FINAL_MISSION_STATES",
    "MIGRATIONS",
    "MISSION_STATES",
    "READING_STATES",
    "SCHEMA_VERSION",
    "VERDICTS",
    "Event",
    "InspectionLike",
    "LegRecord",
    "Mission",
    "MissionState",
    "Store",
    "StoreError",
    "StoreSchemaError",
    "StoredInspection",
    "StoredViewpoint",
    "Verdict",
    "ViewpointLike",
    "migrate",
]
