"""Missions as pure functions: viewpoints, trip order, legs between stops, and the verdict."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from core import planner
from core.errors import PlanError
from core.grid import Cell, FieldMap, Pose, Subfield
from core.motion import Command, Forward, Rotate, normalize_deg, path_to_commands

Verdict = Literal["confirmed", "false-alarm", "ok", "incomplete"]

# A pose this close to its cell's centre counts as on it: no correcting move first.
ON_CENTRE_MM = 5.0
# Turns smaller than this are not worth a command (the robot's turn resolution is ~4 deg).
MIN_TURN_DEG = 0.5


@dataclass(frozen=True)
class Stop:
    """One place a trip goes to: a viewpoint of a subfield, or the dock (subfield None)."""

    cell: Cell
    subfield: str | None = None
    face_deg: float | None = None
    """Heading to turn to on arrival so the camera faces the subfield's soil."""


@dataclass(frozen=True)
class Trip:
    """The stops of one mission in driving order, ending at the dock."""

    stops: tuple[Stop, ...]
    unreachable: tuple[str, ...] = ()
    """Requested subfields with no reachable viewpoint: they are not visited."""

    @property
    def subfields(self) -> tuple[str, ...]:
        seen: dict[str, None] = {}
        for s in self.stops:
            if s.subfield is not None:
                seen.setdefault(s.subfield)
        return tuple(seen)


@dataclass(frozen=True)
class Leg:
    """How to get from a pose to a stop: the cells to cross and the commands that do it."""

    path: tuple[Cell, ...]
    commands: tuple[Command, ...]
    final_heading_deg: float
    stop: Stop


@dataclass(frozen=True)
class ViewpointValue:
    """What one viewpoint of an inspection saw."""

    cell: Cell
    vwc_pct: float | None
    mean_gray: float | None = None
    soil_fraction: float | None = None
    in_range: bool = True
    reason: str | None = None
    """Why there is no value: `no frame`, `not reached`, or the estimator's reason."""


NO_FRAME = "no frame"
NOT_REACHED = "not reached"


@dataclass(frozen=True)
class InspectionResult:
    """The outcome of inspecting one subfield on one mission."""

    mission: int
    subfield: str
    verdict: Verdict
    mean_vwc_pct: float | None
    min_vwc_pct: float | None
    max_vwc_pct: float | None
    viewpoints: tuple[ViewpointValue, ...]
    sensor_vwc_pct: float | None
    """The sensor reading that raised the inspection (latest when requested by hand)."""
    time_s: float
    threshold_pct: float
    reason: str | None = None
    """Why the verdict is `incomplete`, else None."""


def choose_viewpoints(
    subfield: Subfield,
    k: int = 3,
    *,
    allowed: np.ndarray | None = None,
) -> tuple[Cell, ...]:
    """Up to `k` of the subfield's viewpoints spread along its border.

    Farthest-point sampling: start from the viewpoint farthest from the centroid, then
    repeatedly take the one farthest from those chosen. `allowed` (bool grid) filters the
    candidates, e.g. to those reachable now. Deterministic: ties go to the earlier viewpoint.
    """
    cands = [tuple(map(int, v)) for v in subfield.viewpoints]
    if allowed is not None:
        cands = [v for v in cands if bool(allowed[v])]
    if k <= 0 or not cands:
        return ()
    pts = np.asarray(cands, dtype=float)
    centre = np.asarray(subfield.centroid, dtype=float)
    first = int(np.argmax(((pts - centre) ** 2).sum(axis=1)))
    chosen = [first]
    nearest = ((pts - pts[first]) ** 2).sum(axis=1)
    while len(chosen) < min(k, len(cands)):
        nxt = int(np.argmax(nearest))
        if nearest[nxt] <= 0:
            break
        chosen.append(nxt)
        nearest = np.minimum(nearest, ((pts - pts[nxt]) ** 2).sum(axis=1))
    return tuple(cands[i] for i in chosen)


