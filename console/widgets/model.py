"""What the console knows of the engine: the last snapshot with every event since applied.

Pure state, no UI: the widgets draw from it and the app feeds it protocol messages
(docs/control-protocol.md). `apply` records what changed so the app redraws only that,
once per tick, however fast events arrive.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
from datetime import datetime
from typing import Any

from core.grid import Pose

Cell = tuple[int, int]
Message = dict[str, Any]

MOVING_STATES = frozenset({"driving", "inspecting", "returning"})
"""Robot states in which a mission is under way and abort means something."""
ENDED_MISSION_STATES = frozenset({"finished", "done", "aborted", "failed", "interrupted"})
HISTORY_WINDOW_S = 6 * 3600.0
"""How far back the per-subfield trend reaches (engine time)."""
HISTORY_STEP_S = 60.0
"""A reading at least this long after the trend's last point is a new point, the others are
not kept (bounded by time, not rate): the engine's rule for the snapshot's history, so a
console attached later draws the same trend. The current reading is drawn as well."""
HISTORY_POINTS = int(HISTORY_WINDOW_S / HISTORY_STEP_S) + 1
LOG_LINES = 500


def parse_time(iso: Any) -> float | None:
    """Seconds since the epoch of a protocol time (`...Z`), or None when absent or malformed."""
    if not isinstance(iso, str):
        return None
    try:
        return datetime.fromisoformat(iso.replace("Z", "+00:00")).timestamp()
    except ValueError:
        return None


def _num(value: Any) -> float | None:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None


def _cell(value: Any) -> Cell | None:
    if isinstance(value, list | tuple) and len(value) == 2:
        return (int(value[0]), int(value[1]))
    return None


def _cells(value: Any) -> tuple[Cell, ...]:
    if not isinstance(value, list | tuple):
        return ()
    return tuple(c for c in (_cell(v) for v in value) if c is not None)


def _pose(value: Any) -> Pose | None:
    if not isinstance(value, dict):
        return None
    x, y, h = _num(value.get("x_mm")), _num(value.get("y_mm")), _num(value.get("heading_deg"))
    if x is None or y is None or h is None:
        return None
    return Pose(x, y, h)


def format_command(command: Any) -> str | None:
    """`{"op": "forward", "mm": 250}` -> `forward 250 mm`; None when there is none."""
    if not isinstance(command, dict):
        return None
    op = command.get("op")
    if op == "forward" and _num(command.get("mm")) is not None:
        return f"forward {command['mm']:.0f} mm"
    if op == "rotate" and _num(command.get("deg")) is not None:
        return f"rotate {command['deg']:+.0f}°"
    return str(op) if op else None


def mission_names(subfields: tuple[str, ...], sep: str = ", ") -> str:
    """The subfields a mission visits, or `to dock` for a trip back to the dock."""
    return sep.join(subfields) or "to dock"


@dataclass(frozen=True)
class ViewpointValue:
    """The moisture seen from one viewpoint of an inspection."""

    cell: Cell | None
    vwc_pct: float | None
    mean_gray: float | None = None


@dataclass(frozen=True)
class Inspection:
    """The result of inspecting one subfield."""

    subfield: str
    verdict: str
    """`confirmed`, `false-alarm`, `ok` or `incomplete`."""
    mean_vwc_pct: float | None
    time_s: float | None
    mission: int | None = None
    min_vwc_pct: float | None = None
    max_vwc_pct: float | None = None
    sensor_vwc_pct: float | None = None
    viewpoints: tuple[ViewpointValue, ...] = ()

    @classmethod
    def from_message(cls, m: Message, subfield: str | None = None) -> Inspection:
        """From an `inspection` event, a `history` reply entry or a snapshot's last_inspection."""
        vps = tuple(
            ViewpointValue(_cell(v.get("cell")), _num(v.get("vwc_pct")), _num(v.get("mean_gray")))
            for v in m.get("viewpoints") or ()
            if isinstance(v, dict)
        )
        mission = m.get("mission")
        return cls(
            subfield=str(m.get("subfield") or subfield or "?"),
            verdict=str(m.get("verdict") or "?"),
            mean_vwc_pct=_num(m.get("mean_vwc_pct")),
            time_s=parse_time(m.get("time")),
            mission=mission if isinstance(mission, int) else None,
            min_vwc_pct=_num(m.get("min_vwc_pct")),
            max_vwc_pct=_num(m.get("max_vwc_pct")),
            sensor_vwc_pct=_num(m.get("sensor_vwc_pct")),
            viewpoints=vps,
        )


