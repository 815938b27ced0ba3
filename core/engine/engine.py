"""The engine: one asyncio loop owning the live state, dispatching inspections, publishing events.

Sensor samples come in through a `SensorFeed`, are converted, stored, run through the alarm
policy and published. A dry alarm (or an operator) queues an inspection; the mission runner
drives the robot along the planned legs, inspects each viewpoint with the camera and the
moisture estimator, stores the verdict and brings the robot back to its dock. Commands
arrive as protocol dicts (`handle`) or as method calls; e-stop goes straight to the robot.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import functools
import inspect
import itertools
import json
import logging
import math
from collections import deque
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from core import mission as missions
from core import planner
from core.clock import Clock, SystemClock
from core.devices import Camera, HistoryStore, MoveOutcome, RobotLink, SensorFeed
from core.engine.settings import EngineSettings
from core.engine.snapshot import map_block
from core.engine.store_queue import NoHistory, RunBlocking, StoreQueue
from core.engine.subscription import Subscription
from core.engine.trip import (
    FINAL_STATES,
    MissionKind,
    MissionRun,
    TripStopped,
    advance,
    describe_outcome,
)
from core.errors import DeviceError, FieldwatchError, InputError, PlanError
from core.events import (
    ActiveMission,
    AlarmEvent,
    EngineState,
    Event,
    FaultEvent,
    InspectionEvent,
    LastInspection,
    LinkEvent,
    MapEvent,
    Message,
    MissionEvent,
    MissionView,
    ReadingEvent,
    RobotEvent,
    RobotView,
    StateEvent,
    SubfieldView,
    inspection_fields,
    snapshot_message,
)
from core.grid import Cell, FieldMap, Pose, home_pose
from core.mission import InspectionResult, Leg, Stop, Trip, ViewpointValue
from core.motion import Command, normalize_deg
from core.safety import EstopLatch
from core.sensors import (
    AlarmChange,
    AlarmTracker,
    SensorReading,
    SensorSample,
    SensorSpec,
    convert,
)
from core.trend import add_point

log = logging.getLogger("fieldwatch.engine")

# Events kept in the store's event log; readings and poses have tables (or are too many).
_STORED_KINDS = frozenset({"alarm", "mission", "inspection", "link", "fault", "state", "map"})


@dataclass
class _Sub:
    """The engine's live view of one subfield (mutable, private to the engine)."""

    id: str
    tracker: AlarmTracker
    node: str | None = None
    name: str | None = None
    sensor_v: float | None = None
    history: deque[tuple[float, float]] = field(default_factory=deque)
    cooldown_until: float | None = None
    cooldown_ref: float | None = None
    dispatched: bool = False
    """An inspection was dispatched automatically in the current dry spell."""
    raised_by: float | None = None
    """The sensor VWC that raised the pending inspection."""
    alarmed: bool = False
    """The sensor read dry when the pending inspection was asked for (else it is a check)."""
    last: InspectionResult | None = None


MaybeAwaitable = Any
_DEFAULT_SETTINGS = EngineSettings()
RunCompute = Callable[..., Awaitable[Any]]
"""`run_compute(fn, *args)` runs a CPU-heavy pure call (planning) elsewhere and awaits it."""