def face_heading(fmap: FieldMap, subfield: Subfield, cell: Cell) -> float:
    """Heading (deg) from a viewpoint's centre to the nearest soil cell of the subfield."""
    cells = np.asarray(subfield.cells, dtype=float).reshape(-1, 2)
    if cells.size == 0:
        target = np.asarray(subfield.centroid, dtype=float)
    else:
        d2 = ((cells - np.asarray(cell, dtype=float)) ** 2).sum(axis=1)
        target = cells[int(np.argmin(d2))]
    dr = float(target[0]) - cell[0]
    dc = float(target[1]) - cell[1]
    # Screen y grows downwards, so a heading h points along (cos h, -sin h) in (col, row).
    return normalize_deg(math.degrees(math.atan2(-dr, dc)))


def plan_trip(
    fmap: FieldMap,
    start: Cell,
    subfields: Sequence[str],
    *,
    per_subfield: int | Mapping[str, int] = 3,
    navigable: np.ndarray | None = None,
    connectivity: int = 8,
    dock: Cell | None = None,
) -> Trip:
    """The stops visiting each subfield's viewpoints, subfields in shortest order, then the dock.

    `navigable` overrides the map's grid (cells found blocked on this trip).
    `per_subfield` is one count for all, or a count per subfield id. With 1 (quick mode)
    the trip's planner picks the subfield's nearest viewpoint; otherwise the viewpoints
    are spread (`choose_viewpoints`) and the entry into the subfield is the one the trip
    order finds shortest, the rest follow nearest first.
    """
    grid = fmap.navigable if navigable is None else navigable
    dist = planner.distance_field(grid, start, connectivity)
    reachable = dist >= 0
    chosen: dict[str, tuple[Cell, ...]] = {}
    counts: dict[str, int] = {}
    unreachable: list[str] = []
    for sid in dict.fromkeys(subfields):
        sub = fmap.subfield(sid)
        k = per_subfield if isinstance(per_subfield, int) else per_subfield.get(sid, 3)
        counts[sid] = k
        if k <= 1:
            vps = tuple(v for v in map(_cell, sub.viewpoints) if reachable[v])
        else:
            vps = choose_viewpoints(sub, k, allowed=reachable)
        if vps:
            chosen[sid] = vps
        else:
            unreachable.append(sid)
    home = _cell(dock if dock is not None else (fmap.dock if fmap.dock is not None else start))
    if not reachable[home]:
        raise PlanError(f"the dock {list(home)} cannot be reached from {list(start)}")
    stops: list[Stop] = []
    if chosen:
        order = planner.order_trip(grid, start, chosen, connectivity, return_to=home)
        for sid, entry in order:
            sub = fmap.subfield(sid)
            cells = (
                [entry] if counts[sid] <= 1 else _tour_from(grid, entry, chosen[sid], connectivity)
            )
            stops.extend(Stop(c, sid, face_heading(fmap, sub, c)) for c in cells)
    stops.append(Stop(home))
    return Trip(tuple(stops), tuple(unreachable))


def _cell(v: Sequence[int]) -> Cell:
    return (int(v[0]), int(v[1]))


def _tour_from(
    grid: np.ndarray, entry: Cell, cells: Sequence[Cell], connectivity: int = 8
) -> list[Cell]:
    """`entry` first, then the others nearest-first by driving distance."""
    tour = [entry]
    rest = [c for c in cells if c != entry]
    while rest:
        d = planner.distance_field(grid, tour[-1], connectivity)
        rest.sort(key=lambda c: (int(d[c]) if d[c] >= 0 else 1 << 30, c))
        tour.append(rest.pop(0))
    return tour


def nearest_navigable(grid: np.ndarray, cell: Cell) -> Cell | None:
    """The navigable cell nearest (Euclidean) to `cell`; itself when navigable."""
    r, c = cell
    if 0 <= r < grid.shape[0] and 0 <= c < grid.shape[1] and grid[r, c]:
        return cell
    free = np.argwhere(grid)
    if free.size == 0:
        return None
    d2 = ((free - np.asarray(cell)) ** 2).sum(axis=1)
    return _cell(free[int(np.argmin(d2))])


