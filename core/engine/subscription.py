"""One subscriber's bounded queue of the engine's event messages."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from typing import Any

from core.protocol import Message


class Subscription:
    """One subscriber's bounded event queue; an async iterator of event messages.

    A subscriber that lets more than `maxsize` events pile up is dropped: its iteration
    ends (after `dropped` is set) and the engine never waits for it.
    """

    _END: Any = object()

    def __init__(self, maxsize: int, on_close: Callable[[Subscription], None]) -> None:
        self.maxsize = maxsize
        self._queue: asyncio.Queue[Any] = asyncio.Queue()
        self._on_close = on_close
        self.closed = False
        self.dropped: str | None = None
        """Why the engine dropped this subscription (None while open or closed by its owner)."""

    def offer(self, message: Message) -> bool:
        if self.closed:
            return False
        if self._queue.qsize() >= self.maxsize:
            self._end(f"more than {self.maxsize} events unread")
            return False
        self._queue.put_nowait(message)
        return True

    def _end(self, dropped: str | None) -> None:
        if self.closed:
            return
        self.closed = True
        self.dropped = dropped
        while not self._queue.empty():
            self._queue.get_nowait()
        self._queue.put_nowait(self._END)
        self._on_close(self)

    def close(self) -> None:
        """Stop receiving events."""
        self._end(None)

    def pending(self) -> int:
        return self._queue.qsize()

    def get_nowait(self) -> Message:
        """The next event if one is waiting; raises `EOFError` when ended, `LookupError` if none."""
        if self._queue.empty():
            raise LookupError("no event waiting")
        item = self._queue.get_nowait()
        if item is self._END:
            self._queue.put_nowait(self._END)
            raise EOFError(self.dropped or "subscription closed")
        return item

    async def get(self) -> Message:
        """The next event; raises `EOFError` when the subscription has ended."""
        item = await self._queue.get()
        if item is self._END:
            self._queue.put_nowait(self._END)
            raise EOFError(self.dropped or "subscription closed")
        return item

    def __aiter__(self) -> AsyncIterator[Message]:
        return self

    async def __anext__(self) -> Message:
        try:
            return await self.get()
        except EOFError:
            raise StopAsyncIteration from None
