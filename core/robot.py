"""The robot's description: geometry, protocol and the calibrated speeds that time its moves."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Protocol = Literal["keypad", "position"]


@dataclass(frozen=True)
class RobotSpec:
    """A Firebird V (or similar differential-drive robot) as configured."""

    protocol: Protocol = "position"
    diameter_mm: float = 160.0
    speed_mm_s: float = 200.0
    """Calibrated forward speed (keypad protocol times its moves from it; top ~240 mm/s)."""
    spin_deg_s: float = 90.0
    """Calibrated spin-in-place rate."""
    mm_per_pulse: float = 5.338
    deg_per_pulse: float = 4.09
    ack_timeout_s: float = 0.5
    """How long to wait for an echo / OK before stopping and retrying once."""
    deadline_margin: float = 1.5
    """A move's deadline is its expected duration times this, plus `ack_timeout_s`."""
    heartbeat_s: float = 5.0
    max_leg_mm: float = 500.0
    """Long straight legs are split so the pose can be checked between them."""
    low_battery_v: float = 10.5
    baudrate: int = 9600
