"""The simulated world is the paper's field as laid out: the robot rounds the vertices where
the path meets the tape and inspects the subfield farthest from the dock, end to end (the
twins on real ptys, the real drivers, engine and store)."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
from waiting import first

from console.compose import build_simulated
from console.engine_client import InProcessClient
from core.planner import plan

pytestmark = pytest.mark.timeout(120)
WAIT_S = 60.0


async def test_the_farthest_subfield_is_inspected_round_the_vertices(tmp_path: Path) -> None:
    system = build_simulated(40.0, tmp_path, settings={"auto_dispatch": False})
    world = system.world
    assert world is not None
    fmap = world.field_map
    line = world.truth.centre_line_mm.tolist()
    assert line == [[1000, 0], [2000, 800], [1000, 1600], [0, 800]]  # the edge midpoints
    assert fmap.dock is not None and fmap.pinch_points == ()
    routes = {sid: plan(fmap, fmap.dock, sid, start_heading_deg=90.0) for sid in world.subfields}
    farthest = max(routes, key=lambda sid: routes[sid].length_mm)
    route = routes[farthest]
    # The way there passes a vertex where the path meets the tape (left or right corner).
    assert any(c[1] <= 2 or c[1] >= fmap.shape[1] - 3 for c in route.grid_path), route.grid_path
    world.set_moisture(farthest, 12.0)
    poses = []

    async def follow() -> None:
        while True:
            p = world.firebird.true_pose
            poses.append((p.x_mm, p.y_mm))
            await asyncio.sleep(0.005)

    await system.start()
    follower = asyncio.create_task(follow())
    try:
        client = InProcessClient(system.engine)
        await client.connect()
        reply = await client.command(
            {"id": 1, "cmd": "inspect", "subfield": farthest, "quick": True}
        )
        assert reply["ok"] is True, reply
        result = await first(client.events(), lambda e: e["kind"] == "inspection")
        done = await first(
            client.events(),
            lambda e: e["kind"] == "mission" and e.get("state") in ("finished", "aborted"),
        )
    finally:
        follower.cancel()
        await system.close()
    assert result["subfield"] == farthest and result["verdict"] == "confirmed"
    assert result["mean_vwc_pct"] == pytest.approx(world.subfield_mean(farthest), abs=4.0)
    assert done["state"] == "finished", done
    # The robot really went round: its true centre came within a cell of the viewpoint it
    # was sent to, past a side vertex, and stayed on the path or the tape all the way (its
    # turns are whole encoder pulses of 4.09 deg, so on a long leg it drifts tens of mm off
    # the planned line; the planned route's footprint is checked in test_world).
    x, y = fmap.cell_center_mm(route.goal)
    track = np.array(poses)
    assert np.hypot(track[:, 0] - x, track[:, 1] - y).min() <= fmap.cell_mm
    assert min(track[:, 0].min(), 2000.0 - track[:, 0].max()) < 150.0  # at a side vertex
    truth = world.truth
    clear = truth.clearance_mm(track[::5], overhang_mm=truth.tape_mm)
    assert clear.min() > 0.0
