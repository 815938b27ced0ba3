"""The engine's store off the event loop: a slow commit holds up neither events nor e-stop,
writes keep their order, readings are published only once committed, stop drains the queue."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from test_engine_fixtures import FakeRobot, dock_pose, make_field, sample, specs
from waiting import eventually

from core.clock import ManualClock
from core.engine import Engine, EngineSettings, Subscription
from core.sensors import AlarmPolicy
from core.store import Store

POLICY = AlarmPolicy(threshold_pct=20.0, hysteresis_pct=3.0, debounce=3, max_age_s=120.0)
# Real time allowed for what must not wait for the store (generous: a loaded 2-core machine).
PROMPT_S = 2.0


class GatedStore:
    """A real Store whose `add_batch` can be held on a threading.Event, recording every call
    (name, arguments, thread) and how many ran at once."""

    def __init__(self, store: Store) -> None:
        self.store = store
        self.gate = threading.Event()
        self.gate.set()
        self.entered = threading.Event()
        self.calls: list[tuple[str, tuple[Any, ...]]] = []
        self.threads: set[int] = set()
        self.max_active = 0
        self._active = 0
        self._lock = threading.Lock()

    def hold(self) -> None:
        """The next `add_batch` waits until `release()`."""
        self.entered.clear()
        self.gate.clear()

    def release(self) -> None:
        self.gate.set()

    def __getattr__(self, name: str) -> Any:
        fn = getattr(self.store, name)
        if not callable(fn):
            return fn

        def call(*args: Any) -> Any:
            with self._lock:
                self._active += 1
                self.max_active = max(self.max_active, self._active)
                self.threads.add(threading.get_ident())
                self.calls.append((name, args))
            try:
                if name == "add_batch":
                    self.entered.set()
                    # Bounded, so a broken engine fails the test instead of hanging it.
                    self.gate.wait(30.0)
                return fn(*args)
            finally:
                with self._lock:
                    self._active -= 1

        return call


@dataclass
class Rig:
    engine: Engine
    store: GatedStore
    robot: FakeRobot
    sub: Subscription
    path: Path


def _runner(executor: ThreadPoolExecutor) -> Callable[..., Any]:
    async def run_blocking(fn: Callable[..., Any], *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(executor, fn, *args)

    return run_blocking


@pytest.fixture
async def rig(tmp_path: Path) -> AsyncIterator[Rig]:
    # Virtual time that never moves by itself: only real threads and the loop run here.
    clock = ManualClock(auto=False)
    fmap = make_field()
    robot = FakeRobot(clock, fmap, dock_pose(fmap))
    path = tmp_path / "fieldwatch.db"
    store = GatedStore(Store.open(path, clock=clock.now))
    executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="test-store")
    engine = Engine(
        fmap,
        sensors=specs(),
        robot=robot,
        store=store,
        clock=clock,
        settings=EngineSettings(alarm=POLICY, heartbeat_s=0.0, auto_dispatch=False),
        estimator=len,
        run_blocking=_runner(executor),
    )
    sub = engine.subscribe()
    await engine.start()
    try:
        yield Rig(engine, store, robot, sub, path)
    finally:
        store.release()
        await engine.stop()
        executor.shutdown(wait=True)
        store.store.close()


def _drain(sub: Subscription) -> list[dict[str, Any]]:
    out = []
    while True:
        try:
            out.append(sub.get_nowait())
        except LookupError:
            return out


async def _held_batch(rig: Rig, sid: str = "S1", vwc: float = 30.0) -> None:
    """A reading whose commit is now blocked in the store's worker thread."""
    rig.store.hold()
    rig.engine.accept(sample(_spec(sid), vwc))
    assert await asyncio.to_thread(rig.store.entered.wait, 10.0), "add_batch never started"


def _spec(sid: str) -> Any:
    return next(s for s in specs() if s.subfield == sid)


def _stored_readings(path: Path) -> int:
    with Store.open(path, readonly=True) as reader:
        return len(reader.readings())


