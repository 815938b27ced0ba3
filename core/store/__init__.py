"""Durable history in SQLite: readings, alarms, missions and legs, inspections with frames, events.
`schema`, `db` (the connection), one module per table family, and `store.Store` composing them."""

from core.store.errors import StoreError, StoreSchemaError
from core.store.events import LoggedEvent
from core.store.missions import MISSION_STATES, LegRecord, Mission
from core.store.readings import READING_STATES
from core.store.schema import MIGRATIONS, SCHEMA_VERSION, migrate
from core.store.store import Store

__all__ = [
    "MIGRATIONS",
    "MISSION_STATES",
    "READING_STATES",
    "SCHEMA_VERSION",
    "LegRecord",
    "LoggedEvent",
    "Mission",
    "Store",
    "StoreError",
    "StoreSchemaError",
    "migrate",
]
