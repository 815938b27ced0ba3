"""The engine's immutable events and state snapshot, in the shapes of docs/control-protocol.md."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from core.clock import iso_utc
from core.grid import Cell, Pose
from core.motion import Command, Rotate

if TYPE_CHECKING:
    from core.mission import InspectionResult

Message = dict[str, Any]


def command_message(command: Command | None) -> Message | None:
    """`{"op": "rotate", "deg": x}` or `{"op": "forward", "mm": x}` (None stays None)."""
    if command is None:
        return None
    if isinstance(command, Rotate):
        return {"op": "rotate", "deg": float(command.deg)}
    return {"op": "forward", "mm": float(command.mm)}


def pose_message(pose: Pose | None) -> Message | None:
    if pose is None:
        return None
    return {
        "x_mm": round(float(pose.x_mm), 2),
        "y_mm": round(float(pose.y_mm), 2),
        "heading_deg": round(float(pose.heading_deg), 2),
    }


def cells_message(cells: Sequence[Cell]) -> list[list[int]]:
    return [[int(r), int(c)] for r, c in cells]


def _cell(cell: Cell | None) -> list[int] | None:
    return None if cell is None else [int(cell[0]), int(cell[1])]


def _round(v: float | None, nd: int = 2) -> float | None:
    return None if v is None else round(float(v), nd)


def _event(kind: str, time_s: float, **fields: Any) -> Message:
    return {"type": "event", "kind": kind, "time": iso_utc(time_s), **fields}


@dataclass(frozen=True)
class ReadingEvent:
    """A sensor reading, after conversion and after it was stored."""

    time_s: float
    subfield: str
    node: str
    vwc_pct: float | None
    sensor_v: float | None
    state: str
    channel: str | None = None
    raw: int | None = None
    pin_v: float | None = None

    def to_message(self) -> Message:
        return _event(
            "reading",
            self.time_s,
            subfield=self.subfield,
            node=self.node,
            vwc_pct=_round(self.vwc_pct),
            sensor_v=_round(self.sensor_v, 3),
            state=self.state,
            channel=self.channel,
            raw=self.raw,
            pin_v=_round(self.pin_v, 4),
        )


@dataclass(frozen=True)
class AlarmEvent:
    """A subfield's alarm state changed (ok / dry / stale / fault)."""

    time_s: float
    subfield: str
    state: str
    vwc_pct: float | None
    previous: str | None = None

    def to_message(self) -> Message:
        return _event(
            "alarm",
            self.time_s,
            subfield=self.subfield,
            state=self.state,
            vwc_pct=_round(self.vwc_pct),
            previous=self.previous,
        )


@dataclass(frozen=True)
class MissionEvent:
    """A mission was queued, started, began a command of a leg, or ended."""

    time_s: float
    id: int
    state: str
    """`queued`, `started`, `leg`, `finished`, `aborted`, `failed`, `interrupted`."""
    subfields: tuple[str, ...] = ()
    path: tuple[Cell, ...] = ()
    leg: int | None = None
    legs: int | None = None
    command: Command | None = None
    reason: str | None = None
    viewpoints: tuple[Cell, ...] = ()
    leg_path: tuple[Cell, ...] = ()
    """`path` is the whole trip's route as planned now; this is the current leg's part."""

    def to_message(self) -> Message:
        return _event(
            "mission",
            self.time_s,
            id=self.id,
            state=self.state,
            subfields=list(self.subfields),
            path=cells_message(self.path),
            leg=self.leg,
            legs=self.legs,
            command=command_message(self.command),
            reason=self.reason,
            viewpoints=cells_message(self.viewpoints),
            leg_path=cells_message(self.leg_path),
        )


@dataclass(frozen=True)
class RobotEvent:
    """The robot's state or pose changed."""

    time_s: float
    state: str
    pose: Pose | None
    cell: Cell | None
    battery_v: float | None = None
    mission: int | None = None

    def to_message(self) -> Message:
        return _event(
            "robot",
            self.time_s,
            state=self.state,
            pose=pose_message(self.pose),
            cell=_cell(self.cell),
            battery_v=_round(self.battery_v),
            mission=self.mission,
        )


def inspection_fields(result: InspectionResult) -> Message:
    """An inspection result as the protocol's fields (without type/kind/time)."""
    return {
        "mission": result.mission,
        "subfield": result.subfield,
        "verdict": result.verdict,
        "mean_vwc_pct": _round(result.mean_vwc_pct),
        "min_vwc_pct": _round(result.min_vwc_pct),
        "max_vwc_pct": _round(result.max_vwc_pct),
        "viewpoints": [
            {
                "cell": [int(v.cell[0]), int(v.cell[1])],
                "vwc_pct": _round(v.vwc_pct),
                "mean_gray": _round(v.mean_gray),
                "soil_fraction": _round(v.soil_fraction, 3),
                "in_range": bool(v.in_range),
                "reason": v.reason,
            }
            for v in result.viewpoints
        ],
        "sensor_vwc_pct": _round(result.sensor_vwc_pct),
        "threshold_pct": _round(result.threshold_pct),
        "reason": result.reason,
    }


@dataclass(frozen=True)
class InspectionEvent:
    """A subfield was inspected: the verdict and what each viewpoint saw."""

    result: InspectionResult

    @property
    def time_s(self) -> float:
        return self.result.time_s

    def to_message(self) -> Message:
        return _event("inspection", self.result.time_s, **inspection_fields(self.result))