def plan_leg(
    fmap: FieldMap,
    pose: Pose,
    stop: Stop,
    *,
    navigable: np.ndarray | None = None,
    connectivity: int = 8,
    max_leg_mm: float | None = None,
    smooth: bool = True,
) -> Leg:
    """Commands taking the robot from `pose` to `stop`'s cell centre, then facing the soil.

    When the pose is off its cell's centre (after a partial move or a re-localisation) the
    leg first drives straight to the centre of the nearest navigable cell.
    Raises PlanError when the stop cannot be reached.
    """
    grid = fmap.navigable if navigable is None else navigable
    here = fmap.cell_at_mm(pose.x_mm, pose.y_mm)
    start = nearest_navigable(grid, here)
    if start is None:
        raise PlanError("no navigable cell left on the map")
    path = planner.shortest_path(grid, start, stop.cell, connectivity, heading_deg=pose.heading_deg)
    if smooth and len(path) > 2:
        # Straight legs are checked on the map's fine layer when it has one (closed where
        # this trip found cells blocked), else on the cells.
        path = planner.smooth_path(
            path, grid, fine=fmap.fine_free(grid), fine_per_cell=fmap.fine_per_cell
        )
    commands: list[Command] = []
    heading = pose.heading_deg
    cx, cy = fmap.cell_center_mm(start)
    off = math.hypot(cx - pose.x_mm, cy - pose.y_mm)
    if off > ON_CENTRE_MM:
        turn, heading = _turn(heading, math.degrees(math.atan2(-(cy - pose.y_mm), cx - pose.x_mm)))
        commands.extend(turn)
        commands.append(Forward(off))
    moves, heading = path_to_commands(path, heading, fmap.cell_mm, max_leg_mm)
    commands.extend(moves)
    if stop.face_deg is not None:
        turn, heading = _turn(heading, stop.face_deg)
        commands.extend(turn)
    return Leg(tuple(_cell(c) for c in path), tuple(commands), heading, stop)


def _turn(heading: float, target: float) -> tuple[list[Command], float]:
    """The rotation (if worth one) from `heading` to `target`, and the heading after it."""
    d = normalize_deg(target - heading)
    if abs(d) < MIN_TURN_DEG:
        return [], heading
    return [Rotate(d)], normalize_deg(heading + d)


def partial(command: Command, done: float) -> Command:
    """The part of `command` that was actually executed (`MoveOutcome.done`)."""
    return Rotate(done) if isinstance(command, Rotate) else Forward(done)


def cell_ahead(fmap: FieldMap, pose: Pose, path: Sequence[Cell]) -> Cell | None:
    """The cell the robot was driving into: the next cell of `path` after the one it is in.

    Falls back to the cells ahead along the heading (0.75 to 1.75 cell lengths) when the
    pose is not on a waypoint of the path (mid-way along a long smoothed leg), or when that
    next cell is not navigable: a leg checked on the map's fine layer may cut across cells
    that are not, and marking one of those blocked would change nothing. A navigable cell
    ahead is preferred; else the first one ahead on the grid.
    """
    here = fmap.cell_at_mm(pose.x_mm, pose.y_mm)
    cells = [_cell(c) for c in path]
    if here in cells:
        i = cells.index(here)
        if i + 1 < len(cells):
            step = _first_step_towards(here, cells[i + 1])
            if not fmap.in_bounds(step) or fmap.navigable[step]:
                return step
    h = math.radians(pose.heading_deg)
    ahead_cells: list[Cell] = []
    for k in (0.75, 1.25, 1.75):
        ahead = fmap.cell_at_mm(
            pose.x_mm + k * fmap.cell_mm * math.cos(h), pose.y_mm - k * fmap.cell_mm * math.sin(h)
        )
        if ahead != here and fmap.in_bounds(ahead) and ahead not in ahead_cells:
            ahead_cells.append(ahead)
    for ahead in ahead_cells:
        if fmap.navigable[ahead]:
            return ahead
    return ahead_cells[0] if ahead_cells else None


