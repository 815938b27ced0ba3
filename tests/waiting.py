"""Waiting in tests: poll a condition, or read a stream, until it holds — bounded in wall time,
failing with what was awaited. (Virtual-time waits are tests/core/test_engine_fixtures.py's.)"""

from __future__ import annotations

import asyncio
import inspect
import time
from collections.abc import AsyncIterable, Awaitable, Callable
from typing import Any, TypeVar

from textual.pilot import Pilot

T = TypeVar("T")

WAIT_S = 60.0
"""Default bound: generous, since the machine the tests run on may be loaded."""


def describe(cond: Callable[..., object]) -> str:
    """The condition as written (its source line), for a failure message."""
    try:
        source = " ".join(line.strip() for line in inspect.getsource(cond).splitlines())
    except (OSError, TypeError):
        return repr(cond)
    return source if len(source) <= 200 else source[:197] + "..."


def _failure(
    cond: Callable[..., object],
    timeout_s: float,
    what: str | None,
    seen: Callable[[], object] | None,
) -> AssertionError:
    message = f"{what or describe(cond)}: not within {timeout_s:g} s"
    if seen is not None:
        message += f"; seen: {seen()}"
    return AssertionError(message)


def wait_for(
    cond: Callable[[], object],
    timeout_s: float,
    what: str | None = None,
    *,
    seen: Callable[[], object] | None = None,
    step_s: float = 0.005,
) -> None:
    """Poll `cond` (set by another thread or process) until true; fail after `timeout_s` of
    wall time naming `what` (default: the condition's source) and what `seen()` says then."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise _failure(cond, timeout_s, what, seen)
        time.sleep(step_s)


async def _poll(
    cond: Callable[[], object],
    timeout_s: float,
    what: str | None,
    seen: Callable[[], object] | None,
    pause: Callable[[], Awaitable[None]],
) -> None:
    deadline = time.monotonic() + timeout_s
    try:
        # The outer bound also ends a pause that hangs (the loop itself wedged).
        async with asyncio.timeout(timeout_s + 5.0):
            while not cond():
                if time.monotonic() > deadline:
                    raise _failure(cond, timeout_s, what, seen)
                await pause()
    except TimeoutError:
        raise _failure(cond, timeout_s, what, seen) from None


async def eventually(
    cond: Callable[[], object],
    timeout_s: float = WAIT_S,
    what: str | None = None,
    *,
    seen: Callable[[], object] | None = None,
    step_s: float = 0.005,
) -> None:
    """Let the event loop run until `cond()` holds (polling; `wait_for`'s rules)."""
    await _poll(cond, timeout_s, what, seen, lambda: asyncio.sleep(step_s))


async def until(
    pilot: Pilot[Any],
    cond: Callable[[], object],
    timeout_s: float = WAIT_S,
    what: str | None = None,
    *,
    seen: Callable[[], object] | None = None,
    step_s: float = 0.02,
) -> None:
    """Let a Textual app run under `pilot` until `cond()` holds (`wait_for`'s rules)."""
    await _poll(cond, timeout_s, what, seen, lambda: pilot.pause(step_s))


async def first(
    stream: AsyncIterable[T],
    pred: Callable[[T], object],
    timeout_s: float = WAIT_S,
    what: str | None = None,
) -> T:
    """The first item of `stream` (a client's events, a connection's messages) that `pred`
    accepts; fails if none comes within `timeout_s` of wall time or the stream ends."""
    try:
        async with asyncio.timeout(timeout_s):
            async for item in stream:
                if pred(item):
                    return item
    except TimeoutError:
        raise AssertionError(f"{what or describe(pred)}: none within {timeout_s:g} s") from None
    raise AssertionError(f"{what or describe(pred)}: the stream ended first")
