"""Engine events as stored: kind, time and a JSON payload."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from core.store.db import Db, since_clause

INSERT_EVENT = "INSERT INTO events (time, kind, payload) VALUES (?,?,?)"


@dataclass(frozen=True)
class LoggedEvent:
    """One engine event as the store's event log keeps it (row id, kind, time, the message
    without its type/kind/time as a JSON payload): not `core.protocol.Event`, a value."""

    id: int
    kind: str
    time_s: float
    payload: dict[str, Any] = field(default_factory=dict)


def event_row(kind: str, time: float, payload: dict[str, Any]) -> tuple[Any, ...]:
    """An event as the values of `INSERT_EVENT`; `ValueError` for a payload JSON cannot hold."""
    try:
        text = json.dumps(payload, ensure_ascii=False, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"event payload is not JSON: {exc}") from None
    return (float(time), kind, text)


def add_event(db: Db, kind: str, time: float, payload: dict[str, Any]) -> int:
    return db.write(INSERT_EVENT, event_row(kind, time, payload))


def iter_events(
    db: Db, since: float | None = None, kind: str | None = None
) -> Iterator[LoggedEvent]:
    where, params = since_clause(since)
    if kind is not None:
        where += (" AND" if where else " WHERE") + " kind = ?"
        params = (*params, kind)
    cur = db.query(f"SELECT id, kind, time, payload FROM events{where} ORDER BY time, id", params)
    for r in cur:
        yield LoggedEvent(r[0], r[1], r[2], json.loads(r[3]))