def _first_step_towards(a: Cell, b: Cell) -> Cell:
    """The neighbour of `a` on the straight way to `b` (smoothed paths jump several cells)."""
    dr, dc = b[0] - a[0], b[1] - a[1]
    n = max(abs(dr), abs(dc))
    if n <= 1:
        return b
    return (a[0] + round(dr / n), a[1] + round(dc / n))


def judge(
    mission: int,
    subfield: str,
    values: Sequence[ViewpointValue],
    *,
    threshold_pct: float,
    sensor_vwc_pct: float | None,
    time_s: float,
    cut_short: str | None = None,
    alarmed: bool = True,
) -> InspectionResult:
    """The verdict: `confirmed` when the mean VWC is under the alarm threshold; else
    `false-alarm` when the sensor had read dry (`alarmed`), `ok` when it had not (an
    operator's check of a healthy subfield); `incomplete` when a frame failed, nothing
    could be measured, or the inspection was cut short (`cut_short` says why)."""
    vwcs = np.asarray([v.vwc_pct for v in values if v.vwc_pct is not None], dtype=float)
    stats: tuple[float | None, float | None, float | None] = (None, None, None)
    if vwcs.size:
        stats = (float(vwcs.mean()), float(vwcs.min()), float(vwcs.max()))
    failed = [v for v in values if v.reason in (NO_FRAME, NOT_REACHED)]
    reason: str | None = None
    if cut_short:
        reason = cut_short
    elif failed:
        reason = f"{len(failed)} of {len(values)} viewpoints: {failed[0].reason}"
    elif not vwcs.size:
        reasons = sorted({v.reason or "no estimate" for v in values}) or ["no viewpoints"]
        reason = "no estimate: " + ", ".join(reasons)
    verdict: Verdict
    if reason is not None:
        verdict = "incomplete"
    elif stats[0] is not None and stats[0] < threshold_pct:
        verdict = "confirmed"
    else:
        verdict = "false-alarm" if alarmed else "ok"
    return InspectionResult(
        mission=mission,
        subfield=subfield,
        verdict=verdict,
        mean_vwc_pct=stats[0],
        min_vwc_pct=stats[1],
        max_vwc_pct=stats[2],
        viewpoints=tuple(values),
        sensor_vwc_pct=sensor_vwc_pct,
        time_s=time_s,
        threshold_pct=threshold_pct,
        reason=reason,
    )


def stops_by_subfield(trip: Trip) -> Mapping[str, tuple[Stop, ...]]:
    """The trip's viewpoint stops grouped by subfield, in visiting order."""
    out: dict[str, list[Stop]] = {}
    for s in trip.stops:
        if s.subfield is not None:
            out.setdefault(s.subfield, []).append(s)
    return {k: tuple(v) for k, v in out.items()}


# ZigBee's largest unfragmented payload (NP on an XBee S2C without encryption).
MAX_REPORT_BYTES = 84


def report_payload(result: InspectionResult) -> bytes:
    """The verdict as one short ASCII line for a radio transmit request (the paper's report).

    `FW1 <mission> <subfield> <verdict> <mean> <min> <max> <sensor>`, numbers in VWC % with one
    decimal, `-` where there is none; e.g. `FW1 3 S2 confirmed 14.2 12.0 16.1 15.3`. At most
    84 bytes (a long subfield id is cut), so it fits one ZigBee frame.
    """

    def num(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}"

    tail = " ".join(
        (
            result.verdict,
            num(result.mean_vwc_pct),
            num(result.min_vwc_pct),
            num(result.max_vwc_pct),
            num(result.sensor_vwc_pct),
        )
    )
    head = f"FW1 {result.mission} "
    room = MAX_REPORT_BYTES - len(head) - len(tail) - 1
    sid = "".join(ch if ch.isprintable() and ch != " " else "_" for ch in result.subfield)
    text = f"{head}{sid.encode('ascii', 'replace').decode()[: max(1, room)]} {tail}"
    return text.encode("ascii", "replace")[:MAX_REPORT_BYTES]
