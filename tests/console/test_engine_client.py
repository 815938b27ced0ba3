"""InProcessClient: the console's view of an in-process engine, as a socket client would see it."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))

from test_engine import at_dock, make_rig
from test_engine_fixtures import wait_for

from console.client import EngineClient
from console.engine_client import InProcessClient


async def test_snapshot_then_events_then_commands(tmp_path: Path) -> None:
    rig = await make_rig(tmp_path)
    client: EngineClient = InProcessClient(rig.engine)
    snap = await client.connect()
    reference = rig.engine.subscribe()  # taken at the same instant: sees the same events
    assert snap["type"] == "snapshot"
    assert [s["id"] for s in snap["subfields"]] == ["S1", "S2", "S3", "S4"]
    got: list[dict] = []

    async def read() -> None:
        async for e in client.events():
            got.append(e)

    reader = asyncio.create_task(read())
    reply = await client.command({"id": 7, "cmd": "inspect", "subfield": "S2", "quick": True})
    assert reply["type"] == "reply" and reply["id"] == 7 and reply["ok"] is True
    bad = await client.command({"id": 8, "cmd": "inspect", "subfield": "S9"})
    assert bad == {"type": "reply", "id": 8, "ok": False, "error": "unknown subfield S9"}
    not_json = await client.command({"id": 9, "cmd": "inspect", "subfields": {"S1"}})
    assert not_json["ok"] is False and not_json["id"] == 9
    await wait_for(lambda: at_dock(rig) and any(e["kind"] == "inspection" for e in got), rig.clock)
    # What the client got is exactly what the engine published, in the same order.
    engine_side = [reference.get_nowait() for _ in range(len(got))]
    assert got == engine_side
    # Everything is plain JSON (what a socket could carry), and is the client's own copy.
    for e in got:
        assert json.loads(json.dumps(e)) == e
    got[0]["kind"] = "tampered"
    assert rig.events[0]["kind"] != "tampered"
    await client.close()
    await asyncio.wait_for(reader, 1.0)  # events() ends on close
    # Closing the client never stops the engine or the robot.
    assert rig.engine.robot_state == "idle"
    ok = await rig.engine.handle({"id": 1, "cmd": "ping"})
    assert ok["ok"]
    await rig.engine.stop()


async def test_a_client_that_does_not_read_is_dropped_not_waited_for() -> None:
    rig = await make_rig(None)
    client = InProcessClient(rig.engine, maxsize=3)
    await client.connect()
    for k in range(10):
        rig.push("S1", 30.0 + k)
    await rig.clock.sleep(0.5)
    events = [e async for e in client.events()]
    assert events == []  # dropped: its backlog was discarded and the stream ended
    assert len(rig.kinds("reading")) == 10  # the engine carried on
    snap = await client.connect()  # it may come back with a fresh snapshot
    s1 = next(s for s in snap["subfields"] if s["id"] == "S1")
    assert s1["vwc_pct"] == 39.0
    await rig.engine.stop()


async def test_a_reset_sent_before_an_estop_cannot_clear_it(tmp_path: Path) -> None:
    rig = await make_rig(tmp_path)
    client = InProcessClient(rig.engine)
    await client.connect()
    assert (await client.command({"id": 1, "cmd": "estop"}))["ok"]
    # Reset is sent, then e-stop; the reset's task gets to run only after the e-stop did.
    reset = client.command({"id": 2, "cmd": "reset"})
    assert (await client.command({"id": 3, "cmd": "estop"}))["ok"]
    reply = await asyncio.wait_for(reset, 5.0)
    assert not reply["ok"] and "e-stop" in reply["error"], reply
    assert rig.engine.robot_state == "estopped" and rig.robot.estopped
    await client.close()
