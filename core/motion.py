"""Robot motion primitives: the commands a path turns into, and pose arithmetic.

Headings are degrees from +x (increasing column), positive turning left as seen from
above, normalised to (-180, 180]. On screen y grows downwards, so a heading h moves
the robot by (cos h, -sin h).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from core.grid import Cell, Pose


@dataclass(frozen=True)
class Rotate:
    """Spin in place; positive turns left (counter-clockwise seen from above)."""

    deg: float


@dataclass(frozen=True)
class Forward:
    """Drive straight ahead; negative drives backwards."""

    mm: float


Command = Rotate | Forward


def normalize_deg(deg: float) -> float:
    """An angle folded into (-180, 180]."""
    a = math.fmod(deg, 360.0)
    if a <= -180.0:
        a += 360.0
    elif a > 180.0:
        a -= 360.0
    return a


def apply(pose: Pose, command: Command) -> Pose:
    """The pose after executing one command exactly."""
    if isinstance(command, Rotate):
        return Pose(pose.x_mm, pose.y_mm, normalize_deg(pose.heading_deg + command.deg))
    h = math.radians(pose.heading_deg)
    return Pose(
        pose.x_mm + command.mm * math.cos(h),
        pose.y_mm - command.mm * math.sin(h),
        pose.heading_deg,
    )


def replay(pose: Pose, commands: Sequence[Command]) -> Pose:
    """The pose after executing a sequence of commands exactly."""
    for command in commands:
        pose = apply(pose, command)
    return pose


# Turns and legs this small are rounding noise, never worth a command.
_EPS_DEG = 1e-9
_EPS_MM = 1e-9


def heading_of(dr: float, dc: float) -> float:
    """Heading (degrees) of a step of dr rows and dc columns; rows grow downwards."""
    h = normalize_deg(math.degrees(math.atan2(-dr, dc)))
    # Grid directions come out as whole degrees (or 45s); keep them exact for output.
    r = round(h)
    return float(r) if abs(h - r) < 1e-9 else h


def path_to_commands(
    path: Sequence[Cell],
    start_heading_deg: float,
    cell_mm: float,
    max_leg_mm: float | None = None,
) -> tuple[list[Command], float]:
    """Rotate/Forward commands driving `path` cell centre to cell centre, and the final heading.

    Consecutive cells may be any distance apart (smoothed waypoints). Collinear legs are
    merged, turns of zero are dropped, and a leg longer than `max_leg_mm` is cut into
    equal parts no longer than it, so the pose can be checked between them. Rotations
    are signed, in (-180, 180], positive turning left (counter-clockwise seen from above).
    """
    if cell_mm <= 0:
        raise ValueError(f"cell_mm must be positive, not {cell_mm}")
    if max_leg_mm is not None and max_leg_mm <= 0:
        raise ValueError(f"max_leg_mm must be positive, not {max_leg_mm}")
    heading = normalize_deg(float(start_heading_deg))
    legs: list[tuple[int, int, float]] = []  # (dr, dc) direction, length in cells
    for (r0, c0), (r1, c1) in itertools.pairwise(path):
        dr, dc = int(r1) - int(r0), int(c1) - int(c0)
        if dr == 0 and dc == 0:
            continue
        length = math.hypot(dr, dc)
        if legs:
            pr, pc, plen = legs[-1]
            # Same direction exactly: cross product zero and pointing the same way.
            if pr * dc - pc * dr == 0 and pr * dr + pc * dc > 0:
                legs[-1] = (pr, pc, plen + length)
                continue
        legs.append((dr, dc, length))
    commands: list[Command] = []
    for dr, dc, length in legs:
        target = heading_of(dr, dc)
        turn = normalize_deg(target - heading)
        if abs(turn) > _EPS_DEG:
            commands.append(Rotate(turn))
        heading = target
        mm = length * cell_mm
        if mm <= _EPS_MM:
            continue
        parts = 1 if max_leg_mm is None else max(1, math.ceil(mm / max_leg_mm - 1e-9))
        commands.extend(Forward(mm / parts) for _ in range(parts))
    return commands, heading


def command_to_dict(command: Command) -> dict[str, Any]:
    """The JSON form of a command: {"op": "rotate", "deg": x} or {"op": "forward", "mm": x}.

    The one form: the control protocol, `plan --json` and `robot --json` all write this."""
    if isinstance(command, Rotate):
        return {"op": "rotate", "deg": float(command.deg)}
    return {"op": "forward", "mm": float(command.mm)}


def command_from_dict(data: dict[str, Any]) -> Command:
    """The command of its JSON form; ValueError for anything else."""
    op = data.get("op") if isinstance(data, dict) else None
    if op == "rotate" and isinstance(data.get("deg"), int | float):
        return Rotate(float(data["deg"]))
    if op == "forward" and isinstance(data.get("mm"), int | float):
        return Forward(float(data["mm"]))
    raise ValueError(f"not a motion command: {data!r}")
