"""The Firebird V wire formats: keypad bytes, position-protocol lines, and the stop frame of each.

Specified in docs/robot.md; the driver (hardware/firebird.py) and the stop's own path
(hardware/firebird_stop.py) build and read their bytes here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from core.errors import InputError
from core.motion import Command, Forward, Rotate

KEY_FORWARD, KEY_BACK, KEY_LEFT, KEY_RIGHT, KEY_STOP = b"8", b"2", b"4", b"6", b"5"
KEY_BUZZ_ON, KEY_BUZZ_OFF = b"7", b"9"
MOVE_KEYS = "8246"

MAX_MM = 10_000.0
MAX_DEG = 3_600.0
"""The largest single amounts the position protocol accepts."""

POSITION_STOP = b"\nS\n"
"""The leading newline ends whatever a stray byte began, so noise cannot turn it into `xS`."""


def stop_frame(protocol: str) -> bytes:
    """The bytes that stop the robot in `protocol` (keypad: the stop key; position: `S`)."""
    return KEY_STOP if protocol == "keypad" else POSITION_STOP


@dataclass(frozen=True)
class DoneReport:
    """A parsed `DONE <op> <amount> [reason]` line."""

    op: str
    amount: float
    reason: str | None = None

    @property
    def signed(self) -> float:
        return -self.amount if self.op in ("B", "R") else self.amount

    def command(self) -> Command:
        """What the robot executed, as a command with the signed amount."""
        return Forward(self.signed) if self.op in ("F", "B") else Rotate(self.signed)


def parse_done(line: str) -> DoneReport | None:
    """`DONE F 250.9` -> DoneReport('F', 250.9); None for anything else."""
    parts = line.split()
    if len(parts) not in (3, 4) or parts[0] != "DONE" or parts[1] not in ("F", "B", "L", "R"):
        return None
    try:
        amount = float(parts[2])
    except ValueError:
        return None
    if not math.isfinite(amount) or amount < 0:
        return None
    return DoneReport(parts[1], amount, parts[3].lower() if len(parts) == 4 else None)


def format_position(cmd: Command) -> str:
    """The position-protocol line for a command, without the newline: `F 250`, `R 90.5`."""
    if isinstance(cmd, Forward):
        op, amount = ("F" if cmd.mm >= 0 else "B"), abs(cmd.mm)
        limit = MAX_MM
    else:
        op, amount = ("L" if cmd.deg >= 0 else "R"), abs(cmd.deg)
        limit = MAX_DEG
    if not math.isfinite(amount) or amount > limit:
        raise InputError(f"move of {amount:g} is out of range (at most {limit:g} per command)")
    text = f"{amount:.1f}".rstrip("0").rstrip(".")
    return f"{op} {text}"


def key_for(cmd: Command) -> bytes:
    """The keypad byte that starts `cmd` (its sign picks the direction)."""
    if isinstance(cmd, Forward):
        return KEY_FORWARD if cmd.mm > 0 else KEY_BACK
    return KEY_LEFT if cmd.deg > 0 else KEY_RIGHT