@dataclass
class SubfieldView:
    """One subfield's live record (mutable: it changes with every reading)."""

    id: str
    name: str | None = None
    """What the operator calls it (`north bed`), when the engine's sensor spec names it."""
    vwc_pct: float | None = None
    """The current value, None when stale, faulty or unknown: never a stale value."""
    sensor_v: float | None = None
    state: str = "unknown"
    reading_s: float | None = None
    """Engine time of the last reading, to show its age."""
    alarm: bool = False
    history: deque[tuple[float, float]] = field(
        default_factory=lambda: deque(maxlen=HISTORY_POINTS)
    )
    """(engine time, VWC %) of recent readings, oldest first."""
    last_inspection: Inspection | None = None


@dataclass(frozen=True)
class MissionView:
    """One mission as the console last heard of it."""

    id: int
    subfields: tuple[str, ...] = ()
    state: str = "queued"
    leg: int | None = None
    legs: int | None = None
    path: tuple[Cell, ...] = ()
    driven: tuple[Cell, ...] = ()
    viewpoints: tuple[Cell, ...] = ()
    command: str | None = None
    reason: str | None = None

    @property
    def active(self) -> bool:
        return self.state not in ENDED_MISSION_STATES and self.state != "queued"


@dataclass(frozen=True)
class RobotView:
    """The robot as last reported."""

    state: str = "idle"
    pose: Pose | None = None
    cell: Cell | None = None
    battery_v: float | None = None


@dataclass(frozen=True)
class LogLine:
    """One line of the event log."""

    time_s: float | None
    text: str
    level: str = "info"
    """`info`, `warn` or `error`: decides the colour."""


