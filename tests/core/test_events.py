"""Event and snapshot shapes against the field lists of docs/control-protocol.md.

The expected names below are copied from the document, not from the code: a renamed or
missing field fails here. The messages come from a real engine run (fakes for the devices).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from test_engine import at_dock, make_rig
from test_engine_fixtures import wait_for

from core.events import (
    FaultEvent,
    LinkEvent,
    MissionEvent,
    StateEvent,
    command_message,
)
from core.motion import Forward, Rotate

ISO = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z$")

# --- from docs/control-protocol.md -----------------------------------------------------------
SNAPSHOT = {"type", "time", "subfields", "robot", "missions", "auto_dispatch", "links", "map"}
SUBFIELD = {
    "id",
    "vwc_pct",
    "sensor_v",
    "state",
    "age_s",
    "history",
    "alarm",
    "cooldown_until",
    "last_inspection",
}
LAST_INSPECTION = {"verdict", "mean_vwc_pct", "time"}
SUBFIELD_STATES = {"ok", "dry", "stale", "fault", "unknown"}
ROBOT = {"state", "pose", "cell", "battery_v", "mission", "leg", "command"}
POSE = {"x_mm", "y_mm", "heading_deg"}
ROBOT_STATES = {"idle", "driving", "inspecting", "returning", "estopped", "fault"}
ROBOT_MISSION = {"id", "subfields", "leg", "legs", "path", "driven", "viewpoints"}
MISSION_ENTRY = {"id", "subfields", "state"}
MISSION_STATES = {"queued", "running", "done", "aborted", "failed", "interrupted"}
LINKS = {"sensors", "robot"}
MAP = {"rows", "cols", "cell_mm", "field_mm", "navigable", "soil", "subfields", "dock"}
MAP_SUBFIELD = {"id", "centroid", "viewpoints", "sensor"}
EVENT = {"type", "kind", "time"}
EVENTS = {
    "reading": {"subfield", "node", "vwc_pct", "sensor_v", "state"},
    "alarm": {"subfield", "state", "vwc_pct"},
    "mission": {"id", "state", "subfields", "path", "leg", "legs", "command", "reason"},
    "robot": {"state", "pose", "cell", "battery_v"},
    "inspection": {
        "mission",
        "subfield",
        "verdict",
        "mean_vwc_pct",
        "min_vwc_pct",
        "max_vwc_pct",
        "viewpoints",
        "sensor_vwc_pct",
    },
    "link": {"link", "state"},
    "fault": {"source", "message"},
    "state": {"auto_dispatch"},
}
INSPECTION_VIEWPOINT = {"cell", "vwc_pct", "mean_gray"}
MISSION_EVENT_STATES = {"queued", "started", "leg", "finished", "aborted", "failed", "interrupted"}
VERDICTS = {"confirmed", "false-alarm", "incomplete"}
ALARM_STATES = {"dry", "ok", "stale", "fault"}
# ----------------------------------------------------------------------------------------------


def _has(obj: dict[str, Any], names: set[str], where: str) -> None:
    missing = names - set(obj)
    assert not missing, f"{where}: missing {sorted(missing)}"


def _cell(v: Any) -> bool:
    return isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) for x in v)


def _check_snapshot(snap: dict[str, Any]) -> None:
    json.dumps(snap, allow_nan=False)
    _has(snap, SNAPSHOT, "snapshot")
    assert snap["type"] == "snapshot" and ISO.match(snap["time"])
    for s in snap["subfields"]:
        _has(s, SUBFIELD, "snapshot.subfields[]")
        assert s["state"] in SUBFIELD_STATES
        if s["state"] not in ("ok", "dry"):
            assert s["vwc_pct"] is None and s["sensor_v"] is None
        assert s["alarm"] is (s["state"] == "dry")
        for t, v in s["history"]:
            assert ISO.match(t) and isinstance(v, float)
        if s["last_inspection"] is not None:
            _has(s["last_inspection"], LAST_INSPECTION, "last_inspection")
            assert s["last_inspection"]["verdict"] in VERDICTS
        assert s["cooldown_until"] is None or ISO.match(s["cooldown_until"])
    r = snap["robot"]
    _has(r, ROBOT, "snapshot.robot")
    assert r["state"] in ROBOT_STATES
    _has(r["pose"], POSE, "robot.pose")
    assert _cell(r["cell"])
    if r["mission"] is not None:
        _has(r["mission"], ROBOT_MISSION, "robot.mission")
        assert all(_cell(c) for c in r["mission"]["path"] + r["mission"]["driven"])
    if r["command"] is not None:
        assert r["command"]["op"] in ("rotate", "forward")
    for m in snap["missions"]:
        _has(m, MISSION_ENTRY, "missions[]")
        assert m["state"] in MISSION_STATES
    _has(snap["links"], LINKS, "links")
    mp = snap["map"]
    _has(mp, MAP, "map")
    assert len(mp["navigable"]) == mp["rows"] and all(len(x) == mp["cols"] for x in mp["navigable"])
    assert all(set(x) <= {"0", "1"} for x in mp["navigable"])
    assert len(mp["soil"]) == mp["rows"]
    for s in mp["subfields"]:
        _has(s, MAP_SUBFIELD, "map.subfields[]")
        assert _cell(s["sensor"])
    assert _cell(mp["dock"])


def _check_event(e: dict[str, Any]) -> None:
    json.dumps(e, allow_nan=False)
    _has(e, EVENT, "event")
    assert e["type"] == "event" and ISO.match(e["time"])
    kind = e["kind"]
    if kind not in EVENTS:
        return  # additional kinds are allowed
    _has(e, EVENTS[kind], f"{kind} event")
    if kind == "mission":
        assert e["state"] in MISSION_EVENT_STATES
        if e["state"] == "leg":
            assert e["command"]["op"] in ("rotate", "forward")
            assert isinstance(e["leg"], int) and isinstance(e["legs"], int)
            assert all(_cell(c) for c in e["path"])
    elif kind == "inspection":
        assert e["verdict"] in VERDICTS
        for v in e["viewpoints"]:
            _has(v, INSPECTION_VIEWPOINT, "inspection.viewpoints[]")
            assert _cell(v["cell"])
    elif kind == "alarm":
        assert e["state"] in ALARM_STATES
    elif kind == "robot":
        assert e["state"] in ROBOT_STATES
        _has(e["pose"], POSE, "robot.pose")
        assert _cell(e["cell"])
    elif kind == "link":
        assert e["link"] in ("sensors", "robot") and e["state"] in ("up", "down")
    elif kind == "state":
        assert isinstance(e["auto_dispatch"], bool)
    elif kind == "reading":
        assert e["state"] in SUBFIELD_STATES


async def test_snapshot_and_every_event_of_a_mission_match_the_protocol(tmp_path: Path) -> None:
    rig = await make_rig(tmp_path)
    _check_snapshot(rig.engine.snapshot_message())
    for sid in rig.specs:
        rig.push(sid, 30.0)
    rig.push("S3", 12.0, n=3)
    await wait_for(lambda: rig.engine.robot_state == "driving", rig.clock)
    mid = rig.engine.snapshot_message()
    _check_snapshot(mid)
    assert mid["robot"]["mission"] is not None and mid["robot"]["mission"]["subfields"] == ["S3"]
    assert mid["missions"][0]["state"] == "running"
    await wait_for(lambda: bool(rig.kinds("inspection")) and at_dock(rig), rig.clock)
    rig.engine.set_auto_dispatch(False)
    await rig.engine.handle({"cmd": "inspect", "subfield": "S1"})
    await rig.clock.sleep(1.0)
    await rig.engine.handle({"cmd": "abort"})
    await rig.clock.sleep(1.0)
    end = rig.engine.snapshot_message()
    _check_snapshot(end)
    s3 = next(s for s in end["subfields"] if s["id"] == "S3")
    assert s3["last_inspection"]["verdict"] == "confirmed"
    kinds = {e["kind"] for e in rig.events}
    assert {"reading", "alarm", "mission", "robot", "inspection", "state"} <= kinds
    for e in rig.events:
        _check_event(e)
    states = {e["state"] for e in rig.kinds("mission")}
    assert {"queued", "started", "leg", "finished", "aborted"} <= states


def test_small_events_serialise_to_the_documented_shapes() -> None:
    t = 1_765_663_205.25  # 2025-12-13T22:00:05.250Z
    e = LinkEvent(t, "robot", "down").to_message()
    assert e == {
        "type": "event",
        "kind": "link",
        "time": "2025-12-13T22:00:05.250Z",
        "link": "robot",
        "state": "down",
    }
    f = FaultEvent(t, "robot", "no acknowledgement").to_message()
    assert f["source"] == "robot" and f["message"] == "no acknowledgement"
    assert StateEvent(t, False).to_message()["auto_dispatch"] is False
    m = MissionEvent(t, 3, "leg", ("S2",), ((1, 2), (1, 3)), 2, 7, Forward(250.0)).to_message()
    assert m["command"] == {"op": "forward", "mm": 250.0}
    assert m["path"] == [[1, 2], [1, 3]] and m["leg"] == 2 and m["legs"] == 7
    assert m["reason"] is None
    for msg in (e, f, m):
        _check_event(msg)
    assert command_message(Rotate(-90.0)) == {"op": "rotate", "deg": -90.0}
    assert command_message(None) is None
