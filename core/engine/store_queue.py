"""The engine's store calls: inline, or in one ordered queue run off the loop by `run_blocking`."""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

from core.errors import FieldwatchError

log = logging.getLogger("fieldwatch.engine")

RunBlocking = Callable[..., Awaitable[Any]]
"""`run_blocking(fn, *args)` runs a blocking call elsewhere (a worker thread) and awaits it."""
# What a failing store raises: turned into a `fault` event, the engine carries on.
STORE_ERRORS = (FieldwatchError, ValueError, KeyError, OSError)
T = TypeVar("T")


class NoHistory:
    """The `HistoryStore` of an engine that keeps no history: every write is dropped, every
    read is empty, and missions get no id from it (0: the engine numbers them itself)."""

    def add_batch(self, readings: Any, alarms: Any = (), events: Any = ()) -> None:
        return None

    def add_alarm(self, change: Any) -> int:
        return 0

    def add_event(self, kind: str, time: float, payload: Any) -> int:
        return 0

    def create_mission(self, subfields: Any, time: float | None = None, state: Any = "") -> int:
        return 0

    def set_mission_state(self, *args: Any) -> None:
        return None

    def set_mission_subfields(self, mission_id: int, subfields: Any) -> None:
        return None

    def add_leg(self, *args: Any) -> int:
        return 0

    def add_inspection(self, result: Any, frames: Any = ()) -> int:
        return 0

    def mark_interrupted(self, time: float | None = None) -> list[int]:
        return []

    def mission(self, mission_id: int) -> Any:
        raise KeyError(mission_id)

    def inspections(self, since: float | None = None, limit: int | None = None) -> list[Any]:
        return []


class StoreQueue:
    """Every call to the store, in the order it was made.

    Calls are the store's bound methods (`queue.put(store.add_leg, ...)`), so a misspelt one
    fails where it is written. Without `run_blocking` every call runs inline, as it is made.
    With it, every call (read or write) goes into one queue that one task drains in order
    through `run_blocking`, so the loop never waits for an fsync: `put` does not wait for the
    call, `call` does (for a result), `flush` waits for everything before it. A store error
    goes to `on_failure(method name, exc)`.
    """

    def __init__(
        self,
        run_blocking: RunBlocking | None,
        on_failure: Callable[[str, BaseException], None],
    ) -> None:
        self._run_blocking = run_blocking
        self._on_failure = on_failure
        # One FIFO with one consumer: the store is used by one thread at a time and writes
        # keep the order they were made in.
        self._queue: asyncio.Queue[tuple[str, Callable[[], Any], asyncio.Future[Any] | None]]
        self._queue = asyncio.Queue()
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        """Start the queue's consumer (only with `run_blocking`)."""
        if self._run_blocking is not None:
            self._task = asyncio.create_task(self._worker(), name="engine store")

    def put(self, method: Callable[..., Any], *args: Any) -> None:
        """Have the store do `method(*args)` (in order, after every call made before)."""
        call = functools.partial(method, *args)
        if self._task is None:
            self._inline(_name(method), call)
        else:
            self._queue.put_nowait((_name(method), call, None))

    async def call(self, method: Callable[..., T], *args: Any) -> T | None:
        """`method(*args)`'s result once it (and every call made before it) has run; None when
        it failed (a `fault` event says why)."""
        return await self._enqueue(_name(method), functools.partial(method, *args))

    async def flush(self) -> None:
        """Wait until every call made so far has run."""
        await self._enqueue("flush", lambda: None)

    async def _enqueue(self, name: str, call: Callable[[], Any]) -> Any:
        if self._task is None:
            return self._inline(name, call)
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._queue.put_nowait((name, call, fut))
        # Shielded: a caller cancelled (engine stop) leaves the write to finish in the queue.
        return await asyncio.shield(fut)

    def _inline(self, method: str, call: Callable[[], Any]) -> Any:
        try:
            return call()
        except STORE_ERRORS as exc:
            self._on_failure(method, exc)
            return None

    async def _worker(self) -> None:
        """The one consumer of the queue: each call in turn, through `run_blocking`."""
        assert self._run_blocking is not None
        queue = self._queue
        while True:
            method, call, fut = await queue.get()
            try:
                value = await self._run_blocking(call)
            except STORE_ERRORS as exc:
                self._on_failure(method, exc)
                value = None
            except Exception as exc:  # a bug or a closed store: the caller hears of it
                if fut is None:
                    log.exception("store.%s failed", method)
                    self._on_failure(method, exc)
                elif not fut.done():
                    fut.set_exception(exc)
                queue.task_done()
                continue
            if fut is not None and not fut.done():
                fut.set_result(value)
            queue.task_done()

    async def drain(self) -> None:
        """Wait until every call made so far has run, then end the consumer task."""
        task = self._task
        if task is None:
            return
        try:
            await self._queue.join()
        finally:
            # Calls made from now on run inline: the worker thread is idle.
            self._task = None
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


def _name(method: Callable[..., Any]) -> str:
    return getattr(method, "__name__", type(method).__name__)
