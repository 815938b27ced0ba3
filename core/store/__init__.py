"""Durable history in SQLite: readings, alarms, missions and legs, inspections with frames, events.
`schema`, `db` (the connection), one module per table family, and `store.Store` composing them."""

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
