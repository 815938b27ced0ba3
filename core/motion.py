"""Robot motion primitives: the commands a path turns into, and pose arithmetic.

Headings are degrees from +x (increasing column), positive turning left as seen from
above, normalised to (-180, 180]. On screen y grows downwards, so a heading h moves
the robot by (cos h, -sin h).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from core.grid import Pose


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


def replay(pose: Pose, commands: list[Command]) -> Pose:
    """The pose after executing a sequence of commands exactly."""
    for command in commands:
        pose = apply(pose, command)
    return pose
