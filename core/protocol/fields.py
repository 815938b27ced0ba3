"""Each field of a protocol message to and from JSON: decoding reads a malformed optional field
as absent, and raises MessageError for one the message cannot do without (`need`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from core.clock import iso_utc, parse_iso
from core.errors import InputError
from core.grid import Cell, Pose
from core.motion import Command, command_from_dict, command_to_dict
from core.protocol.states import Message, MessageError

# --- writing: each part's JSON form -------------------------------------------------------------


def command_json(command: Command | None) -> Message | None:
    return None if command is None else command_to_dict(command)


def pose_json(pose: Pose | None) -> Message | None:
    if pose is None:
        return None
    return {
        "x_mm": round(float(pose.x_mm), 2),
        "y_mm": round(float(pose.y_mm), 2),
        "heading_deg": round(float(pose.heading_deg), 2),
    }


def cells_json(cells: Sequence[Cell]) -> list[list[int]]:
    return [[int(r), int(c)] for r, c in cells]


def cell_json(cell: Cell | None) -> list[int] | None:
    return None if cell is None else [int(cell[0]), int(cell[1])]


def rounded(v: float | None, nd: int = 2) -> float | None:
    return None if v is None else round(float(v), nd)


def iso_or_none(t: float | None) -> str | None:
    return None if t is None else iso_utc(t)


def event_json(kind: str, time_s: float, **fields: Any) -> Message:
    return {"type": "event", "kind": kind, "time": iso_utc(time_s), **fields}


# --- reading the parts back: a malformed optional field reads as absent -------------------------


def parse_time(value: Any) -> float | None:
    """Epoch seconds of a protocol time (no zone means UTC), None when absent or malformed."""
    if not isinstance(value, str):
        return None
    try:
        return parse_iso(value)
    except InputError:
        return None


def read_num(value: Any) -> float | None:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None


def read_int(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def read_str(value: Any) -> str | None:
    return value if isinstance(value, str) else None


def read_cell(value: Any) -> Cell | None:
    if isinstance(value, list | tuple) and len(value) == 2:
        r, c = read_int(value[0]), read_int(value[1])
        if r is not None and c is not None:
            return (r, c)
    return None


def read_cells(value: Any) -> tuple[Cell, ...]:
    if not isinstance(value, list | tuple):
        return ()
    return tuple(c for c in map(read_cell, value) if c is not None)


def read_names(value: Any) -> tuple[str, ...]:
    if not isinstance(value, list | tuple):
        return ()
    return tuple(v for v in value if isinstance(v, str))


def read_pose(value: Any) -> Pose | None:
    if not isinstance(value, dict):
        return None
    x, y, h = (
        read_num(value.get("x_mm")),
        read_num(value.get("y_mm")),
        read_num(value.get("heading_deg")),
    )
    return None if x is None or y is None or h is None else Pose(x, y, h)


def read_command(value: Any) -> Command | None:
    try:
        return command_from_dict(value)
    except ValueError:
        return None


def one_of(value: Any, allowed: frozenset[str]) -> Any:
    return value if isinstance(value, str) and value in allowed else None


def need(m: Mapping[str, Any], key: str, read: Callable[[Any], Any], what: str) -> Any:
    """A field the message cannot do without: MessageError when absent or malformed."""
    value = read(m.get(key))
    if value is None:
        raise MessageError(f"{key}: {m.get(key)!r} is not {what}")
    return value


def need_time(m: Mapping[str, Any]) -> float:
    return need(m, "time", parse_time, "an ISO 8601 time")  # type: ignore[no-any-return]


def need_state(m: Mapping[str, Any], allowed: frozenset[str]) -> Any:
    return need(m, "state", lambda v: one_of(v, allowed), f"one of {sorted(allowed)}")


def mapping(m: Any) -> Mapping[str, Any]:
    if not isinstance(m, dict):
        raise MessageError(f"not a JSON object: {m!r}")
    return m


def read_list(value: Any) -> list[Any]:
    return value if isinstance(value, list) else []