@dataclass(frozen=True)
class LinkEvent:
    """A device link went up or down."""

    time_s: float
    link: str
    """`sensors` or `robot`."""
    state: str
    """`up` or `down`."""

    def to_message(self) -> Message:
        return _event("link", self.time_s, link=self.link, state=self.state)


@dataclass(frozen=True)
class FaultEvent:
    """Something the operator must know about went wrong."""

    time_s: float
    source: str
    message: str

    def to_message(self) -> Message:
        return _event("fault", self.time_s, source=self.source, message=self.message)


@dataclass(frozen=True)
class StateEvent:
    """An engine setting changed (auto-dispatch)."""

    time_s: float
    auto_dispatch: bool

    def to_message(self) -> Message:
        return _event("state", self.time_s, auto_dispatch=self.auto_dispatch)


@dataclass(frozen=True)
class MapEvent:
    """The field map was refreshed; `map` is the snapshot's map block."""

    time_s: float
    map: Mapping[str, Any]

    def to_message(self) -> Message:
        return _event("map", self.time_s, map=dict(self.map))


Event = (
    ReadingEvent
    | AlarmEvent
    | MissionEvent
    | RobotEvent
    | InspectionEvent
    | LinkEvent
    | FaultEvent
    | StateEvent
    | MapEvent
)


# --- the snapshot -----------------------------------------------------------------------------


@dataclass(frozen=True)
class LastInspection:
    verdict: str
    mean_vwc_pct: float | None
    time_s: float


@dataclass(frozen=True)
class SubfieldView:
    """One subfield as the snapshot shows it."""

    id: str
    state: str
    vwc_pct: float | None
    sensor_v: float | None
    age_s: float | None
    history: tuple[tuple[float, float], ...] = ()
    cooldown_until_s: float | None = None
    last_inspection: LastInspection | None = None
    node: str | None = None
    queued: bool = False
    name: str | None = None
    """The subfield's name from its sensor's spec (`north bed`), if it has one."""


@dataclass(frozen=True)
class MissionView:
    id: int
    subfields: tuple[str, ...]
    state: str
    reason: str | None = None


@dataclass(frozen=True)
class ActiveMission:
    """The running mission as the robot block shows it."""

    id: int
    subfields: tuple[str, ...]
    leg: int
    legs: int
    path: tuple[Cell, ...]
    driven: tuple[Cell, ...]
    viewpoints: tuple[Cell, ...]
    leg_path: tuple[Cell, ...] = ()


@dataclass(frozen=True)
class RobotView:
    state: str
    pose: Pose | None
    cell: Cell | None
    battery_v: float | None = None
    mission: ActiveMission | None = None
    command: Command | None = None


@dataclass(frozen=True)
class EngineState:
    """Everything a client needs to draw the whole picture at one instant."""

    time_s: float
    subfields: tuple[SubfieldView, ...]
    robot: RobotView
    missions: tuple[MissionView, ...]
    auto_dispatch: bool
    links: Mapping[str, str]
    map: Mapping[str, Any] | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)


def _stale_safe(view: SubfieldView) -> tuple[float | None, float | None]:
    # A stale or faulty value is never shown as current, whatever the engine kept.
    if view.state in ("ok", "dry"):
        return view.vwc_pct, view.sensor_v
    return None, None


def snapshot_message(state: EngineState) -> Message:
    """The snapshot a client receives first."""
    subs = []
    for s in state.subfields:
        vwc, volts = _stale_safe(s)
        last = s.last_inspection
        subs.append(
            {
                "id": s.id,
                "vwc_pct": _round(vwc),
                "sensor_v": _round(volts, 3),
                "state": s.state,
                "age_s": _round(s.age_s, 1),
                "history": [[iso_utc(t), round(float(v), 2)] for t, v in s.history],
                "alarm": s.state == "dry",
                "cooldown_until": None
                if s.cooldown_until_s is None
                else iso_utc(s.cooldown_until_s),
                "last_inspection": None
                if last is None
                else {
                    "verdict": last.verdict,
                    "mean_vwc_pct": _round(last.mean_vwc_pct),
                    "time": iso_utc(last.time_s),
                },
                "node": s.node,
                "name": s.name,
                "queued": s.queued,
            }
        )
    r = state.robot
    m = r.mission
    robot = {
        "state": r.state,
        "pose": pose_message(r.pose),
        "cell": _cell(r.cell),
        "battery_v": _round(r.battery_v),
        "mission": None
        if m is None
        else {
            "id": m.id,
            "subfields": list(m.subfields),
            "leg": m.leg,
            "legs": m.legs,
            "path": cells_message(m.path),
            "driven": cells_message(m.driven),
            "viewpoints": cells_message(m.viewpoints),
            "leg_path": cells_message(m.leg_path),
        },
        "leg": None if m is None else m.leg,
        "command": command_message(r.command),
    }
    return {
        "type": "snapshot",
        "time": iso_utc(state.time_s),
        "subfields": subs,
        "robot": robot,
        "missions": [
            {"id": v.id, "subfields": list(v.subfields), "state": v.state, "reason": v.reason}
            for v in state.missions
        ],
        "auto_dispatch": state.auto_dispatch,
        "links": dict(state.links),
        "map": None if state.map is None else dict(state.map),
        **dict(state.extra),
    }
