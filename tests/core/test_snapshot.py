"""The snapshot built from a live state set by hand: subfields, robot, missions in order, map."""

from __future__ import annotations

from test_engine_fixtures import DOCK, make_seam

from core.engine.snapshot import build_snapshot, map_block
from core.engine.trip import MissionRun
from core.motion import Forward


def test_the_snapshot_shows_the_live_state() -> None:
    seam = make_seam()
    live = seam.live
    now = seam.clock.now()
    live.subs["S1"].tracker.update(12.0, 3.5, now - 30.0)
    live.subs["S1"].cooldown_until = now - 1.0  # ran out: not shown
    live.subs["S2"].cooldown_until = now + 600.0
    done = MissionRun(1, ["S3"], state="done")
    running = MissionRun(2, ["S1", "S4"], state="running", leg=1, legs=3)
    running.leg_paths = [((30, 19), (29, 19)), ((29, 19), (28, 19)), ()]
    running.done_subfields.add("S4")
    waiting = MissionRun(3, ["S2"])
    live.missions.update({1: done, 2: running, 3: waiting})
    live.finished.append(1)
    live.current = running
    live.queue.append(3)
    live.command = Forward(50.0)
    live.battery = 11.5
    live.robot_state = "driving"

    snap = build_snapshot(live, now)

    subs = {s.id: s for s in snap.subfields}
    assert subs["S1"].vwc_pct == 12.0 and subs["S1"].age_s == 30.0
    assert subs["S1"].cooldown_until_s is None and subs["S2"].cooldown_until_s == now + 600.0
    # Queued: still to be visited by the running mission, or waiting; S4 was visited.
    assert {s for s, v in subs.items() if v.queued} == {"S1", "S2"}
    assert [(m.id, m.state) for m in snap.missions] == [(1, "done"), (2, "running"), (3, "queued")]
    robot = snap.robot
    assert robot.state == "driving" and robot.cell == DOCK and robot.battery_v == 11.5
    assert robot.command == Forward(50.0)
    assert robot.mission is not None and robot.mission.id == 2
    assert robot.mission.path == ((30, 19), (29, 19), (28, 19))
    assert robot.mission.leg_path == ((30, 19), (29, 19))
    assert snap.links == {"sensors": "unknown", "robot": "unknown"}
    assert snap.map is live.map_block


def test_the_map_block_names_each_subfields_sensor_cell() -> None:
    seam = make_seam()
    block = map_block(seam.fmap)
    sensors = {s["id"]: s["sensor"] for s in block["subfields"]}
    # make_field puts each sensor in the middle of its quadrant.
    assert sensors == {"S1": [8, 10], "S2": [8, 28], "S3": [22, 10], "S4": [22, 28]}
