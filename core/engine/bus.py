"""The engine's event bus: each event to every subscriber, and the logged kinds to the store."""

from __future__ import annotations

import contextlib
from typing import Protocol

from core.devices import HistoryStore
from core.engine.store_queue import StoreQueue
from core.engine.subscription import Subscription
from core.protocol import Event, Message

# Events kept in the store's event log; readings and poses have tables (or are too many).
STORED_KINDS = frozenset({"alarm", "mission", "inspection", "link", "fault", "state", "map"})


class Publish(Protocol):
    """`EventBus.publish`, as the parts are handed it."""

    def __call__(self, event: Event, *, stored: bool | None = None) -> None: ...


class EventBus:
    """Publishes events to the subscribers; `store` (None: none) logs the logged kinds."""

    def __init__(self, stores: StoreQueue, store: HistoryStore | None, queue_size: int) -> None:
        self._stores = stores
        self._store = store
        self._queue_size = queue_size
        self._subscribers: list[Subscription] = []

    def publish(self, event: Event, *, stored: bool | None = None) -> None:
        """Send `event` out; `stored` overrides whether its kind goes to the event log."""
        message = event.to_message()
        kind = message["kind"]
        if (stored if stored is not None else kind in STORED_KINDS) and self._store is not None:
            self._stores.put(self._store.add_event, kind, event.time_s, payload(message))
        for sub in list(self._subscribers):
            sub.offer(message)

    def subscribe(self, maxsize: int | None = None) -> Subscription:
        """A new subscriber's event queue (events from now on)."""
        sub = Subscription(maxsize or self._queue_size, self._unsubscribe)
        self._subscribers.append(sub)
        return sub

    def close(self) -> None:
        """End every subscription."""
        for sub in list(self._subscribers):
            sub.close()

    def _unsubscribe(self, sub: Subscription) -> None:
        with contextlib.suppress(ValueError):
            self._subscribers.remove(sub)


def payload(message: Message) -> Message:
    """An event message without what the event log stores in columns of its own."""
    return {k: v for k, v in message.items() if k not in ("type", "kind", "time")}