class ConsoleState:
    """The engine's state as seen through the protocol, plus what changed since last asked."""

    def __init__(self) -> None:
        self.now_s: float | None = None
        """Latest engine time seen in a message."""
        self.clock_s: float | None = None
        """Engine time now as the app estimates it between messages (None: not estimated)."""
        self.subfields: dict[str, SubfieldView] = {}
        self.robot = RobotView()
        self.missions: dict[int, MissionView] = {}
        self.current_mission: int | None = None
        self.auto_dispatch: bool | None = None
        self.links: dict[str, str] = {}
        self.map: Message | None = None
        """The snapshot's `map` block, as sent (the map widget rebuilds the FieldMap)."""
        self.map_version = 0
        self.inspections: deque[Inspection] = deque(maxlen=200)
        """Inspection results heard since connecting, newest last."""
        self.log: deque[LogLine] = deque(maxlen=LOG_LINES)
        self.have_snapshot = False
        self._dirty_rows: set[str] = set()
        self._dirty: set[str] = set()
        self._new_log: list[LogLine] = []
        self._rows_rebuilt = False

    # -- reading the state -------------------------------------------------------------

    @property
    def display_now(self) -> float | None:
        """Engine time to show and to measure ages against: the app's estimate when it has
        one (so ages keep growing while the engine is quiet), else the latest seen."""
        if self.clock_s is None:
            return self.now_s
        return self.clock_s if self.now_s is None else max(self.clock_s, self.now_s)

    @property
    def mission(self) -> MissionView | None:
        """The mission under way, if any."""
        if self.current_mission is None:
            return None
        return self.missions.get(self.current_mission)

    def queued(self) -> list[MissionView]:
        return [m for m in self.missions.values() if m.state == "queued"]

    def dry_subfields(self) -> list[str]:
        return [s.id for s in self.subfields.values() if s.state == "dry"]

    def at_dock(self) -> bool:
        """The robot is on the map's dock cell."""
        dock = _cell((self.map or {}).get("dock"))
        return dock is not None and self.robot.cell == dock

    def states(self) -> dict[str, str]:
        return {s.id: s.state for s in self.subfields.values()}

    def take_changes(self) -> tuple[set[str], set[str], list[LogLine], bool]:
        """(dirty panels, dirty subfield rows, new log lines, rows rebuilt) since the last call.

        Panels are `sensors`, `map`, `robot`, `status`.
        """
        out = (self._dirty, self._dirty_rows, self._new_log, self._rows_rebuilt)
        self._dirty, self._dirty_rows, self._new_log = set(), set(), []
        self._rows_rebuilt = False
        return out

    def note(self, text: str, level: str = "info") -> None:
        """Add a line of the console's own (connection, command replies) to the log."""
        self._log(self.now_s, text, level)

    # -- applying messages -------------------------------------------------------------

    def apply(self, m: Message) -> None:
        """Apply one snapshot or event; anything else (and anything malformed) is ignored.

        A malformed field never takes the console down: the message is noted in the log
        and whatever it had already changed stays (each field is checked as it is read).
        """
        if not isinstance(m, dict):
            return
        kind = m.get("type")
        t = parse_time(m.get("time"))
        try:
            if t is not None and (self.now_s is None or t > self.now_s):
                self.now_s = t
            if kind == "snapshot":
                self._snapshot(m, t)
                return
            if kind != "event":
                return
            handler = getattr(self, f"_on_{m.get('kind')}", None)
            if handler is not None:
                handler(m, t)
        except (TypeError, ValueError, KeyError, AttributeError, IndexError) as exc:
            self._log(t, f"malformed {kind} {m.get('kind') or ''} ignored: {exc}", "warn")
            # Redraw everything: the message may have changed part of the state.
            self._dirty |= {"sensors", "map", "robot", "status"}
            self._rows_rebuilt = True

    def _log(self, t: float | None, text: str, level: str = "info") -> None:
        line = LogLine(t, text, level)
        self.log.append(line)
        self._new_log.append(line)

    def _snapshot(self, m: Message, t: float | None) -> None:
        self.have_snapshot = True
        self.subfields = {}
        for s in m.get("subfields") or ():
            if not isinstance(s, dict) or "id" not in s:
                continue
            view = SubfieldView(id=str(s["id"]))
            name = s.get("name")
            view.name = (name.strip() or None) if isinstance(name, str) else None
            view.state = str(s.get("state") or "unknown")
            view.vwc_pct = _num(s.get("vwc_pct")) if view.state in ("ok", "dry") else None
            view.sensor_v = _num(s.get("sensor_v")) if view.state in ("ok", "dry") else None
            age = _num(s.get("age_s"))
            view.reading_s = t - age if t is not None and age is not None else None
            view.alarm = bool(s.get("alarm"))
            for point in s.get("history") or ():
                if not isinstance(point, list | tuple) or len(point) < 2:
                    continue
                pt, pv = parse_time(point[0]), _num(point[1])
                if pt is not None and pv is not None:
                    view.history.append((pt, pv))
            last = s.get("last_inspection")
            if isinstance(last, dict):
                view.last_inspection = Inspection.from_message(last, view.id)
            self.subfields[view.id] = view
        robot = m.get("robot") or {}
        self.robot = RobotView(
            state=str(robot.get("state") or "idle"),
            pose=_pose(robot.get("pose")),
            cell=_cell(robot.get("cell")),
            battery_v=_num(robot.get("battery_v")),
        )
        self.missions = {}
        self.current_mission = None
        for ms in m.get("missions") or ():
            if isinstance(ms, dict) and isinstance(ms.get("id"), int):
                self.missions[ms["id"]] = MissionView(
                    id=ms["id"],
                    subfields=tuple(ms.get("subfields") or ()),
                    state=str(ms.get("state") or "queued"),
                )
        rm = robot.get("mission")
        if isinstance(rm, dict) and isinstance(rm.get("id"), int):
            self.missions[rm["id"]] = MissionView(
                id=rm["id"],
                subfields=tuple(rm.get("subfields") or ()),
                state="running",
                leg=rm.get("leg"),
                legs=rm.get("legs"),
                path=_cells(rm.get("path")),
                driven=_cells(rm.get("driven")),
                viewpoints=_cells(rm.get("viewpoints")),
                command=format_command(robot.get("command")),
            )
            self.current_mission = rm["id"]
        self.auto_dispatch = m.get("auto_dispatch")
        links = m.get("links")
        self.links = {str(k): str(v) for k, v in links.items()} if isinstance(links, dict) else {}
        if isinstance(m.get("map"), dict):
            self.map = m["map"]
            self.map_version += 1
        self._dirty |= {"sensors", "map", "robot", "status"}
        self._rows_rebuilt = True

    def _subfield(self, m: Message) -> SubfieldView | None:
        sid = m.get("subfield")
        if not isinstance(sid, str):
            return None
        view = self.subfields.get(sid)
        if view is None:
            # A subfield the snapshot did not list (map refreshed): show it anyway.
            view = self.subfields[sid] = SubfieldView(id=sid)
            self._rows_rebuilt = True
            self._dirty.add("sensors")
        self._dirty_rows.add(sid)
        return view

    def _on_reading(self, m: Message, t: float | None) -> None:
        view = self._subfield(m)
        if view is None:
            return
        state = str(m.get("state") or view.state)
        if state != view.state:
            self._dirty.add("map")
        view.state = state
        vwc = _num(m.get("vwc_pct"))
        current = state in ("ok", "dry")
        view.vwc_pct = vwc if current else None
        view.sensor_v = _num(m.get("sensor_v")) if current else None
        view.reading_s = t
        if vwc is not None and t is not None and current:
            history = view.history
            if not history or t - history[-1][0] >= HISTORY_STEP_S:
                history.append((t, vwc))

    def _on_alarm(self, m: Message, t: float | None) -> None:
        view = self._subfield(m)
        if view is None:
            return
        state = str(m.get("state") or view.state)
        vwc = _num(m.get("vwc_pct"))
        was_dry = view.alarm or view.state == "dry"
        view.state = state
        view.alarm = state == "dry"
        if state not in ("ok", "dry"):
            view.vwc_pct = None
            view.sensor_v = None
        elif vwc is not None:
            view.vwc_pct = vwc
        self._dirty.add("map")
        text = {
            "dry": "dry: alarm raised",
            "ok": "ok: alarm cleared" if was_dry else "ok",
            "stale": "stale: no recent reading",
            "fault": "sensor fault",
        }.get(state, state)
        value = f" ({vwc:.1f} %)" if vwc is not None and state in ("ok", "dry") else ""
        level = "warn" if state in ("dry", "stale") else "error" if state == "fault" else "info"
        self._log(t, f"{view.id} {text}{value}", level)

    def _on_mission(self, m: Message, t: float | None) -> None:
        mid = m.get("id")
        if not isinstance(mid, int):
            return
        old = self.missions.get(mid) or MissionView(id=mid)
        state = str(m.get("state") or old.state)
        path = _cells(m.get("path")) or old.path
        viewpoints = _cells(m.get("viewpoints")) or old.viewpoints
        subfields = tuple(m.get("subfields") or old.subfields)
        if not viewpoints and self.map:
            viewpoints = tuple(
                c
                for s in self.map.get("subfields") or ()
                if s.get("id") in subfields
                for c in _cells(s.get("viewpoints"))
            )
        mission = replace(
            old,
            subfields=subfields,
            state="running" if state in ("started", "leg") else state,
            leg=m.get("leg", old.leg),
            legs=m.get("legs", old.legs),
            path=path,
            driven=_cells(m.get("driven")) or old.driven,
            viewpoints=viewpoints,
            command=format_command(m.get("command")) or old.command,
            reason=m.get("reason") or old.reason,
        )
        self.missions[mid] = mission
        names = mission_names(subfields)
        if state in ("started", "leg"):
            self.current_mission = mid
        elif state in ENDED_MISSION_STATES and self.current_mission == mid:
            self.current_mission = None
        # Keep the queue display short: forget missions that ended long ago.
        ended = [k for k, v in self.missions.items() if v.state in ENDED_MISSION_STATES]
        for k in ended[:-20]:
            del self.missions[k]
        self._dirty |= {"map", "robot"}
        if state == "leg":
            return
        reason = f": {mission.reason}" if mission.reason and state != "queued" else ""
        level = {"aborted": "warn", "failed": "error", "interrupted": "warn"}.get(state, "info")
        n = mission.legs
        legs = f", {n} leg{'' if n == 1 else 's'}" if state == "started" and n else ""
        self._log(t, f"mission #{mid} ({names}) {state}{legs}{reason}", level)

    def _on_robot(self, m: Message, t: float | None) -> None:
        old = self.robot
        state = str(m.get("state") or old.state)
        cell = _cell(m.get("cell")) or old.cell
        self.robot = RobotView(
            state=state,
            pose=_pose(m.get("pose")) or old.pose,
            cell=cell,
            battery_v=_num(m.get("battery_v")) if "battery_v" in m else old.battery_v,
        )
        mission = self.mission
        if (
            mission is not None
            and cell is not None
            and (not mission.driven or mission.driven[-1] != cell)
        ):
            self.missions[mission.id] = replace(mission, driven=(*mission.driven, cell))
        if state != old.state:
            level = "error" if state in ("estopped", "fault") else "info"
            label = "E-STOPPED" if state == "estopped" else state
            self._log(t, f"robot {label}", level)
        self._dirty |= {"robot", "map"}

    def _on_inspection(self, m: Message, t: float | None) -> None:
        result = Inspection.from_message(m)
        self.inspections.append(result)
        view = self.subfields.get(result.subfield)
        if view is not None:
            view.last_inspection = result
            self._dirty_rows.add(view.id)
        mean = f" {result.mean_vwc_pct:.1f} %" if result.mean_vwc_pct is not None else ""
        sensor = (
            f" (sensor {result.sensor_vwc_pct:.1f} %)" if result.sensor_vwc_pct is not None else ""
        )
        level = "warn" if result.verdict == "confirmed" else "info"
        self._log(t, f"{result.subfield} inspected: {result.verdict}{mean}{sensor}", level)

    def _on_link(self, m: Message, t: float | None) -> None:
        link, state = str(m.get("link") or "?"), str(m.get("state") or "?")
        self.links[link] = state
        self._dirty.add("robot")
        self._log(t, f"{link} link {state}", "info" if state == "up" else "error")

    def _on_fault(self, m: Message, t: float | None) -> None:
        self._log(t, f"fault ({m.get('source') or '?'}): {m.get('message') or ''}", "error")

    def _on_state(self, m: Message, t: float | None) -> None:
        if "auto_dispatch" in m:
            self.auto_dispatch = bool(m["auto_dispatch"])
            self._dirty.add("robot")
            self._log(t, f"auto-dispatch {'on' if self.auto_dispatch else 'off'}")

    def _on_map(self, m: Message, t: float | None) -> None:
        # Not in the protocol yet: a refreshed map sent as an event carrying a `map` block.
        if isinstance(m.get("map"), dict):
            self.map = m["map"]
            self.map_version += 1
            self._dirty.add("map")
            self._log(t, "aerial map refreshed")