async def test_estop_and_events_go_out_while_a_commit_is_blocked(rig: Rig) -> None:
    await _held_batch(rig)
    _drain(rig.sub)
    t0 = time.monotonic()
    reply = await asyncio.wait_for(rig.engine.handle({"id": 1, "cmd": "estop"}), PROMPT_S)
    assert reply == {"type": "reply", "id": 1, "ok": True}
    assert ("estop", None) in rig.robot.log
    assert time.monotonic() - t0 < PROMPT_S
    # A stored kind of event (link) still reaches subscribers while its write waits in line.
    rig.engine.set_link("sensors", "down")
    events = _drain(rig.sub)
    assert any(e["kind"] == "link" and e["state"] == "down" for e in events)
    assert any(e["kind"] == "robot" and e["state"] == "estopped" for e in events)
    assert rig.store.gate.is_set() is False  # all of the above while the commit was held
    ping = await asyncio.wait_for(rig.engine.handle({"id": 2, "cmd": "ping"}), PROMPT_S)
    assert ping["ok"] is True


async def test_reading_is_published_only_after_its_commit(rig: Rig) -> None:
    await _held_batch(rig)
    _drain(rig.sub)
    await asyncio.sleep(0.2)  # real time for a wrongly early event to show up
    assert not [e for e in _drain(rig.sub) if e["kind"] == "reading"]
    assert _stored_readings(rig.path) == 0
    rig.store.release()
    event = await asyncio.wait_for(_next_kind(rig.sub, "reading"), 10.0)
    # The moment its event is out, a fresh reader sees the reading on disk.
    assert _stored_readings(rig.path) == 1
    assert event["subfield"] == "S1"


async def _next_kind(sub: Subscription, kind: str) -> dict[str, Any]:
    while True:
        e = await sub.get()
        if e["kind"] == kind:
            return e


async def test_store_calls_run_one_at_a_time_off_the_loop_in_the_order_made(rig: Rig) -> None:
    loop_thread = threading.get_ident()
    await _held_batch(rig)
    start = len(rig.store.calls) - 1  # the held add_batch
    rig.engine.set_link("sensors", "down")
    rig.engine.set_link("sensors", "up")
    inspect = asyncio.create_task(rig.engine.handle({"id": 9, "cmd": "inspect", "subfield": "S2"}))
    await asyncio.sleep(0)  # the command runs up to its wait for the new mission's id
    rig.engine.set_link("sensors", "down")
    await asyncio.sleep(0.1)
    assert not inspect.done(), "the mission id comes from the store, behind the held write"
    rig.store.release()
    reply = await asyncio.wait_for(inspect, 10.0)
    assert reply["ok"] is True
    await eventually(lambda: len(rig.store.calls) - start > 5, 10.0, "the mission's events stored")
    calls = rig.store.calls[start:]
    names = [n for n, _ in calls]
    assert names[:5] == ["add_batch", "add_event", "add_event", "create_mission", "add_event"]
    links = [a[2]["state"] for n, a in calls[:4] if n == "add_event"]
    assert links == ["down", "up"]
    # The third link change was made after the inspect command asked for its mission id...
    assert calls[4][1][0] == "link" and calls[4][1][2]["state"] == "down"
    # ...and the mission's `queued` event only once the id had come back.
    assert calls[5][1][0] == "mission" and calls[5][1][2]["state"] == "queued"
    with Store.open(rig.path, readonly=True) as reader:
        assert reply["mission"] == reader.missions()[-1].id
    assert rig.store.max_active == 1
    assert loop_thread not in rig.store.threads and len(rig.store.threads) == 1


async def test_stop_waits_for_every_pending_write(rig: Rig) -> None:
    await _held_batch(rig)
    for i in range(20):
        rig.engine.set_link("sensors", "down" if i % 2 == 0 else "up")
    rig.engine.accept(sample(_spec("S2"), 31.0))
    stopping = asyncio.create_task(rig.engine.stop())
    await asyncio.sleep(0.2)
    assert not stopping.done(), "stop returned with writes still in the queue"
    rig.store.release()
    await asyncio.wait_for(stopping, 10.0)
    with Store.open(rig.path, readonly=True) as reader:
        assert {r.subfield for r in reader.readings()} == {"S1", "S2"}
        states = [e.payload["state"] for e in reader.events(kind="link")]
    assert states[-20:] == ["down" if i % 2 == 0 else "up" for i in range(20)]
