"""Missions (a robot's trip, its state and times) and their legs: records, rows, queries."""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, get_args

from core.devices import MoveOutcome
from core.grid import Pose
from core.motion import Rotate
from core.protocol import FINAL_MISSION_STATES, MissionState
from core.store.db import Db

MISSION_STATES: tuple[str, ...] = get_args(MissionState)
"""The protocol's mission states, in their order (for messages)."""

_MISSION_COLUMNS = "id, subfields, state, reason, created, started, ended"


@dataclass(frozen=True)
class Mission:
    """A trip of the robot to inspect one or more subfields, as stored."""

    id: int
    subfields: tuple[str, ...]
    state: MissionState
    reason: str | None
    created_s: float
    started_s: float | None
    ended_s: float | None


@dataclass(frozen=True)
class LegRecord:
    """One executed motion command of a mission and where it left the robot."""

    mission: int
    index: int
    op: Literal["rotate", "forward"]
    amount: float
    """Commanded: degrees for rotate (positive left), mm for forward."""
    done: float
    """Executed, same unit as `amount`."""
    completed: bool
    reason: str | None
    pose: Pose | None
    time_s: float


def _mission_from(row: Sequence[Any]) -> Mission:
    return Mission(
        id=row[0],
        subfields=tuple(json.loads(row[1])),
        state=row[2],
        reason=row[3],
        created_s=row[4],
        started_s=row[5],
        ended_s=row[6],
    )


def create_mission(db: Db, subfields: Sequence[str], time: float, state: MissionState) -> int:
    if state not in ("queued", "running"):
        raise ValueError(f"a new mission is queued or running, not {state!r}")
    return db.write(
        "INSERT INTO missions (subfields, state, created, started) VALUES (?,?,?,?)",
        (json.dumps(list(subfields)), state, time, time if state == "running" else None),
    )


def set_mission_state(
    db: Db, mission_id: int, state: MissionState, reason: str | None, time: float
) -> None:
    if state not in MISSION_STATES:
        raise ValueError(f"mission state {state!r}: expected one of {', '.join(MISSION_STATES)}")
    with db.tx() as conn:
        row = conn.execute("SELECT state FROM missions WHERE id = ?", (mission_id,)).fetchone()
        if row is None:
            raise KeyError(f"no mission {mission_id}")
        if row[0] in FINAL_MISSION_STATES and row[0] != state:
            raise ValueError(f"mission {mission_id} is {row[0]} already; it cannot be {state}")
        conn.execute(
            "UPDATE missions SET state = ?, reason = coalesce(?, reason),"
            " started = CASE WHEN ? = 'running' THEN coalesce(started, ?) ELSE started END,"
            " ended = CASE WHEN ? IN ('done', 'aborted', 'failed', 'interrupted')"
            " THEN coalesce(ended, ?) ELSE ended END"
            " WHERE id = ?",
            (state, reason, state, time, state, time, mission_id),
        )


def set_mission_subfields(db: Db, mission_id: int, subfields: Sequence[str]) -> None:
    with db.tx() as conn:
        row = conn.execute("SELECT state FROM missions WHERE id = ?", (mission_id,)).fetchone()
        if row is None:
            raise KeyError(f"no mission {mission_id}")
        if row[0] in FINAL_MISSION_STATES:
            raise ValueError(f"mission {mission_id} is {row[0]} already; its subfields are final")
        conn.execute(
            "UPDATE missions SET subfields = ? WHERE id = ?",
            (json.dumps(list(subfields)), mission_id),
        )


def add_leg(
    db: Db, mission: int, index: int, outcome: MoveOutcome, pose: Pose | None, time: float
) -> int:
    command = outcome.command
    if isinstance(command, Rotate):
        op, amount = "rotate", float(command.deg)
    else:
        op, amount = "forward", float(command.mm)
    return db.write(
        "INSERT INTO legs (mission, idx, op, amount, done, completed, reason,"
        " x_mm, y_mm, heading_deg, time) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
        (
            mission,
            int(index),
            op,
            amount,
            float(outcome.done),
            int(bool(outcome.completed)),
            outcome.reason,
            None if pose is None else float(pose.x_mm),
            None if pose is None else float(pose.y_mm),
            None if pose is None else float(pose.heading_deg),
            float(time),
        ),
    )


def mark_interrupted(db: Db, time: float) -> list[int]:
    with db.tx() as conn:
        ids = [
            int(r[0])
            for r in conn.execute(
                "SELECT id FROM missions WHERE state IN ('queued', 'running') ORDER BY id"
            )
        ]
        conn.execute(
            "UPDATE missions SET state = 'interrupted', ended = ?,"
            " reason = coalesce(reason, 'fieldwatch stopped while the mission was ' || state)"
            " WHERE state IN ('queued', 'running')",
            (time,),
        )
    return ids


def mission(db: Db, mission_id: int) -> Mission:
    row = db.query(
        f"SELECT {_MISSION_COLUMNS} FROM missions WHERE id = ?", (mission_id,)
    ).fetchone()
    if row is None:
        raise KeyError(f"no mission {mission_id}")
    return _mission_from(row)


def missions(
    db: Db, since: float | None = None, states: Iterable[str] | None = None
) -> list[Mission]:
    sql = f"SELECT {_MISSION_COLUMNS} FROM missions"
    clauses: list[str] = []
    params: list[Any] = []
    if since is not None:
        clauses.append("created >= ?")
        params.append(float(since))
    if states is not None:
        wanted = list(states)
        clauses.append(f"state IN ({', '.join('?' * len(wanted)) or 'NULL'})")
        params.extend(wanted)
    if clauses:
        sql += " WHERE " + " AND ".join(clauses)
    return [_mission_from(r) for r in db.query(sql + " ORDER BY id", params)]


def legs(db: Db, mission: int) -> list[LegRecord]:
    cur = db.query(
        "SELECT mission, idx, op, amount, done, completed, reason, x_mm, y_mm, heading_deg,"
        " time FROM legs WHERE mission = ? ORDER BY idx",
        (mission,),
    )
    return [
        LegRecord(
            mission=r[0],
            index=r[1],
            op=r[2],
            amount=r[3],
            done=r[4],
            completed=bool(r[5]),
            reason=r[6],
            pose=None if r[7] is None else Pose(r[7], r[8], r[9]),
            time_s=r[10],
        )
        for r in cur
    ]
