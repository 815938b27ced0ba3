"""Injectable clocks for the engine: real time, N-times-faster time, and virtual time for tests."""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Protocol

from core.checks import positive, require
from core.errors import InputError

# 2026-01-01T00:00:00Z: where a ManualClock starts unless told otherwise, so ISO times look real.
DEFAULT_EPOCH = 1_767_225_600.0


def iso_utc(t: float) -> str:
    """Epoch seconds -> ISO 8601 UTC with millisecond precision and a `Z` suffix."""
    dt = datetime.fromtimestamp(t, tz=UTC)
    return dt.strftime("%Y-%m-%dT%H:%M:%S.") + f"{dt.microsecond // 1000:03d}Z"


def parse_iso(text: str) -> float:
    """ISO 8601 date or date-time -> epoch seconds; no offset means UTC. `InputError` if bad."""
    s = text.strip()
    if s.endswith(("Z", "z")):
        s = s[:-1] + "+00:00"
    try:
        dt = datetime.fromisoformat(s)
    except ValueError:
        raise InputError(
            f"{text!r}: not an ISO 8601 time (expected e.g. 2026-12-13 or 2026-12-13T22:00:00Z)"
        ) from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return dt.timestamp()


class Clock(Protocol):
    """The engine's time: epoch seconds on its own timeline, and sleeping on it."""

    def now(self) -> float:
        """Seconds since the Unix epoch on this clock's timeline."""
        ...

    async def sleep(self, seconds: float) -> None:
        """Return after `seconds` of this clock's time have passed."""
        ...

    def iso(self, t: float | None = None) -> str:
        """`t` (default: now) as ISO 8601 UTC with a `Z` suffix."""
        ...


class SystemClock:
    """Wall-clock time."""

    def now(self) -> float:
        return time.time()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds))

    def iso(self, t: float | None = None) -> str:
        return iso_utc(self.now() if t is None else t)


class ScaledClock:
    """Time running `speed` times faster than real time, starting at `start` (default: now).

    The simulator and the engine share one, so a 6 h cooldown passes in minutes at speed 100.
    """

    def __init__(self, speed: float = 1.0, start: float | None = None) -> None:
        require("speed", speed, positive)
        self.speed = float(speed)
        self._origin = time.time() if start is None else float(start)
        self._mono0 = time.monotonic()

    def now(self) -> float:
        return self._origin + (time.monotonic() - self._mono0) * self.speed

    def real_seconds(self, seconds: float) -> float:
        """How long `seconds` of this clock's time last in real time."""
        return seconds / self.speed

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds) / self.speed)

    def iso(self, t: float | None = None) -> str:
        return iso_utc(self.now() if t is None else t)


class ManualClock:
    """Virtual time for tests: it moves only when told (`advance`) or when the loop is idle.

    With `auto=True` (the default) a driver task jumps time to the next sleeper's deadline
    whenever nothing else on the event loop is ready to run, so code that sleeps for hours
    completes at once, in order, and tests never wait on wall time.

    Work on a real thread (an executor) leaves the loop idle while it runs; wrap its await
    in `held()` so virtual time stands still until it is back instead of racing ahead.
    """

    def __init__(self, start: float = DEFAULT_EPOCH, *, auto: bool = True) -> None:
        self._now = float(start)
        self.auto = auto
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._seq = itertools.count()
        self._driver: asyncio.Task[None] | None = None
        self._wake: asyncio.Event | None = None
        self._driver_loop: asyncio.AbstractEventLoop | None = None
        self._holds = 0

    def now(self) -> float:
        return self._now

    def iso(self, t: float | None = None) -> str:
        return iso_utc(self._now if t is None else t)

    @property
    def sleepers(self) -> int:
        """How many sleeps are pending (cancelled ones excluded)."""
        return sum(1 for _, _, f in self._sleepers if not f.done())

    async def sleep(self, seconds: float) -> None:
        if seconds <= 0:
            await asyncio.sleep(0)
            return
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        heapq.heappush(self._sleepers, (self._now + seconds, next(self._seq), fut))
        if self.auto:
            self._ensure_driver(loop)
            assert self._wake is not None
            self._wake.set()
        await fut

    def advance(self, seconds: float) -> None:
        """Move time forward by `seconds`, waking every sleeper whose deadline has come."""
        if seconds < 0:
            raise ValueError("time does not go backwards")
        self._set(self._now + seconds)

    async def run_for(self, seconds: float) -> None:
        """Advance by `seconds` deadline by deadline, letting woken tasks run at each one."""
        end = self._now + seconds
        while True:
            await _settle()
            self._drop_cancelled()
            if not self._sleepers or self._sleepers[0][0] > end:
                break
            self._set(self._sleepers[0][0])
        self._set(max(self._now, end))
        await _settle()

    @contextlib.contextmanager
    def held(self) -> Iterator[None]:
        """While inside, the auto driver does not move time (real work is in progress)."""
        self._holds += 1
        try:
            yield
        finally:
            self._holds -= 1
            if self._wake is not None:
                self._wake.set()

    def _set(self, t: float) -> None:
        self._now = max(self._now, t)
        while self._sleepers and self._sleepers[0][0] <= self._now:
            _, _, fut = heapq.heappop(self._sleepers)
            if not fut.done():
                fut.set_result(None)

    def _drop_cancelled(self) -> None:
        while self._sleepers and self._sleepers[0][2].done():
            heapq.heappop(self._sleepers)

    def _ensure_driver(self, loop: asyncio.AbstractEventLoop) -> None:
        if self._driver is not None and not self._driver.done() and self._driver_loop is loop:
            return
        self._wake = asyncio.Event()
        self._driver_loop = loop
        self._driver = loop.create_task(self._drive(), name="ManualClock driver")

    async def _drive(self) -> None:
        assert self._wake is not None
        while True:
            self._drop_cancelled()
            if not self._sleepers or self._holds:
                self._wake.clear()
                await self._wake.wait()
                continue
            if await _idle() and not self._holds:
                self._drop_cancelled()
                if self._sleepers:
                    self._set(self._sleepers[0][0])


async def _settle(rounds: int = 50) -> None:
    """Yield until the loop has nothing else ready (bounded), so woken tasks get to run."""
    for _ in range(rounds):
        if await _idle():
            return


async def _idle() -> bool:
    """Yield once; True when, on resuming, no other callback is waiting to run."""
    await asyncio.sleep(0)
    ready = getattr(asyncio.get_running_loop(), "_ready", None)
    # Without the loop's ready queue (another loop implementation), several plain yields
    # are the best available approximation of "everyone else is waiting".
    if ready is None:
        for _ in range(20):
            await asyncio.sleep(0)
        return True
    return len(ready) == 0
