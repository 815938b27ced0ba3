"""Protocol commands: replies well formed, malformed input answered `ok: false`, never raised."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from test_engine import at_dock, make_rig
from test_engine_fixtures import make_field, wait_for

from core.engine import Engine, EngineSettings

MALFORMED: list[tuple[Any, str]] = [
    ("inspect S1", "JSON object"),
    ([{"cmd": "abort"}], "JSON object"),
    ({"id": 1}, '"cmd"'),
    ({"id": 2, "cmd": 7}, '"cmd"'),
    ({"id": 3, "cmd": "launch"}, "unknown command"),
    ({"id": 4, "cmd": "inspect"}, "inspect needs"),
    ({"id": 5, "cmd": "inspect", "subfield": "S9"}, "unknown subfield S9"),
    ({"id": 6, "cmd": "inspect", "subfields": "S1"}, "list"),
    ({"id": 7, "cmd": "inspect", "subfields": []}, "no subfield"),
    ({"id": 8, "cmd": "inspect", "subfields": ["S1", 2]}, "list"),
    ({"id": 9, "cmd": "inspect", "dry": True}, "no subfield is dry"),
    ({"id": 10, "cmd": "inspect", "subfield": "S1", "quick": "yes"}, "quick"),
    ({"id": 11, "cmd": "auto_dispatch"}, '"on"'),
    ({"id": 12, "cmd": "auto_dispatch", "on": "off"}, '"on"'),
    ({"id": 13, "cmd": "history", "limit": -1}, "limit"),
    ({"id": 14, "cmd": "history", "limit": "all"}, "limit"),
    ({"id": 15, "cmd": "refresh_map"}, "no aerial image source"),
]


@pytest.mark.parametrize(("cmd", "error"), MALFORMED)
async def test_malformed_commands_get_ok_false(cmd: Any, error: str) -> None:
    rig = await make_rig(None)
    reply = await rig.engine.handle(cmd)
    assert reply["type"] == "reply" and reply["ok"] is False
    assert error in reply["error"]
    want_id = cmd.get("id") if isinstance(cmd, dict) else None
    assert reply["id"] == want_id
    # The engine is unharmed: a good command still works.
    ok = await rig.engine.handle({"id": "after", "cmd": "ping"})
    assert ok["ok"] and ok["id"] == "after"
    await rig.engine.stop()


async def test_garbage_lines_and_odd_ids() -> None:
    rig = await make_rig(None)
    for line in (b"\xff\xfe", "{not json", "", "null", "42", '"estop"'):
        reply = await rig.engine.handle_line(line)
        assert reply["ok"] is False and reply["id"] is None
    reply = await rig.engine.handle_line('{"id": NaN, "cmd": "ping"}')
    assert reply["ok"] and reply["id"] is None
    reply = await rig.engine.handle({"id": {"nested": 1}, "cmd": "ping"})
    assert reply["ok"] and reply["id"] is None  # an id that cannot be echoed becomes null
    reply = await rig.engine.handle_line('{"id": 3, "cmd": "auto_dispatch", "on": false}')
    assert reply == {"type": "reply", "id": 3, "ok": True, "auto_dispatch": False}
    await rig.clock.sleep(0.1)
    assert rig.kinds("state") and rig.kinds("state")[-1]["auto_dispatch"] is False
    await rig.engine.stop()


async def test_reset_and_map_refresh_while_a_mission_runs_are_refused(tmp_path: Path) -> None:
    rig = await make_rig(tmp_path, map_source=make_field)
    await rig.engine.handle({"cmd": "inspect", "subfield": "S2"})
    await rig.robot.moving.wait()
    reply = await rig.engine.handle({"id": 1, "cmd": "reset"})
    assert not reply["ok"] and "running" in reply["error"]
    reply = await rig.engine.handle({"id": 2, "cmd": "dock"})
    assert not reply["ok"]
    reply = await rig.engine.handle({"id": 3, "cmd": "refresh_map"})
    assert not reply["ok"] and "mission is running" in reply["error"]
    await rig.engine.stop()


async def test_history_lists_the_latest_inspections(tmp_path: Path) -> None:
    rig = await make_rig(tmp_path)
    for sid in ("S1", "S4"):
        await rig.engine.handle({"cmd": "inspect", "subfield": sid, "quick": True})
        await wait_for(lambda: at_dock(rig), rig.clock)
    reply = await rig.engine.handle({"id": 1, "cmd": "history", "limit": 50})
    assert reply["ok"]
    got = [(i["subfield"], i["verdict"]) for i in reply["inspections"]]
    # No sensor read dry: S4's wet soil is a check that came out ok, not a false alarm.
    assert got == [("S1", "confirmed"), ("S4", "ok")]
    assert all(len(i["viewpoints"]) == 1 and "time" in i for i in reply["inspections"])
    one = await rig.engine.handle({"id": 2, "cmd": "history", "limit": 1})
    assert [i["subfield"] for i in one["inspections"]] == ["S4"]
    # A restarted engine on the same database remembers them.
    await rig.engine.stop()
    assert rig.store is not None
    again = Engine(
        rig.fmap, sensors=[], robot=rig.robot, store=rig.store, clock=rig.clock, estimator=len
    )
    await again.start()
    reply = await again.handle({"id": 3, "cmd": "history"})
    assert [(i["subfield"], i["verdict"]) for i in reply["inspections"]] == got
    snap = again.snapshot_message()
    s4 = next(s for s in snap["subfields"] if s["id"] == "S4")
    assert s4["last_inspection"]["verdict"] == "ok"
    await again.stop()


async def test_refresh_map_replaces_the_map_and_tells_clients() -> None:
    fresh = make_field()
    nav = fresh.navigable.copy()
    nav[15:17, 3:10] = False  # a new obstacle in the cross corridor
    fresh = replace(fresh, navigable=nav)
    rig = await make_rig(None, map_source=lambda: fresh)
    assert rig.engine.snapshot_message()["map"]["navigable"][15][3:10] == "1" * 7
    reply = await rig.engine.handle({"id": 1, "cmd": "refresh_map"})
    assert reply["ok"] and reply["subfields"] == 4
    await rig.clock.sleep(0.1)
    ev = rig.kinds("map")
    assert ev and ev[0]["map"]["navigable"][15][3:10] == "0" * 7
    assert rig.engine.snapshot_message()["map"]["navigable"][15][3:10] == "0" * 7
    await rig.engine.stop()


def test_settings_follow_the_configuration() -> None:
    from core.config import CameraConfig, Config, DispatchConfig, MoistureConfig
    from core.sensors import AlarmPolicy

    cfg = replace(
        Config.simulated(),
        dispatch=DispatchConfig(auto=False, cooldown_s=600.0, refall_margin_pct=2.5),
        moisture=MoistureConfig(viewpoints=5),
        camera=CameraConfig(retries=4),
        alarm=AlarmPolicy(threshold_pct=18.0),
    )
    s = EngineSettings.from_config(cfg, tick_s=2.0)
    assert (s.auto_dispatch, s.cooldown_s, s.refall_margin_pct) == (False, 600.0, 2.5)
    assert (s.viewpoints, s.camera_retries, s.alarm.threshold_pct) == (5, 4, 18.0)
    assert s.low_battery_v == cfg.robot.spec.low_battery_v and s.tick_s == 2.0