class Engine:
    """The live system: readings, alarms, missions, robot; commands in, events out."""

    def __init__(
        self,
        fmap: FieldMap,
        *,
        sensors: Sequence[SensorSpec],
        robot: RobotLink,
        feed: SensorFeed | None = None,
        camera: Camera | None = None,
        store: HistoryStore | None = None,
        clock: Clock | None = None,
        settings: EngineSettings = _DEFAULT_SETTINGS,
        estimator: Callable[[np.ndarray], Any] | None = None,
        localise: Callable[[], MaybeAwaitable] | None = None,
        report: Callable[[InspectionResult], MaybeAwaitable] | None = None,
        map_source: Callable[[], MaybeAwaitable] | None = None,
        run_blocking: RunBlocking | None = None,
        run_compute: RunCompute | None = None,
    ) -> None:
        """`store` is a `core.store.Store` (or None for no persistence). `estimator` maps a BGR
        frame to a `core.moisture.MoistureEstimate` (default: the shipped calibration).
        `localise` returns the robot's Pose seen from above, or None (sync or async);
        `report` gets each inspection result (e.g. to send it over the radio);
        `map_source` returns a fresh FieldMap for `refresh_map`.
        `run_blocking(fn, *args)` (e.g. a one-thread executor) takes store calls off the event
        loop; None calls the store inline, on the loop. `run_compute(fn, *args)` (e.g. another
        one-thread executor) takes planning (trips, legs, distance fields) off the loop, so a
        command such as e-stop is handled while a big map is searched; None plans inline."""
        self._fmap = fmap
        self._map_block = map_block(fmap)
        self._robot = robot
        self._feed = feed
        self._camera = camera
        self._store = store
        self._clock: Clock = clock or SystemClock()
        self.settings = settings
        self._estimator = estimator or _default_estimator()
        self._localise = localise
        self._report = report
        self._map_source = map_source
        self._specs = tuple(sensors)
        self._spec_by_key: dict[tuple[str, str], SensorSpec] = {
            (s.node.upper(), s.channel.upper()): s for s in self._specs
        }
        known = {s.id for s in fmap.subfields}
        self._subs: dict[str, _Sub] = {}
        for sid in [s.id for s in fmap.subfields] + [s.subfield for s in self._specs]:
            if sid not in self._subs:
                self._subs[sid] = _Sub(sid, AlarmTracker(settings.alarm, subfield=sid))
        for spec in self._specs:
            self._subs[spec.subfield].tracker = AlarmTracker.for_spec(settings.alarm, spec)
            self._subs[spec.subfield].node = spec.node
            self._subs[spec.subfield].name = spec.name
        self._unmapped = {s.subfield for s in self._specs} - known
        self._auto = settings.auto_dispatch
        self._links: dict[str, str] = {"sensors": "unknown", "robot": "unknown"}
        self._robot_state = "idle"
        self._pose: Pose = _safe_pose(robot) or home_pose(fmap)
        self._battery: float | None = None
        self._command: Command | None = None
        self._missions: dict[int, MissionRun] = {}
        self._queue: deque[int] = deque()
        self._current: MissionRun | None = None
        self._finished: deque[int] = deque()
        self._history: deque[InspectionResult] = deque(maxlen=settings.history_kept)
        self._local_ids = 0
        self._subscribers: list[Subscription] = []
        self._pending: list[SensorReading] = []
        self._pending_flag = asyncio.Event()
        self._wake_runner = asyncio.Event()
        self._stop_reason: TripStopped | None = None
        self._latch = EstopLatch()
        self._robot_lock = asyncio.Lock()
        self._tasks: list[asyncio.Task[Any]] = []
        self._unknown_nodes: set[tuple[str, str]] = set()
        self._last_battery_poll = -math.inf
        self._last_heartbeat = -math.inf
        self._low_battery_warned = False
        self._started = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._reports: set[asyncio.Future[Any]] = set()
        self._run_compute = run_compute
        # Calls go to the store's own methods; with no store, to one that keeps nothing.
        self._history_store: HistoryStore = store if store is not None else NoHistory()
        self._stores = StoreQueue(run_blocking if store is not None else None, self._store_failed)
        self._mission_lock = asyncio.Lock()
        self.readings_total = 0
        """Readings accepted since start (for monitoring and benchmarks)."""

    # -- lifecycle -----------------------------------------------------------------------------

    async def start(self) -> None:
        """Stop the robot, settle what a crash left behind, then start the engine's tasks."""
        if self._started:
            return
        self._started = True
        self._loop = asyncio.get_running_loop()
        self._stores.start()
        # Before anything else can move: whatever the robot was doing when we died, it stops.
        try:
            await self._robot.stop()
            self._set_link("robot", "up")
        except Exception as exc:  # a missing port must not keep the sensors unwatched
            self._set_link("robot", "down")
            self._fault("robot", f"could not stop the robot at start: {exc}")
        if self._store is not None:
            now = self._clock.now()
            for mid in await self._stores.call(self._history_store.mark_interrupted, now) or []:
                await self._remember_interrupted(int(mid))
                self._publish(MissionEvent(now, int(mid), "interrupted", reason="engine restarted"))
            await self._restore_inspections()
        for sid in sorted(self._unmapped):
            self._fault("config", f"sensor of {sid} watches a subfield the map does not have")
        await self._locate()
        await self._poll_battery()
        self._tasks = [
            asyncio.create_task(self._flusher(), name="engine flusher"),
            asyncio.create_task(self._runner(), name="engine missions"),
            asyncio.create_task(self._ticker(), name="engine ticker"),
        ]
        if self._feed is not None:
            self._tasks.append(asyncio.create_task(self._consume(), name="engine feed"))

    async def stop(self) -> None:
        """Stop the robot and the engine's tasks; pending readings are stored first."""
        self._stop_reason = self._stop_reason or TripStopped("aborted", "engine stopped")
        current = self._current  # cancelling the runner clears it
        with contextlib.suppress(Exception):
            await self._robot.stop()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks = []
        while self._pending:
            await self._flush()
        if current is not None:
            self._end_mission(current, "aborted", "engine stopped")
        self._current = None
        for mid in list(self._queue):
            self._end_mission(self._missions[mid], "aborted", "engine stopped")
        self._queue.clear()
        await self._stores.drain()
        for sub in list(self._subscribers):
            sub.close()
        self._started = False

    async def __aenter__(self) -> Engine:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # -- state ---------------------------------------------------------------------------------

    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def field_map(self) -> FieldMap:
        return self._fmap

    @property
    def pose(self) -> Pose:
        return self._pose

    @property
    def robot_state(self) -> str:
        return self._robot_state

    @property
    def auto_dispatch(self) -> bool:
        return self._auto

    def subfield_state(self, subfield: str) -> str:
        return self._subs[subfield].tracker.state

    def mission_state(self, mission_id: int) -> str:
        return self._missions[mission_id].state

    @property
    def busy(self) -> bool:
        """A mission is running or queued."""
        return self._current is not None or bool(self._queue)

    def results(self) -> list[InspectionResult]:
        """Inspection results of this run (and restored ones), oldest first."""
        return list(self._history)

    def snapshot(self) -> EngineState:
        now = self._clock.now()
        queued = self._queued_subfields()
        views = []
        for sub in self._subs.values():
            t = sub.tracker
            last = sub.last
            views.append(
                SubfieldView(
                    id=sub.id,
                    state=t.state,
                    vwc_pct=t.vwc_pct,
                    sensor_v=sub.sensor_v,
                    age_s=t.age_s(now),
                    history=tuple(sub.history),
                    cooldown_until_s=sub.cooldown_until
                    if sub.cooldown_until is not None and sub.cooldown_until > now
                    else None,
                    last_inspection=None
                    if last is None
                    else LastInspection(last.verdict, last.mean_vwc_pct, last.time_s),
                    node=sub.node,
                    name=sub.name,
                    queued=sub.id in queued,
                )
            )
        m = self._current
        active = None
        if m is not None:
            active = ActiveMission(
                m.id,
                tuple(m.subfields),
                m.leg,
                m.legs,
                m.path,
                tuple(m.driven),
                m.viewpoints,
                m.leg_path,
            )
        shown = [*self._finished, *([] if m is None else [m.id]), *self._queue]
        return EngineState(
            time_s=now,
            subfields=tuple(views),
            robot=RobotView(
                self._robot_state,
                self._pose,
                self._cell(),
                self._battery,
                active,
                self._command,
            ),
            missions=tuple(
                MissionView(x.id, tuple(x.subfields), x.state, x.reason)
                for x in (self._missions[i] for i in shown)
            ),
            auto_dispatch=self._auto,
            links=dict(self._links),
            map=self._map_block,
        )

    def snapshot_message(self) -> Message:
        return snapshot_message(self.snapshot())

    def subscribe(self, maxsize: int | None = None) -> Subscription:
        """A new subscriber's event queue (events from now on)."""
        sub = Subscription(maxsize or self.settings.subscriber_queue, self._unsubscribe)
        self._subscribers.append(sub)
        return sub

    def attach(self, maxsize: int | None = None) -> tuple[Message, Subscription]:
        """The snapshot and a subscription taken at the same instant: no event is missed."""
        return self.snapshot_message(), self.subscribe(maxsize)

    def _unsubscribe(self, sub: Subscription) -> None:
        with contextlib.suppress(ValueError):
            self._subscribers.remove(sub)

    # -- commands ------------------------------------------------------------------------------

    async def estop(self) -> None:
        """Stop the robot now and refuse motion until `reset`."""
        # The flags first (no await in between, so the robot hears it no later), so the
        # trip cannot start another move while the e-stop is on its way; then the robot.
        self._latch.press()
        self._stop_reason = TripStopped("aborted", "e-stop")
        try:
            await self._robot.estop()
        except Exception as exc:  # whatever the adapter did, the engine itself stops all motion
            self._fault("robot", f"e-stop could not reach the robot: {exc}")
        self._cancel_queued("aborted", "e-stop")
        self._set_robot_state("estopped")

    async def abort(self, reason: str = "aborted by operator") -> bool:
        """Stop the robot where it is; the running and queued missions are aborted.

        The robot stays put: `return_to_dock` brings it back. False when nothing was running.
        """
        running = self._current is not None
        queued = bool(self._queue)
        if running:
            # Set before the stop goes out, so the move it cuts short is read as an abort.
            self._stop_reason = TripStopped("aborted", reason)
        try:
            await self._robot.stop()
        except Exception as exc:  # the mission still ends: the stop flag is set already
            self._fault("robot", f"stop could not reach the robot: {exc}")
        self._cancel_queued("aborted", reason)
        return running or queued

    @property
    def latch_generation(self) -> int:
        """The e-stop latch's press count: pass it to `reset` as what the operator has seen."""
        return self._latch.presses

    @property
    def _estopped(self) -> bool:
        return self._latch.engaged

    async def reset(self, seen: int | None = None) -> None:
        """Clear an e-stop or a robot fault (the robot must answer).

        `seen` is the latch generation when the reset was asked for (default: now); an e-stop
        pressed after that is never cleared by this reset, even one that lands while it waits
        for the robot.
        """
        seen = self._latch.presses if seen is None else seen
        if self._latch.presses > seen:
            raise InputError("an e-stop came after this reset: still e-stopped, reset again")
        if self._current is not None:
            # Clearing the stop while the trip is still winding down could let it drive on.
            raise InputError("a mission is still running or stopping: abort it, then reset")
        try:
            await self._robot.reset()
            alive = await self._robot.ping()
        except DeviceError as exc:
            self._set_link("robot", "down")
            raise DeviceError(f"reset failed: {exc}") from None
        if not alive:
            self._set_link("robot", "down")
            # Still latched: say e-stopped, not just fault, while the e-stop holds.
            self._set_robot_state("estopped" if self._estopped else "fault")
            raise DeviceError("reset failed: the robot does not answer")
        if not self._latch.release(seen):
            # An e-stop landed while the robot was being reset: the driver's reset may have
            # come after it and cleared it there, so latch the robot again.
            await self.estop()
            raise InputError("an e-stop came during this reset: still e-stopped, reset again")
        self._set_link("robot", "up")
        self._stop_reason = None
        await self._locate()
        if self._estopped:  # pressed while the robot was being located
            return
        self._set_robot_state("idle")
        self._wake_runner.set()

    def set_auto_dispatch(self, on: bool) -> None:
        """Turn automatic dispatch on or off; turned on, dry subfields are dispatched soon."""
        self._auto = bool(on)
        self._publish(StateEvent(self._clock.now(), self._auto))
        if self._auto:
            with contextlib.suppress(RuntimeError):  # no loop yet: nothing is dry yet either
                task = asyncio.get_running_loop().create_task(self._dispatch_dry())
                self._reports.add(task)  # held until done, like the reports
                task.add_done_callback(self._reports.discard)

    async def _dispatch_dry(self) -> None:
        for sub in list(self._subs.values()):
            await self._maybe_dispatch(sub, sub.tracker.vwc_pct)

    async def refresh_map(self) -> FieldMap:
        """Rebuild the field map from the aerial source; used from the next mission on."""
        if self._map_source is None:
            raise InputError("no aerial image source is configured")
        if self._current is not None:
            # A trip plans on the map it started with; swapping it under the robot is unsafe.
            raise InputError("a mission is running: refresh the map when it has ended")
        fmap = await _maybe_await(self._map_source())
        if self._current is not None:
            raise InputError("a mission started while the map was being made: try again later")
        if not isinstance(fmap, FieldMap):
            raise DeviceError("the aerial source gave no field map")
        self._fmap = fmap
        self._map_block = map_block(fmap)
        self._publish(MapEvent(self._clock.now(), self._map_block))
        if fmap.robot is not None and self._current is None:
            self._pose = fmap.robot
            self._publish_robot()
        return fmap

    async def inspect(
        self,
        subfields: Sequence[str] | Literal["dry"],
        *,
        quick: bool | None = None,
    ) -> tuple[int | None, list[str]]:
        """Queue an inspection of `subfields` (or every dry one): (mission id, merged ids).

        Subfields already queued or still to be visited by the running mission merge into it.
        """
        if subfields == "dry":
            wanted = [s.id for s in self._subs.values() if s.tracker.state == "dry"]
            if not wanted:
                raise InputError("no subfield is dry")
        else:
            if isinstance(subfields, str):
                subfields = [subfields]
            wanted = list(dict.fromkeys(subfields))
            if not wanted:
                raise InputError("no subfield given")
        known = {s.id for s in self._fmap.subfields}
        for sid in wanted:
            if sid not in known:
                raise InputError(f"unknown subfield {sid}")
        self._check_can_move()
        mission, merged = await self._enqueue(wanted, quick=quick)
        return mission, merged

    async def return_to_dock(self) -> int:
        """Drive back to the dock (after an abort, say); returns the mission id."""
        self._check_can_move()
        if self._current is not None:
            raise InputError("a mission is running; it returns to the dock when it ends")
        async with self._mission_lock:
            m = await self._new_mission([], kind="dock")
        return m.id

    async def handle(self, cmd: Any, *, seen_latch: int | None = None) -> Message:
        """One protocol command -> its reply. Never raises.

        `seen_latch` is the e-stop latch's generation when the command arrived (default: now):
        a `reset` clears only e-stops pressed before it, however long it waited in a queue.
        """
        seen = self._latch.presses if seen_latch is None else seen_latch
        cid = cmd.get("id") if isinstance(cmd, dict) else None
        if not isinstance(cid, (int, str, float)) or isinstance(cid, bool):
            cid = None
        elif isinstance(cid, float) and not math.isfinite(cid):
            cid = None  # NaN or infinity cannot go back out as JSON
        try:
            if not isinstance(cmd, dict):
                raise InputError("a command is a JSON object")
            name = cmd.get("cmd")
            if name == "estop":
                await self.estop()
                return _ok(cid)
            if not isinstance(name, str):
                raise InputError('a command needs a "cmd" string')
            return await self._handle(cid, name, cmd, seen)
        except FieldwatchError as exc:
            return _err(cid, str(exc))
        except Exception as exc:  # a command must never take the engine down
            log.exception("command %r failed", cmd)
            return _err(cid, f"internal error: {type(exc).__name__}: {exc}")

    async def handle_line(self, line: str | bytes, *, seen_latch: int | None = None) -> Message:
        """A protocol command as one line of JSON -> its reply. Never raises."""
        try:
            cmd = json.loads(line)
        except (ValueError, UnicodeDecodeError) as exc:
            return _err(None, f"malformed command line: {exc}")
        except RecursionError:
            return _err(None, "malformed command line: nested too deeply")
        return await self.handle(cmd, seen_latch=seen_latch)

    async def _handle(self, cid: Any, name: str, cmd: dict[str, Any], seen: int) -> Message:
        if name == "inspect":
            quick = cmd.get("quick")
            if quick is not None and not isinstance(quick, bool):
                raise InputError('"quick" must be true or false')
            if cmd.get("dry") is True:
                target: Sequence[str] | Literal["dry"] = "dry"
            elif "subfields" in cmd:
                subs = cmd["subfields"]
                if not isinstance(subs, list) or not all(isinstance(s, str) for s in subs):
                    raise InputError('"subfields" must be a list of subfield ids')
                target = subs
            elif isinstance(cmd.get("subfield"), str):
                target = [cmd["subfield"]]
            else:
                raise InputError('inspect needs "subfield", "subfields" or "dry": true')
            mid, merged = await self.inspect(target, quick=quick)
            return _ok(cid, mission=mid, merged=merged)
        if name == "abort":
            return _ok(cid, aborted=await self.abort())
        if name == "reset":
            await self.reset(seen)
            return _ok(cid)
        if name == "auto_dispatch":
            on = cmd.get("on")
            if not isinstance(on, bool):
                raise InputError('auto_dispatch needs "on": true or false')
            self._auto = on
            self._publish(StateEvent(self._clock.now(), self._auto))
            if on:
                await self._dispatch_dry()
            return _ok(cid, auto_dispatch=self._auto)
        if name == "refresh_map":
            fmap = await self.refresh_map()
            return _ok(cid, subfields=len(fmap.subfields))
        if name == "history":
            limit = cmd.get("limit", 50)
            if not isinstance(limit, int) or isinstance(limit, bool) or limit < 0:
                raise InputError('"limit" must be a non-negative integer')
            return _ok(cid, inspections=self.history(limit))
        if name == "dock":
            return _ok(cid, mission=await self.return_to_dock())
        if name == "snapshot":
            return _ok(cid, snapshot=self.snapshot_message())
        if name == "ping":
            return _ok(cid, time=self._clock.iso())
        raise InputError(f"unknown command {name!r}")

    def history(self, limit: int = 50) -> list[Message]:
        """The latest `limit` inspection results, oldest first, as protocol dicts."""
        if limit == 0:
            return []
        items = list(self._history)[-limit:]
        return [{"time": self._clock.iso(r.time_s), **inspection_fields(r)} for r in items]

    def set_link(self, link: str, state: str) -> None:
        """Adapters report their link state here (`up` / `down`); callable from any thread."""
        if not self._on_loop(self.set_link, link, state):
            return
        self._set_link(link, state)

    def _on_loop(self, fn: Callable[..., Any], *args: Any) -> bool:
        """True when called on the engine's loop; otherwise hands the call over to it.

        Adapter callbacks come from their reader threads; engine state is only touched on
        the loop.
        """
        try:
            here = asyncio.get_running_loop()
        except RuntimeError:
            here = None
        if self._loop is None or here is self._loop:
            return True
        self._loop.call_soon_threadsafe(fn, *args)
        return False

    # -- sensor readings -----------------------------------------------------------------------

    def accept(self, sample: SensorSample) -> None:
        """Take one sample (from the feed, or a test/benchmark); stored and published soon.

        Callable from any thread (it is handed over to the engine's loop).
        """
        if not self._on_loop(self.accept, sample):
            return
        key = (sample.node.upper(), sample.channel.upper())
        spec = self._spec_by_key.get(key) or self._spec_by_name(key)
        if spec is None:
            key = (sample.node, sample.channel)
            if key not in self._unknown_nodes:
                self._unknown_nodes.add(key)
                self._fault(
                    "sensors", f"ignoring {sample.node} {sample.channel}: no sensor configured"
                )
            return
        # The engine's clock stamps arrival, so every time is on one timeline.
        reading = convert(dataclasses.replace(sample, time_s=self._clock.now()), spec)
        self._pending.append(reading)
        self.readings_total += 1
        self._pending_flag.set()

    def _spec_by_name(self, key: tuple[str, str]) -> SensorSpec | None:
        """A spec naming the node by its identifier (NI) while samples carry its address:
        the feed's learnt names (`node_names`, address -> NI) translate; cached once found."""
        names = self._feed.node_names if self._feed is not None else None
        if not names:
            return None
        alias = next((v for k, v in dict(names).items() if k.upper() == key[0]), None)
        spec = None if alias is None else self._spec_by_key.get((alias.upper(), key[1]))
        if spec is not None:
            self._spec_by_key[key] = spec
        return spec

    async def _consume(self) -> None:
        assert self._feed is not None
        backoff = 0.5
        while True:
            try:
                async for sample in self._feed.samples():
                    if self._links["sensors"] != "up":
                        self._set_link("sensors", "up")
                    backoff = 0.5
                    self.accept(sample)
                self._set_link("sensors", "down")
            except DeviceError as exc:
                self._set_link("sensors", "down")
                self._fault("sensors", str(exc))
            except Exception as exc:  # a broken adapter must not end monitoring for good
                log.exception("sensor feed failed")
                self._set_link("sensors", "down")
                self._fault("sensors", f"feed failed: {type(exc).__name__}: {exc}")
            await self._clock.sleep(backoff)
            backoff = min(backoff * 2, 30.0)

    async def _flusher(self) -> None:
        while True:
            await self._pending_flag.wait()
            self._pending_flag.clear()
            # One yield lets samples that are already on their way join this batch.
            await asyncio.sleep(0)
            await self._flush()
            if self._pending:
                self._pending_flag.set()

    async def _flush(self) -> None:
        """Store the pending readings (one transaction, at most `batch_max`), wait for the
        commit, then update state and publish: a reading a client has seen is on disk."""
        if not self._pending:
            return
        n = self.settings.batch_max
        batch, self._pending = self._pending[:n], self._pending[n:]
        changes: list[tuple[SensorReading, AlarmChange | None]] = []
        for r in batch:
            sub = self._subs[r.subfield]
            change = sub.tracker.update_reading(r)
            state = sub.tracker.state
            changes.append((dataclasses.replace(r, state=state), change))
        alarms = [
            (ch, AlarmEvent(ch.time_s, ch.subfield, ch.state, ch.vwc_pct, ch.previous))
            for _, ch in changes
            if ch is not None
        ]
        if self._store is not None:
            await self._store_batch([r for r, _ in changes], alarms)
        for r, ch in changes:
            sub = self._subs[r.subfield]
            sub.sensor_v = r.sensor_v
            add_point(
                sub.history,
                r.time_s,
                r.vwc_pct,
                self.settings.history_step_s,
                self.settings.history_len,
            )
            self._publish(
                ReadingEvent(
                    r.time_s,
                    r.subfield,
                    r.node,
                    r.vwc_pct,
                    r.sensor_v,
                    r.state,
                    r.channel,
                    r.raw,
                    r.pin_v,
                )
            )
            if ch is not None:
                await self._on_alarm(sub, ch, stored=False)  # stored with the batch above
            elif r.state == "dry":
                await self._maybe_dispatch(sub, r.vwc_pct)

    async def _store_batch(
        self, readings: list[SensorReading], alarms: list[tuple[AlarmChange, AlarmEvent]]
    ) -> None:
        """Readings, their alarm transitions and those events in one commit."""
        events = [(e.time_s, e.to_message()) for _, e in alarms]
        payloads = [("alarm", t, _payload(m)) for t, m in events]
        store = self._history_store
        await self._stores.call(store.add_batch, readings, [ch for ch, _ in alarms], payloads)

    async def _on_alarm(self, sub: _Sub, ch: AlarmChange, *, stored: bool = True) -> None:
        self._publish(
            AlarmEvent(ch.time_s, sub.id, ch.state, ch.vwc_pct, ch.previous), stored=stored
        )
        if ch.state != "dry":
            sub.dispatched = False
            return
        await self._maybe_dispatch(sub, ch.vwc_pct)

    async def _maybe_dispatch(self, sub: _Sub, vwc: float | None) -> None:
        """Queue an automatic inspection when the policy says so."""
        if not self._auto or sub.tracker.state != "dry" or sub.id in self._queued_subfields():
            return
        if sub.id in self._unmapped or self._estopped or self._robot_state == "fault":
            return
        now = self._clock.now()
        if sub.cooldown_until is not None:
            if now < sub.cooldown_until:
                ref = sub.cooldown_ref
                margin = self.settings.refall_margin_pct
                if vwc is None or ref is None or vwc > ref - margin:
                    return
            sub.cooldown_until = None
            sub.cooldown_ref = None
        elif sub.dispatched:
            return
        sub.dispatched = True
        sub.raised_by = vwc
        await self._enqueue([sub.id], quick=None)

    # -- missions ------------------------------------------------------------------------------

    def _check_can_move(self) -> None:
        if self._estopped:
            raise InputError("the robot is e-stopped: reset first")
        if self._robot_state == "fault":
            raise InputError("the robot is in fault (link lost?): reset first")

    def _queued_subfields(self) -> set[str]:
        out: set[str] = set()
        for mid in self._queue:
            out.update(self._missions[mid].subfields)
        m = self._current
        if m is not None:
            out.update(s for s in m.subfields if s not in m.done_subfields)
        return out

    async def _enqueue(
        self, wanted: Sequence[str], *, quick: bool | None
    ) -> tuple[int | None, list[str]]:
        # Creating a mission waits for the store; meanwhile a second request for the same
        # subfield must merge into it, not make another.
        async with self._mission_lock:
            return await self._enqueue_locked(wanted, quick=quick)

    async def _enqueue_locked(
        self, wanted: Sequence[str], *, quick: bool | None
    ) -> tuple[int | None, list[str]]:
        merged: list[str] = []
        fresh: list[str] = []
        target: int | None = None
        cur = self._current
        for sid in wanted:
            if cur is not None and sid in cur.subfields and sid not in cur.done_subfields:
                merged.append(sid)
                target = cur.id
                continue
            holder = next((i for i in self._queue if sid in self._missions[i].subfields), None)
            if holder is not None:
                merged.append(sid)
                target = holder
                continue
            fresh.append(sid)
        for sid in wanted:
            sub = self._subs[sid]
            if sub.raised_by is None:
                sub.raised_by = sub.tracker.vwc_pct
            sub.alarmed = sub.alarmed or sub.tracker.state == "dry"
        if fresh:
            waiting = next(
                (self._missions[i] for i in self._queue if self._missions[i].kind == "inspect"),
                None,
            )
            if waiting is not None:
                # Several subfields waiting are visited in one trip.
                waiting.subfields.extend(fresh)
                if quick:
                    waiting.quick.update(fresh)
                self._stores.put(
                    self._history_store.set_mission_subfields, waiting.id, list(waiting.subfields)
                )
                self._publish(
                    MissionEvent(self._clock.now(), waiting.id, "queued", tuple(waiting.subfields)),
                    stored=True,
                )
                target = waiting.id
            else:
                m = await self._new_mission(fresh, quick=set(fresh) if quick else set())
                target = m.id
        return target, merged

    async def _new_mission(
        self,
        subfields: list[str],
        *,
        kind: MissionKind = "inspect",
        quick: set[str] | None = None,
    ) -> MissionRun:
        now = self._clock.now()
        mid = await self._stores.call(self._history_store.create_mission, list(subfields), now)
        if not mid:  # no store, or it failed: number missions ourselves, never reusing one
            self._local_ids = max([self._local_ids, *self._missions]) + 1
            mid = self._local_ids
        m = MissionRun(int(mid), list(subfields), kind=kind, quick=set(quick or ()))
        self._missions[m.id] = m
        self._queue.append(m.id)
        self._publish(MissionEvent(now, m.id, "queued", tuple(m.subfields)), stored=True)
        if self._estopped:  # it came while the store was writing: it must not run
            self._cancel_queued("aborted", "e-stop")
        self._wake_runner.set()
        return m

    def _cancel_queued(self, state: str, reason: str) -> None:
        for mid in list(self._queue):
            self._end_mission(self._missions[mid], state, reason)
        self._queue.clear()

    def _end_mission(self, m: MissionRun, state: str, reason: str | None) -> None:
        """Move a mission to a final state: memory, store, subscribers."""
        if m.state in FINAL_STATES:
            return
        store_state = state
        event_state = "finished" if state == "done" else state
        m.state = store_state
        m.reason = reason
        self._stores.put(
            self._history_store.set_mission_state, m.id, store_state, reason, self._clock.now()
        )
        for sid in m.subfields:
            if sid not in m.done_subfields:
                self._subs[sid].raised_by = None
        self._publish(
            MissionEvent(self._clock.now(), m.id, event_state, tuple(m.subfields), reason=reason),
            stored=True,
        )
        self._finished.append(m.id)
        while len(self._finished) > self.settings.finished_kept:
            # Months of missions must not pile up in memory; the store keeps them all.
            self._missions.pop(self._finished.popleft(), None)

    async def _remember_interrupted(self, mid: int) -> None:
        """A mission a crash left behind, listed among the finished ones: clients attaching
        after the restart must see it, not only those connected when the event went out."""
        stored = await self._stores.call(self._history_store.mission, mid)
        subfields = list(stored.subfields) if stored is not None else []
        self._missions[mid] = MissionRun(
            mid, subfields, state="interrupted", reason="engine restarted"
        )
        self._finished.append(mid)

    async def _runner(self) -> None:
        while True:
            await self._wake_runner.wait()
            self._wake_runner.clear()
            while self._queue and not self._estopped and self._robot_state != "fault":
                if self._battery_low() and self._missions[self._queue[0]].kind != "dock":
                    break
                mid = self._queue.popleft()
                m = self._missions[mid]
                self._current = m
                self._stop_reason = None
                try:
                    await self._run(m)
                except Exception as exc:  # a bug must not leave the robot driving
                    log.exception("mission %s crashed", m.id)
                    with contextlib.suppress(Exception):
                        await self._robot.stop()
                    self._fault("engine", f"mission {m.id} failed: {type(exc).__name__}: {exc}")
                    self._end_mission(m, "failed", f"internal error: {exc}")
                    self._set_robot_state("estopped" if self._estopped else "idle")
                finally:
                    self._current = None
                    self._command = None

    async def _run(self, m: MissionRun) -> None:
        now = self._clock.now()
        m.state = "running"
        self._stores.put(self._history_store.set_mission_state, m.id, "running", None, now)
        await self._locate()
        grid = self._fmap.navigable.copy()
        fmap = self._fmap
        start = missions.nearest_navigable(grid, self._cell())
        full = 1 if self.settings.quick else self.settings.viewpoints
        k = {sid: 1 if sid in m.quick else full for sid in m.subfields}
        try:
            if start is None:
                raise PlanError("the robot is not on the map")
            trip = await self._compute(
                functools.partial(
                    missions.plan_trip,
                    fmap,
                    start,
                    m.subfields,
                    per_subfield=k,
                    navigable=grid.copy(),
                    connectivity=self.settings.connectivity,
                )
            )
        except PlanError as exc:
            if self._stop_reason is None:
                self._fault("planner", f"mission {m.id}: {exc}")
                self._end_mission(m, "failed", str(exc))
                return
        if self._stop_reason is not None:
            # An abort or e-stop came while the trip was being planned: it wins.
            self._end_stopped(m, self._stop_reason)
            return
        preview = await self._preview(fmap, trip, grid)
        if self._stop_reason is not None:
            self._end_stopped(m, self._stop_reason)
            return
        m.legs = len(trip.stops)
        m.leg_paths = [leg.path for _, leg in preview]
        m.leg_paths += [()] * (len(trip.stops) - len(m.leg_paths))
        m.viewpoints = tuple(s.cell for s in trip.stops if s.subfield is not None)
        m.driven = [self._cell()]
        self._publish(
            MissionEvent(
                self._clock.now(),
                m.id,
                "started",
                tuple(m.subfields),
                m.path,
                0,
                m.legs,
                viewpoints=m.viewpoints,
            ),
            stored=True,
        )
        for sid in trip.unreachable:
            self._conclude(m, sid, [], cut_short="no viewpoint can be reached")
        values: dict[str, list[ViewpointValue]] = {}
        frames: dict[str, list[np.ndarray | None]] = {}
        remaining = {sid: len(v) for sid, v in missions.stops_by_subfield(trip).items()}
        low_battery = False
        seq = [0]
        tried = {s.cell for s in trip.stops}
        try:
            for i, stop in enumerate(trip.stops):
                if low_battery and stop.subfield is not None:
                    continue
                m.leg = i + 1
                self._set_robot_state("driving" if stop.subfield else "returning")
                planned = preview[i] if i < len(preview) else None
                arrived = await self._drive(m, stop, grid, planned, seq)
                if not arrived and stop.subfield is not None:
                    tried.add(stop.cell)
                    for alt in await self._alternatives(stop, grid, tried):
                        tried.add(alt.cell)
                        if await self._drive(m, alt, grid, None, seq):
                            arrived, stop = True, alt
                            m.viewpoints = (*m.viewpoints, alt.cell)
                            break
                if stop.subfield is None:
                    if not arrived:
                        raise TripStopped("failed", "the dock cannot be reached")
                    continue
                sid = stop.subfield
                if arrived:
                    self._set_robot_state("inspecting")
                    value, frame = await self._look(stop)
                else:
                    value, frame = (
                        ViewpointValue(stop.cell, None, reason=missions.NOT_REACHED),
                        None,
                    )
                values.setdefault(sid, []).append(value)
                frames.setdefault(sid, []).append(frame)
                remaining[sid] -= 1
                if remaining[sid] == 0:
                    self._conclude(m, sid, values[sid], frames[sid])
                await self._poll_battery(force=True)
                if self._battery_low():
                    low_battery = True
                    self._fault(
                        "robot", f"battery low ({self._battery:.2f} V): returning to the dock"
                    )
                    for other, left in remaining.items():
                        if left > 0:
                            self._conclude(
                                m,
                                other,
                                values.get(other, []),
                                frames.get(other),
                                cut_short="low battery",
                            )
                            remaining[other] = 0
        except TripStopped as stop_exc:
            # A subfield whose viewpoints were not all seen gets no verdict from an aborted trip.
            self._end_stopped(m, stop_exc)
            return
        self._command = None
        self._end_mission(m, "done", "low battery" if low_battery else None)
        # An e-stop that came as the last move completed still holds until reset.
        self._set_robot_state("estopped" if self._estopped else "idle")

    def _end_stopped(self, m: MissionRun, stop_exc: TripStopped) -> None:
        self._command = None
        self._end_mission(m, stop_exc.state, stop_exc.reason)
        if stop_exc.state == "failed" and self._robot_state != "fault":
            self._set_robot_state("idle")
        elif self._estopped:
            self._set_robot_state("estopped")
        elif self._robot_state != "fault":
            self._set_robot_state("idle")

    async def _compute(self, call: Callable[[], Any]) -> Any:
        """A pure CPU-heavy call, through `run_compute` when there is one, else inline.

        The call must only read what it is given (copies of anything the loop may change).
        """
        if self._run_compute is None:
            return call()
        return await self._run_compute(call)

    async def _preview(
        self, fmap: FieldMap, trip: Trip, grid: np.ndarray
    ) -> list[tuple[Pose, Leg]]:
        """The legs as planned from where the robot stands, each from the previous stop,
        with the pose each starts from."""
        legs: list[tuple[Pose, Leg]] = []
        pose = self._pose
        for stop in trip.stops:
            try:
                leg = await self._plan(fmap, pose, stop, grid)
            except PlanError:
                break
            if self._stop_reason is not None:
                break
            legs.append((pose, leg))
            x, y = fmap.cell_center_mm(stop.cell)
            pose = Pose(x, y, leg.final_heading_deg)
            # On a big map each leg is a search of the whole grid: let commands in between.
            await asyncio.sleep(0)
        return legs

    async def _alternatives(self, stop: Stop, grid: np.ndarray, tried: set[Cell]) -> list[Stop]:
        """Other viewpoints of the stop's subfield, reachable now, nearest first (two at most)."""
        if stop.subfield is None:
            return []
        here = missions.nearest_navigable(grid, self._cell())
        if here is None:
            return []
        sub = self._fmap.subfield(stop.subfield)
        dist = await self._compute(
            functools.partial(planner.distance_field, grid.copy(), here, self.settings.connectivity)
        )
        cands = sorted(
            (int(dist[v]), v)
            for v in ((int(r), int(c)) for r, c in sub.viewpoints)
            if grid[v] and dist[v] >= 0 and v not in tried
        )
        return [Stop(v, sub.id, missions.face_heading(self._fmap, sub, v)) for _, v in cands[:2]]

    async def _plan(self, fmap: FieldMap, pose: Pose, stop: Stop, grid: np.ndarray) -> Leg:
        """A leg planned on a copy of `grid` (the trip may mark cells blocked meanwhile)."""
        return await self._compute(
            functools.partial(
                missions.plan_leg,
                fmap,
                pose,
                stop,
                navigable=grid.copy(),
                connectivity=self.settings.connectivity,
                max_leg_mm=self.settings.max_leg_mm,
                smooth=self.settings.smooth,
            )
        )

    async def _drive(
        self,
        m: MissionRun,
        stop: Stop,
        grid: np.ndarray,
        planned: tuple[Pose, Leg] | None,
        seq: list[int],
    ) -> bool:
        """Drive to `stop`; True when there, False when it cannot be reached.

        Raises TripStopped on abort, e-stop or a lost link.
        """
        fmap = self._fmap
        replans = 0
        clean = True
        while True:
            self._check_stop()
            leg = None
            if clean and planned is not None and self._still_valid(planned, grid):
                leg = planned[1]
            if leg is None:
                try:
                    leg = await self._plan(fmap, self._pose, stop, grid)
                except PlanError:
                    self._check_stop()
                    return False
                # An abort or e-stop that came while the leg was being planned wins.
                self._check_stop()
            if 0 < m.leg <= len(m.leg_paths):
                m.leg_paths[m.leg - 1] = leg.path
            planned = None
            outcome = await self._execute(m, leg, seq)
            if outcome is None:
                if await self._relocalised_off(stop) and replans < self.settings.max_replans:
                    replans += 1
                    clean = False
                    continue
                return True
            self._check_stop()
            if outcome.reason == "stall":
                ahead = missions.cell_ahead(fmap, self._pose, leg.path)
                if ahead is not None and fmap.in_bounds(ahead) and ahead != self._cell():
                    grid[ahead] = False
                    self._fault(
                        "robot",
                        f"stalled driving into cell {list(ahead)}: marked blocked, replanning",
                    )
            else:
                self._fault("robot", f"{describe_outcome(outcome)}: replanning")
            replans += 1
            clean = False
            if replans > self.settings.max_replans:
                return False
            await self._locate_after_leg()

    def _still_valid(self, planned: tuple[Pose, Leg], grid: np.ndarray) -> bool:
        """A previewed leg still applies: the robot is where (and as) it was planned from, and
        no cell it crosses has been found blocked since."""
        start, leg = planned
        p = self._pose
        if math.hypot(start.x_mm - p.x_mm, start.y_mm - p.y_mm) > 1.0:
            return False
        if abs(normalize_deg(start.heading_deg - p.heading_deg)) > 0.1:
            return False
        # Only cells found blocked on this trip can spoil it: a leg checked on the map's fine
        # layer may cross cells that were never navigable.
        blocked = self._fmap.navigable & ~grid
        if not blocked.any():
            return True
        for a, b in itertools.pairwise(leg.path):
            cells = planner.line_cells(a, b)
            if blocked[cells[:, 0], cells[:, 1]].any():
                return False
        return True

    async def _execute(self, m: MissionRun, leg: Leg, seq: list[int]) -> MoveOutcome | None:
        """Run a leg's commands; None when all completed, else the outcome that did not."""
        for cmd in leg.commands:
            self._check_stop()
            self._command = cmd
            self._publish(
                MissionEvent(
                    self._clock.now(),
                    m.id,
                    "leg",
                    tuple(m.subfields),
                    m.path,
                    m.leg,
                    m.legs,
                    cmd,
                    leg_path=leg.path,
                ),
                stored=False,
            )
            try:
                async with self._robot_lock:
                    outcome = await self._robot.move(cmd)
            except DeviceError as exc:
                self._command = None
                self._set_link("robot", "down")
                self._set_robot_state("fault")
                self._fault("robot", f"link lost during mission {m.id}: {exc}")
                self._cancel_queued("failed", "robot link lost")
                raise TripStopped("failed", f"robot link lost: {exc}") from None
            self._pose = advance(self._pose, cmd, outcome)
            cell = self._cell()
            if not m.driven or m.driven[-1] != cell:
                m.driven.append(cell)
            seq[0] += 1
            self._stores.put(
                self._history_store.add_leg, m.id, seq[0], outcome, self._pose, self._clock.now()
            )
            self._publish_robot()
            if not outcome.completed:
                self._command = None
                if self._stop_reason is not None or outcome.reason in (
                    "abort",
                    "estop",
                    "estopped",
                ):
                    self._check_stop()
                    raise TripStopped("aborted", outcome.reason or "stopped")
                return outcome
        self._command = None
        return None

    def _check_stop(self) -> None:
        if self._stop_reason is not None:
            raise self._stop_reason

    async def _relocalised_off(self, stop: Stop) -> bool:
        """Re-localise after a leg; True when the robot turned out to be off the stop."""
        if self._localise is None:
            return False
        await self._locate_after_leg()
        x, y = self._fmap.cell_center_mm(stop.cell)
        s = self.settings
        if math.hypot(x - self._pose.x_mm, y - self._pose.y_mm) > s.relocalise_tolerance_mm:
            return True
        if stop.face_deg is None:
            return False
        return (
            abs(normalize_deg(stop.face_deg - self._pose.heading_deg)) > s.relocalise_tolerance_deg
        )

    async def _locate_after_leg(self) -> None:
        if self._localise is not None:
            await self._locate()

    async def _locate(self) -> None:
        """Take the aerial pose when a localiser is configured and sees the robot."""
        if self._localise is None:
            return
        try:
            pose = await _maybe_await(self._localise())
        except Exception as exc:  # no aerial fix is not fatal: dead reckoning carries on
            self._fault("localiser", str(exc) or type(exc).__name__)
            return
        if isinstance(pose, Pose):
            self._pose = pose
            self._publish_robot()

    async def _look(self, stop: Stop) -> tuple[ViewpointValue, np.ndarray | None]:
        """One frame at a viewpoint (with retries) and its estimate."""
        if self._camera is None:
            return ViewpointValue(stop.cell, None, reason=missions.NO_FRAME), None
        s = self.settings
        frame = None
        error = "no camera"
        for attempt in range(s.camera_retries + 1):
            self._check_stop()
            try:
                frame = await self._camera.grab(s.camera_timeout_s)
                break
            except Exception as exc:  # DeviceError by contract; anything else counts the same
                error = str(exc) or type(exc).__name__
                if attempt < s.camera_retries:
                    await self._clock.sleep(s.camera_retry_delay_s)
        if frame is None:
            self._fault(
                "camera",
                f"no frame at {list(stop.cell)} after {s.camera_retries + 1} tries: {error}",
            )
            return ViewpointValue(stop.cell, None, reason=missions.NO_FRAME), None
        try:
            est = self._estimator(frame)
        except Exception as exc:  # an odd frame spoils one viewpoint, not the mission
            return ViewpointValue(stop.cell, None, reason=f"no estimate: {exc}"), frame
        return (
            ViewpointValue(
                stop.cell,
                est.vwc_pct,
                est.mean_gray,
                est.soil_fraction,
                bool(est.in_range),
                est.reason,
            ),
            frame,
        )

    def _conclude(
        self,
        m: MissionRun,
        sid: str,
        values: Sequence[ViewpointValue],
        frames: Sequence[np.ndarray | None] | None = None,
        cut_short: str | None = None,
    ) -> None:
        sub = self._subs[sid]
        result = missions.judge(
            m.id,
            sid,
            values,
            threshold_pct=self.settings.alarm.threshold_pct,
            sensor_vwc_pct=sub.raised_by if sub.raised_by is not None else sub.tracker.vwc_pct,
            time_s=self._clock.now(),
            cut_short=cut_short,
            alarmed=sub.alarmed,
        )
        m.done_subfields.add(sid)
        sub.raised_by = None
        sub.alarmed = False
        sub.last = result
        self._history.append(result)
        if result.verdict == "false-alarm":
            sub.cooldown_until = result.time_s + self.settings.cooldown_s
            sub.cooldown_ref = result.sensor_vwc_pct
        fr = list(frames) if frames and len(frames) == len(result.viewpoints) else []
        self._stores.put(self._history_store.add_inspection, result, fr)
        self._publish(InspectionEvent(result), stored=True)
        if self._report is not None:
            try:
                out = self._report(result)
                if inspect.isawaitable(out):
                    task = asyncio.ensure_future(out)
                    self._reports.add(task)  # a task nobody holds may be collected mid-flight
                    task.add_done_callback(self._report_done)
            except Exception as exc:  # reporting is optional: never at the cost of the mission
                self._fault("report", f"verdict not reported: {exc}")

    def _report_done(self, fut: asyncio.Future[Any]) -> None:
        self._reports.discard(fut)
        if not fut.cancelled() and fut.exception() is not None:
            self._fault("report", f"verdict not reported: {fut.exception()}")

    async def _restore_inspections(self) -> None:
        kept = self.settings.history_kept
        rows = await self._stores.call(self._history_store.inspections, None, kept) or []
        for row in rows:
            vals = tuple(
                ViewpointValue(
                    (int(v.cell[0]), int(v.cell[1])),
                    v.vwc_pct,
                    v.mean_gray,
                    v.soil_fraction,
                    v.in_range,
                    v.reason,
                )
                for v in row.viewpoints
            )
            result = InspectionResult(
                mission=row.mission if row.mission is not None else 0,
                subfield=row.subfield,
                verdict=row.verdict,
                mean_vwc_pct=row.mean_vwc_pct,
                min_vwc_pct=row.min_vwc_pct,
                max_vwc_pct=row.max_vwc_pct,
                viewpoints=vals,
                sensor_vwc_pct=row.sensor_vwc_pct,
                time_s=row.time_s,
                threshold_pct=row.threshold_pct
                if row.threshold_pct is not None
                else self.settings.alarm.threshold_pct,
                reason=row.reason,
            )
            self._history.append(result)
            if row.subfield in self._subs:
                self._subs[row.subfield].last = result

    # -- housekeeping --------------------------------------------------------------------------

    async def _ticker(self) -> None:
        while True:
            await self._clock.sleep(self.settings.tick_s)
            try:
                await self._tick()
            except Exception as exc:  # housekeeping must survive a bad adapter or a bug
                log.exception("engine tick failed")
                self._fault("engine", f"housekeeping failed: {type(exc).__name__}: {exc}")

    async def _tick(self) -> None:
        """Stale readings, cooldowns that ran out, and (while idle) heartbeat and battery."""
        now = self._clock.now()
        for sub in self._subs.values():
            ch = sub.tracker.check(now)
            if ch is not None:
                self._stores.put(self._history_store.add_alarm, ch)
                await self._on_alarm(sub, ch)
            elif sub.tracker.state == "dry" and now >= (sub.cooldown_until or math.inf):
                await self._maybe_dispatch(sub, sub.tracker.vwc_pct)
        if self._current is None:
            await self._heartbeat(now)
            await self._poll_battery()
            if self._queue and not self._battery_low():
                self._wake_runner.set()

    async def _heartbeat(self, now: float) -> None:
        hb = self.settings.heartbeat_s
        if hb <= 0 or now - self._last_heartbeat < hb or self._robot_lock.locked():
            return
        self._last_heartbeat = now
        try:
            async with self._robot_lock:
                alive = await self._robot.ping()
        except Exception:  # any failure to answer is a silent robot
            alive = False
        if alive:
            self._set_link("robot", "up")
        elif self._links["robot"] != "down":
            self._set_link("robot", "down")
            self._fault("robot", "the robot does not answer")

    async def _poll_battery(self, force: bool = False) -> None:
        now = self._clock.now()
        if not force and now - self._last_battery_poll < self.settings.battery_poll_s:
            return
        self._last_battery_poll = now
        try:
            async with self._robot_lock:
                volts = await self._robot.battery_v()
        except Exception:  # no reading now; the heartbeat reports a dead link
            return
        if volts is None:
            return
        changed = self._battery is None or abs(volts - self._battery) >= 0.05
        self._battery = float(volts)
        if self._battery_low():
            if not self._low_battery_warned:
                self._low_battery_warned = True
                self._fault(
                    "robot", f"battery low: {volts:.2f} V (limit {self.settings.low_battery_v} V)"
                )
        else:
            self._low_battery_warned = False
        if changed:
            self._publish_robot()

    def _battery_low(self) -> bool:
        return self._battery is not None and self._battery < self.settings.low_battery_v

    # -- publishing ----------------------------------------------------------------------------

    def _publish(self, event: Event, *, stored: bool | None = None) -> None:
        message = event.to_message()
        kind = message["kind"]
        if (stored if stored is not None else kind in _STORED_KINDS) and self._store is not None:
            self._stores.put(self._history_store.add_event, kind, event.time_s, _payload(message))
        for sub in list(self._subscribers):
            sub.offer(message)

    def _publish_robot(self) -> None:
        m = self._current
        self._publish(
            RobotEvent(
                self._clock.now(),
                self._robot_state,
                self._pose,
                self._cell(),
                self._battery,
                None if m is None else m.id,
            )
        )

    def _set_robot_state(self, state: str) -> None:
        if state != self._robot_state:
            self._robot_state = state
            self._publish_robot()

    def _set_link(self, link: str, state: str) -> None:
        if self._links.get(link) != state:
            self._links[link] = state
            self._publish(LinkEvent(self._clock.now(), link, state))

    def _fault(self, source: str, message: str) -> None:
        log.warning("%s: %s", source, message)
        self._publish(FaultEvent(self._clock.now(), source, message))

    # -- the store ----------------------------------------------------------------------------

    def _store_failed(self, method: str, exc: BaseException) -> None:
        """A failing store raises a fault event instead of stopping the engine."""
        log.error("store.%s failed: %s", method, exc)
        if method != "add_event":
            self._publish(FaultEvent(self._clock.now(), "store", f"{method}: {exc}"))

    def _cell(self) -> Cell:
        return self._fmap.cell_at_mm(self._pose.x_mm, self._pose.y_mm)


# -- helpers ---------------------------------------------------------------------------------


def _payload(message: Message) -> Message:
    """An event message without what the event log stores in columns of its own."""
    return {k: v for k, v in message.items() if k not in ("type", "kind", "time")}


def _ok(cid: Any, **fields: Any) -> Message:
    return {"type": "reply", "id": cid, "ok": True, **fields}


def _err(cid: Any, error: str) -> Message:
    return {"type": "reply", "id": cid, "ok": False, "error": error}


def _safe_pose(robot: RobotLink) -> Pose | None:
    try:
        pose = robot.pose
    except (FieldwatchError, AttributeError):
        return None
    return pose if isinstance(pose, Pose) else None


async def _maybe_await(value: Any) -> Any:
    if inspect.isawaitable(value):
        return await value
    return value


def _default_estimator() -> Callable[[np.ndarray], Any]:
    from core.calibration import default_profile
    from core.moisture import estimate

    profile = default_profile()
    return lambda frame: estimate(frame, profile)
