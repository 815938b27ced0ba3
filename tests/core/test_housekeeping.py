"""Housekeeping on its own: stale readings, cooldowns that ran out, the heartbeat and the
battery, with the fake robot and a recording monitor."""

from __future__ import annotations

from typing import Any

import pytest
from test_engine_fixtures import FakeRobot, Seam, dock_pose, make_seam

from core.engine import EngineSettings
from core.engine.housekeeping import Housekeeping
from core.engine.trip import MissionRun
from core.sensors import AlarmPolicy

POLICY = AlarmPolicy(threshold_pct=20.0, hysteresis_pct=3.0, debounce=1, max_age_s=120.0)


class Alarms:
    """Stands in for the monitor: records what housekeeping hands it."""

    def __init__(self) -> None:
        self.alarms: list[tuple[str, str]] = []
        self.dispatches: list[str] = []

    async def on_alarm(self, sub: Any, ch: Any, *, stored: bool = True) -> None:
        self.alarms.append((sub.id, ch.state))

    async def maybe_dispatch(self, sub: Any, vwc: float | None) -> None:
        self.dispatches.append(sub.id)


def make_house(seam: Seam, robot: FakeRobot) -> tuple[Housekeeping, Alarms, list[int]]:
    alarms = Alarms()
    wakes: list[int] = []
    house = Housekeeping(
        seam.live,
        robot=robot,
        status=seam.status,
        history=seam.store,
        monitor=alarms,
        wake=lambda: wakes.append(1),
        **seam.common(),
    )
    return house, alarms, wakes


def rig(**settings: Any) -> tuple[Seam, FakeRobot, Housekeeping, Alarms, list[int]]:
    seam = make_seam(EngineSettings(alarm=POLICY, **settings))
    robot = FakeRobot(seam.clock, seam.fmap, dock_pose(seam.fmap))
    return seam, robot, *make_house(seam, robot)


async def test_a_reading_older_than_max_age_goes_stale_once() -> None:
    seam, _, house, alarms, _ = rig(heartbeat_s=0)
    tracker = seam.live.subs["S2"].tracker
    tracker.update(30.0, 2.0, seam.clock.now())
    seam.clock.advance(119.0)
    await house.tick()
    assert alarms.alarms == []
    seam.clock.advance(2.0)
    await house.tick()
    await house.tick()
    assert alarms.alarms == [("S2", "stale")]
    assert [ch.state for (ch,) in seam.store.named("add_alarm")] == ["stale"]


async def test_a_dry_subfield_is_offered_for_dispatch_once_its_cooldown_ran_out() -> None:
    seam, _, house, alarms, _ = rig(heartbeat_s=0)
    sub = seam.live.subs["S1"]
    sub.tracker.update(10.0, 3.8, seam.clock.now())
    assert sub.tracker.state == "dry"
    sub.cooldown_until = seam.clock.now() + 30.0
    await house.tick()
    assert alarms.dispatches == []
    seam.clock.advance(30.0)
    await house.tick()
    assert alarms.dispatches == ["S1"]


async def test_a_silent_robot_is_one_link_down_and_one_fault() -> None:
    seam, robot, house, _, _ = rig(heartbeat_s=5.0)
    await house.tick()
    assert seam.live.links["robot"] == "up"
    robot.alive = False
    for _ in range(3):
        seam.clock.advance(5.0)
        await house.tick()
    assert [e["state"] for e in seam.publish.kinds("link")] == ["up", "down"]
    faults = [e["message"] for e in seam.publish.kinds("fault")]
    assert faults == ["the robot does not answer"]


async def test_no_heartbeat_or_battery_read_while_a_mission_runs() -> None:
    seam, robot, house, _, _ = rig(heartbeat_s=5.0, battery_poll_s=0.0)
    seam.live.current = MissionRun(1, ["S1"])
    robot.alive = False
    await house.tick()
    assert robot.battery_reads == 0 and seam.publish.kinds("link") == []


async def test_a_low_battery_warns_once_and_holds_the_queue() -> None:
    seam, robot, house, _, wakes = rig(heartbeat_s=0, battery_poll_s=60.0, low_battery_v=10.5)
    seam.live.missions[3] = MissionRun(3, ["S4"])
    seam.live.queue.append(3)
    await house.tick()
    assert seam.live.battery == 12.0 and wakes == [1]
    robot.battery = 10.0
    await house.tick()  # read at most every 60 s
    assert seam.live.battery == 12.0 and len(wakes) == 2
    for _ in range(2):
        seam.clock.advance(60.0)
        await house.tick()
    assert seam.live.battery == 10.0
    (fault,) = seam.publish.kinds("fault")
    assert fault["message"] == "battery low: 10.00 V (limit 10.5 V)"
    assert len(wakes) == 2  # the queue waits for a charge
    await house.poll_battery(force=True)
    assert robot.battery_reads == 4


async def test_a_battery_change_under_50_mv_publishes_no_robot_event() -> None:
    seam, robot, house, _, _ = rig(heartbeat_s=0)
    await house.poll_battery(force=True)
    robot.battery -= 0.04
    await house.poll_battery(force=True)
    robot.battery -= 0.06  # 50 mV or more from the last reading, not the last published
    await house.poll_battery(force=True)
    got = [e["battery_v"] for e in seam.publish.kinds("robot")]
    assert got == [12.0, pytest.approx(11.90)]
