"""Clocks: ISO formatting, the scaled clock's rate, and the virtual clock's auto-advance."""

from __future__ import annotations

import asyncio
import threading
import time
from datetime import UTC, datetime

import pytest

from core.clock import DEFAULT_EPOCH, ManualClock, ScaledClock, SystemClock, iso_utc, parse_iso


def test_iso_is_utc_with_millis_and_z() -> None:
    t = datetime(2026, 12, 13, 22, 0, 5, 250_000, tzinfo=UTC).timestamp()
    assert iso_utc(t) == "2026-12-13T22:00:05.250Z"
    assert parse_iso("2026-12-13T22:00:05.250Z") == pytest.approx(t)
    assert parse_iso("2026-12-13T23:00:05.250+01:00") == pytest.approx(t)
    assert ManualClock(t).iso() == "2026-12-13T22:00:05.250Z"


def test_default_epoch_is_new_year_2026() -> None:
    assert iso_utc(DEFAULT_EPOCH) == "2026-01-01T00:00:00.000Z"


def test_system_clock_is_wall_time() -> None:
    c = SystemClock()
    assert abs(c.now() - time.time()) < 1.0
    assert c.iso().endswith("Z")


async def test_scaled_clock_runs_faster() -> None:
    c = ScaledClock(speed=1000.0, start=DEFAULT_EPOCH)
    t0 = c.now()
    real0 = time.monotonic()
    await c.sleep(20.0)  # 20 clock seconds = 20 ms real
    real = time.monotonic() - real0
    elapsed = c.now() - t0
    assert elapsed >= 20.0
    assert real < 1.0
    assert elapsed == pytest.approx(real * 1000.0, rel=0.2)
    with pytest.raises(ValueError):
        ScaledClock(0)


async def test_manual_clock_sleeps_complete_in_order_without_wall_time() -> None:
    clock = ManualClock()
    woke: list[tuple[str, float]] = []

    async def sleeper(name: str, s: float) -> None:
        await clock.sleep(s)
        woke.append((name, clock.now() - DEFAULT_EPOCH))

    real0 = time.monotonic()
    await asyncio.gather(sleeper("hour", 3600), sleeper("minute", 60), sleeper("day", 86400))
    assert time.monotonic() - real0 < 1.0
    assert woke == [("minute", 60.0), ("hour", 3600.0), ("day", 86400.0)]


async def test_manual_clock_waits_while_others_are_busy() -> None:
    """Time does not jump while some task still has work to do on the loop."""
    clock = ManualClock()
    steps = 0

    async def busy() -> None:
        nonlocal steps
        for _ in range(200):
            steps += 1
            await asyncio.sleep(0)

    async def sleeper() -> float:
        await clock.sleep(10)
        return steps

    busy_task = asyncio.create_task(busy())
    seen = await sleeper()
    await busy_task
    assert seen == 200


async def test_manual_clock_without_auto_moves_only_when_told() -> None:
    clock = ManualClock(auto=False)
    done = asyncio.Event()

    async def sleeper() -> None:
        await clock.sleep(5)
        done.set()

    task = asyncio.create_task(sleeper())
    for _ in range(20):
        await asyncio.sleep(0)
    assert not done.is_set()
    assert clock.sleepers == 1
    clock.advance(4.9)
    await asyncio.sleep(0)
    assert not done.is_set()
    clock.advance(0.1)
    await task
    assert done.is_set()
    with pytest.raises(ValueError):
        clock.advance(-1)


async def test_manual_clock_run_for_steps_deadline_by_deadline() -> None:
    clock = ManualClock(auto=False)
    ticks: list[float] = []

    async def ticker() -> None:
        while True:
            await clock.sleep(1.0)
            ticks.append(clock.now() - DEFAULT_EPOCH)

    task = asyncio.create_task(ticker())
    await clock.run_for(5.5)
    task.cancel()
    assert ticks == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert clock.now() - DEFAULT_EPOCH == 5.5


async def test_cancelled_sleep_does_not_block_time() -> None:
    clock = ManualClock()
    task = asyncio.create_task(clock.sleep(100))
    await asyncio.sleep(0)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    await clock.sleep(1)
    assert clock.now() - DEFAULT_EPOCH == 1.0
    assert clock.sleepers == 0


async def test_a_held_clock_stands_still_while_a_thread_works() -> None:
    clock = ManualClock()
    gate = threading.Event()
    t0 = clock.now()
    sleeper = asyncio.create_task(clock.sleep(10.0))
    with clock.held():
        work = asyncio.get_running_loop().run_in_executor(None, gate.wait, 10.0)
        # The loop is idle while the thread blocks; without the hold time would jump.
        await asyncio.sleep(0.05)
        assert clock.now() == t0 and not sleeper.done()
        gate.set()
        assert await work
    await asyncio.wait_for(sleeper, 5.0)
    assert clock.now() == t0 + 10.0
