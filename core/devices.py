"""The small interfaces hardware implements for the engine: robot link, sensor feed, camera.

Everything here is async so the engine (one asyncio loop) never blocks; hardware
adapters run their blocking serial I/O in threads of their own.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from core.grid import Pose
from core.motion import Command
from core.sensors import SensorSample


@dataclass(frozen=True)
class MoveOutcome:
    """What became of one motion command."""

    command: Command
    done: float
    """How much of it was executed: mm for Forward, degrees for Rotate (signed)."""
    completed: bool
    """True when the whole command ran; False when stopped, aborted or stalled."""
    reason: str | None = None
    """Why it did not complete: `abort`, `estop`, `stall`, `timeout`, ..."""


class RobotLink(Protocol):
    """A robot that executes motion commands, acknowledged, with deadlines."""

    async def move(self, command: Command) -> MoveOutcome:
        """Execute one command; returns when it completed or was stopped.

        Raises `core.errors.DeviceError` when the link fails (no acknowledgement
        after a retry), after having sent a stop.
        """
        ...

    async def stop(self) -> None:
        """Stop now; an ongoing `move` returns with completed=False, reason `abort`."""
        ...

    async def estop(self) -> None:
        """Stop now, ahead of anything queued, and refuse moves until `reset`."""
        ...

    async def reset(self) -> None:
        """Clear an e-stop."""
        ...

    async def ping(self) -> bool:
        """True when the robot answers."""
        ...

    async def battery_v(self) -> float | None:
        """Battery voltage when the protocol can tell, else None."""
        ...

    @property
    def pose(self) -> Pose:
        """Dead-reckoned pose from what was executed."""
        ...


class SensorFeed(Protocol):
    """A stream of decoded sensor samples."""

    def samples(self) -> AsyncIterator[SensorSample]: ...


class Camera(Protocol):
    """A camera that gives one BGR frame on request."""

    async def grab(self, timeout_s: float) -> np.ndarray:
        """One BGR uint8 frame; raises `core.errors.DeviceError` when none comes in time."""
        ...
