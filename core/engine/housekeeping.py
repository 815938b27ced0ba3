"""Housekeeping: every `tick_s`, stale readings and cooldowns that ran out; while the robot is
idle, its heartbeat and battery."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Protocol

from core.clock import Clock
from core.devices import HistoryStore, RobotLink
from core.engine.live import Live, LiveSubfield
from core.engine.settings import EngineSettings
from core.engine.status import Status
from core.engine.store_queue import StoreQueue
from core.sensors import AlarmChange

log = logging.getLogger("fieldwatch.engine")


class Alarms(Protocol):
    """What housekeeping hands the monitor (`core.engine.monitor.Monitor`)."""

    async def on_alarm(
        self, sub: LiveSubfield, ch: AlarmChange, *, stored: bool = True
    ) -> None: ...
    async def maybe_dispatch(self, sub: LiveSubfield, vwc: float | None) -> None: ...


class Housekeeping:
    """The engine's periodic checks; `wake` has the mission runner look at its queue."""

    def __init__(
        self,
        live: Live,
        *,
        settings: EngineSettings,
        clock: Clock,
        robot: RobotLink,
        status: Status,
        stores: StoreQueue,
        history: HistoryStore,
        monitor: Alarms,
        wake: Callable[[], None],
    ) -> None:
        self._live = live
        self._settings = settings
        self._clock = clock
        self._robot = robot
        self._status = status
        self._stores = stores
        self._history = history
        self._monitor = monitor
        self._wake = wake
        self._last_battery_poll = -math.inf
        self._last_heartbeat = -math.inf
        self._low_battery_warned = False

    async def ticker(self) -> None:
        """Tick every `tick_s`, for ever."""
        while True:
            await self._clock.sleep(self._settings.tick_s)
            try:
                await self.tick()
            except Exception as exc:  # housekeeping must survive a bad adapter or a bug
                log.exception("engine tick failed")
                self._status.fault("engine", f"housekeeping failed: {type(exc).__name__}: {exc}")

    async def tick(self) -> None:
        """Stale readings, cooldowns that ran out, and (while idle) heartbeat and battery."""
        live = self._live
        now = self._clock.now()
        for sub in live.subs.values():
            ch = sub.tracker.check(now)
            if ch is not None:
                self._stores.put(self._history.add_alarm, ch)
                await self._monitor.on_alarm(sub, ch)
            elif sub.tracker.state == "dry" and now >= (sub.cooldown_until or math.inf):
                await self._monitor.maybe_dispatch(sub, sub.tracker.vwc_pct)
        if live.current is None:
            await self._heartbeat(now)
            await self.poll_battery()
            if live.queue and not live.battery_low(self._settings.low_battery_v):
                self._wake()

    async def _heartbeat(self, now: float) -> None:
        hb = self._settings.heartbeat_s
        lock = self._live.robot_lock
        if hb <= 0 or now - self._last_heartbeat < hb or lock.locked():
            return
        self._last_heartbeat = now
        try:
            async with lock:
                alive = await self._robot.ping()
        except Exception:  # any failure to answer is a silent robot
            alive = False
        if alive:
            self._status.set_link("robot", "up")
        elif self._live.links["robot"] != "down":
            self._status.set_link("robot", "down")
            self._status.fault("robot", "the robot does not answer")

    async def poll_battery(self, force: bool = False) -> None:
        """Read the battery (at most every `battery_poll_s` unless `force`); warn once when low."""
        live = self._live
        limit = self._settings.low_battery_v
        now = self._clock.now()
        if not force and now - self._last_battery_poll < self._settings.battery_poll_s:
            return
        self._last_battery_poll = now
        try:
            async with live.robot_lock:
                volts = await self._robot.battery_v()
        except Exception:  # no reading now; the heartbeat reports a dead link
            return
        if volts is None:
            return
        changed = live.battery is None or abs(volts - live.battery) >= 0.05
        live.battery = float(volts)
        if live.battery_low(limit):
            if not self._low_battery_warned:
                self._low_battery_warned = True
                self._status.fault("robot", f"battery low: {volts:.2f} V (limit {limit} V)")
        else:
            self._low_battery_warned = False
        if changed:
            self._status.publish_robot()
