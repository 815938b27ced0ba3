"""One mission's trip as the engine runs it: its record, why it stops, dead reckoning."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from core import mission as missions
from core.devices import MoveOutcome
from core.grid import Cell, Pose
from core.motion import Command, apply

MissionKind = Literal["inspect", "dock"]
FINAL_STATES = frozenset({"done", "aborted", "failed", "interrupted"})
"""Mission states a mission never leaves."""


@dataclass
class MissionRun:
    """One mission as the engine runs it (mutable, private to the engine)."""

    id: int
    subfields: list[str]
    kind: MissionKind = "inspect"
    state: str = "queued"
    reason: str | None = None
    quick: set[str] = field(default_factory=set)
    """Subfields asked for in quick mode (one viewpoint)."""
    leg: int = 0
    legs: int = 0
    leg_paths: list[tuple[Cell, ...]] = field(default_factory=list)
    """The planned path of every leg of the trip, replaced when a leg is replanned."""
    viewpoints: tuple[Cell, ...] = ()
    driven: list[Cell] = field(default_factory=list)
    done_subfields: set[str] = field(default_factory=set)

    @property
    def path(self) -> tuple[Cell, ...]:
        """The whole trip's route as planned now."""
        out: list[Cell] = []
        for leg in self.leg_paths:
            out.extend(leg[1:] if out and leg and leg[0] == out[-1] else leg)
        return tuple(out)

    @property
    def leg_path(self) -> tuple[Cell, ...]:
        i = self.leg - 1
        return self.leg_paths[i] if 0 <= i < len(self.leg_paths) else ()


class TripStopped(Exception):
    """The running trip must end now (abort, e-stop, link lost)."""

    def __init__(self, state: str, reason: str) -> None:
        super().__init__(reason)
        self.state = state
        self.reason = reason


def advance(pose: Pose, cmd: Command, outcome: MoveOutcome) -> Pose:
    """Dead reckoning: the pose after what was actually executed of `cmd`."""
    return apply(pose, missions.partial(cmd, outcome.done))


def describe_outcome(outcome: MoveOutcome) -> str:
    """Why a move ended early, for a fault or a mission reason."""
    what = outcome.command
    return f"{type(what).__name__.lower()} stopped early ({outcome.reason or 'no reason'})"
