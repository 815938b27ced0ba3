"""Planning off the event loop: an e-stop or abort arriving while a plan is computed wins."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest
from test_engine_fixtures import (
    FakeCamera,
    FakeFeed,
    FakeRobot,
    dock_pose,
    make_field,
    specs,
    wait_for,
)

from core.clock import ManualClock
from core.engine import Engine, EngineSettings
from core.sensors import AlarmPolicy

POLICY = AlarmPolicy(threshold_pct=20.0, hysteresis_pct=3.0, debounce=3, max_age_s=120.0)
# Real seconds a held plan may wait for the test to release it (it never should).
HOLD_LIMIT_S = 20.0


class HeldCompute:
    """A `run_compute` on a real one-thread executor whose call number `hold` waits on a gate.

    The worker thread blocks on a `threading.Event` before it plans: a planner made as slow
    as a search of a huge map, without depending on the machine's speed. While a call runs
    on the thread the test's virtual clock is held, as it would stand still in the real world
    for a plan taking no time: virtual time must not outrun the thread on a loaded machine.
    """

    def __init__(self, hold: int) -> None:
        self.clock: ManualClock | None = None
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="test-plan")
        self.hold = hold
        self.calls = 0
        self.gate = threading.Event()
        self.holding = threading.Event()
        self.threads: set[str] = set()

    def _run(self, held: bool, fn: Callable[..., Any], *args: Any) -> Any:
        self.threads.add(threading.current_thread().name)
        if held:
            self.holding.set()
            if not self.gate.wait(HOLD_LIMIT_S):
                raise RuntimeError("the test never released the held plan")
        return fn(*args)

    async def __call__(self, fn: Callable[..., Any], *args: Any) -> Any:
        held = self.calls == self.hold
        self.calls += 1
        loop = asyncio.get_running_loop()
        work = loop.run_in_executor(self.pool, self._run, held, fn, *args)
        if held or self.clock is None:
            # The held plan stands for one that takes hours: the clock runs on meanwhile.
            return await work
        with self.clock.held():
            return await work


async def _rig(compute: HeldCompute) -> tuple[Engine, FakeRobot, ManualClock, list[dict]]:
    clock = ManualClock()
    compute.clock = clock
    fmap = make_field()
    robot = FakeRobot(clock, fmap, dock_pose(fmap))
    engine = Engine(
        fmap,
        sensors=specs(),
        robot=robot,
        feed=FakeFeed(),
        camera=FakeCamera(robot, {"S1": 10.0, "S2": 35.0, "S3": 10.0, "S4": 35.0}),
        clock=clock,
        settings=EngineSettings(alarm=POLICY, heartbeat_s=0.0),
        run_compute=compute,
    )
    events: list[dict] = []
    sub = engine.subscribe()

    async def collect() -> None:
        async for e in sub:
            events.append(e)

    events_task = asyncio.create_task(collect())
    await engine.start()
    engine._test_collector = events_task  # type: ignore[attr-defined]  # kept alive
    return engine, robot, clock, events


def _moves_after(robot: FakeRobot, index: int) -> list[tuple[str, object]]:
    return [e for e in robot.log[index:] if e[0] == "move"]


# hold=0: the trip's plan (order and viewpoints); 1 and 2: the first and second legs.
@pytest.mark.parametrize("hold", [0, 1, 2])
@pytest.mark.parametrize("command", ["estop", "abort"])
async def test_a_stop_during_planning_reaches_the_robot_and_no_move_follows(
    hold: int, command: str
) -> None:
    compute = HeldCompute(hold)
    engine, robot, clock, events = await _rig(compute)
    try:
        r = await engine.handle({"id": 1, "cmd": "inspect", "subfields": ["S1", "S4"]})
        assert r["ok"], r
        # The planner is stuck in its thread; the loop is free.
        assert await asyncio.to_thread(compute.holding.wait, HOLD_LIMIT_S)
        assert not robot.moves and not compute.gate.is_set()
        before = len(robot.log)
        reply = await asyncio.wait_for(engine.handle({"id": 2, "cmd": command}), 5.0)
        assert reply["ok"], reply
        # It reached the robot while the plan was still pending.
        assert robot.log[before] == ((command if command == "estop" else "stop"), None)
        assert not compute.gate.is_set() and compute.holding.is_set()
        compute.gate.set()
        await wait_for(lambda: not engine.busy, clock)
        await clock.sleep(30.0)
        assert _moves_after(robot, before) == []
        assert robot.true_pose == dock_pose(engine.field_map)
        finals = [e for e in events if e["kind"] == "mission" and e["state"] == "aborted"]
        assert len(finals) == 1
        assert finals[0]["reason"] == ("e-stop" if command == "estop" else "aborted by operator")
        assert engine.robot_state == ("estopped" if command == "estop" else "idle")
        # Planning really ran on the executor's thread.
        assert compute.threads and all(t.startswith("test-plan") for t in compute.threads)
    finally:
        compute.gate.set()
        await engine.stop()
        compute.pool.shutdown(wait=True)


async def test_with_a_real_executor_a_trip_still_runs_to_the_end() -> None:
    compute = HeldCompute(hold=-1)  # never holds
    engine, robot, clock, events = await _rig(compute)
    try:
        r = await engine.handle({"id": 1, "cmd": "inspect", "subfields": ["S1", "S4"]})
        assert r["ok"], r
        await wait_for(
            lambda: any(e["kind"] == "mission" and e["state"] == "finished" for e in events),
            clock,
        )
        verdicts = {e["subfield"]: e["verdict"] for e in events if e["kind"] == "inspection"}
        assert verdicts == {"S1": "confirmed", "S4": "ok"}  # asked for, no sensor was dry
        assert robot.cell() == engine.field_map.dock
        assert compute.calls >= 3  # the trip and its legs went through run_compute
    finally:
        await engine.stop()
        compute.pool.shutdown(wait=True)
