"""The simulated study field: its map against the scene's truth, its moisture, and every device
through the project's real drivers over the world's pseudo-terminals."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

from core.aerial import build_field_map
from core.calibration import default_profile
from core.clock import ManualClock
from core.config import Config
from core.grid import Pose
from core.moisture import estimate
from core.motion import Forward, Rotate
from core.sensors import convert
from hardware.firebird import FirebirdDriver
from hardware.sensor_feed import XBeeSensorFeed
from hardware.serialport import SerialLink
from hardware.sim.world import RASTER_MM, Patch, SimWorld, pin_volts_for_vwc

pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module")
def still_world() -> Iterator[SimWorld]:
    """A world on virtual time that is never started: geometry and moisture only."""
    world = SimWorld(clock=ManualClock(), seed=3, initial_vwc_pct=30.0, dry_pct_per_h=1.0)
    yield world
    world.stop()


# -- the field ---------------------------------------------------------------------------------


def test_map_matches_the_paper_field(still_world: SimWorld) -> None:
    fmap = still_world.field_map
    truth = still_world.truth
    assert fmap.field_mm == (2000.0, 1600.0)
    assert [s.id for s in fmap.subfields] == ["S1", "S2", "S3", "S4", "S5"]
    # Every navigable cell centre lies on the true path (the pipeline never invents path).
    centres = np.array([fmap.cell_center_mm(tuple(c)) for c in np.argwhere(fmap.navigable)])
    assert truth.centre_line_distance_mm(centres).max() < truth.path_mm / 2
    # The dock is on the path, and the robot starts there.
    assert fmap.dock is not None and fmap.navigable[fmap.dock]
    dx, dy = fmap.cell_center_mm(fmap.dock)
    dock = still_world.dock_pose
    assert math.hypot(dx - dock.x_mm, dy - dock.y_mm) < fmap.cell_mm
    # One sensor per subfield, buried in that subfield's own soil (by the scene's truth).
    labels = truth.soil_labels(RASTER_MM)
    order = dict(zip(truth.subfield_ids, range(1, 6), strict=True))
    for sid, (x, y) in still_world.sensor_mm.items():
        assert labels[int(y // RASTER_MM), int(x // RASTER_MM)] == order[sid]
        r, c = fmap.sensors[sid]
        assert fmap.soil is not None and fmap.soil[r, c] == order[sid]


def test_blocked_where_the_map_says_soil(still_world: SimWorld) -> None:
    fmap = still_world.field_map
    assert fmap.soil is not None
    for r, c in np.argwhere(fmap.navigable):
        assert not still_world.blocked(*fmap.cell_center_mm((int(r), int(c))))
    for r, c in np.argwhere(fmap.soil > 0)[::7]:
        assert still_world.blocked(*fmap.cell_center_mm((int(r), int(c))))
    assert still_world.blocked(-10.0, 800.0) and still_world.blocked(1000.0, 1610.0)


# -- moisture ----------------------------------------------------------------------------------


def test_moisture_varies_smoothly_inside_each_subfield(still_world: SimWorld) -> None:
    raster = still_world.moisture_raster()
    labels = still_world.truth.soil_labels(RASTER_MM)
    for k, sid in enumerate(still_world.subfields, start=1):
        inside = labels == k
        values = raster[inside]
        # The level is the subfield's mean; the variation around it is real but bounded.
        assert values.mean() == pytest.approx(still_world.level(sid), abs=0.05)
        assert 1.5 < values.std() < 5.0
    # Smooth: neighbouring 10 mm pixels of the same subfield differ by far less than the spread.
    same = (labels[:, 1:] == labels[:, :-1]) & (labels[:, 1:] > 0)
    steps = np.abs(np.diff(raster, axis=1))[same]
    assert np.percentile(steps, 99) < 0.5
    # The sensor sees its own spot, which is not its subfield's mean: one sensor can mislead.
    off = [abs(still_world.sensor_vwc(s) - still_world.level(s)) for s in still_world.subfields]
    assert max(off) > 0.5
    assert still_world.moisture_at(1000.0, 1545.0) is None  # the dock is on the path


def test_drying_rain_irrigation_and_set() -> None:
    clock = ManualClock()
    world = SimWorld(clock=clock, initial_vwc_pct=30.0, dry_pct_per_h=2.0, floor_pct=5.0)
    clock.advance(3 * 3600)
    assert world.level("S1") == pytest.approx(24.0)
    assert world.subfield_mean("S1") == pytest.approx(24.0, abs=0.05)
    world.rain(5.0)
    assert [world.level(s) for s in world.subfields] == pytest.approx([29.0] * 5)
    world.irrigate("S2", 10.0)
    assert world.level("S2") == pytest.approx(39.0)
    world.set_moisture("S3", 12.0)
    world.set_drying(0.0, "S3")
    clock.advance(24 * 3600)
    assert world.level("S3") == pytest.approx(12.0)
    assert world.level("S1") == pytest.approx(5.0)  # dried down to the floor, no lower
    with pytest.raises(KeyError):
        world.set_moisture("S9", 10.0)


def test_dry_spot_makes_the_sensor_read_dry_while_the_subfield_is_wet() -> None:
    world = SimWorld(clock=ManualClock(), initial_vwc_pct=34.0, dry_pct_per_h=0.0)
    before = world.subfield_mean("S4")
    world.dry_spot_at_sensor("S4", delta_pct=-20.0, radius_mm=60.0)
    assert world.sensor_vwc("S4") < 20.0
    assert world.subfield_mean("S4") > before - 2.5
    world.clear_patches()
    world.add_patch(Patch(*world.sensor_mm["S4"], 100.0, +10.0))
    assert world.sensor_vwc("S4") > 34.0


def test_pin_volts_invert_the_sensor_conversion() -> None:
    spec = Config.simulated().sensors[0]
    for vwc in (0.0, 12.5, 20.0, 37.0, 50.0):
        pin = pin_volts_for_vwc(vwc, spec)
        # The spec's two-point line, written out: dry_v at 0 %, wet_v at wet_pct.
        sensor_v = spec.dry_v + (spec.wet_v - spec.dry_v) * vwc / spec.wet_pct
        assert pin == pytest.approx(sensor_v / spec.divider)


# -- devices over the ptys ---------------------------------------------------------------------


def _samples(feed: XBeeSensorFeed, n: int, timeout_s: float = 10.0) -> list:
    out, end = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        s = feed.get(timeout_s=0.5)
        if s is not None:
            out.append(s)
    return out


def test_sensors_sample_the_field_at_their_positions() -> None:
    config = Config.simulated()
    specs = {s.node: s for s in config.sensors}
    with SimWorld(speed=20.0, sample_interval_s=2.0, sensor_noise_pct=0.0, seed=1) as world:
        world.set_moisture("S2", 15.0)
        world.fail_sensor("S5")
        feed = XBeeSensorFeed(world.xbee_port, "api1", clock=time.monotonic).start()
        try:
            got = _samples(feed, 15)
        finally:
            feed.close()
    assert len(got) == 15
    seen = {}
    for s in got:
        spec = specs[s.node]
        seen[spec.subfield] = convert(s, spec)
    assert set(seen) == {"S1", "S2", "S3", "S4", "S5"}
    for sid, reading in seen.items():
        if sid == "S5":
            assert reading.state == "fault" and reading.vwc_pct is None
            continue
        # 10-bit counts of 1.2 V behind a 5/1.2 divider: ~0.1 VWC point per count.
        assert reading.vwc_pct == pytest.approx(world.sensor_vwc(sid), abs=0.25)
    assert seen["S2"].vwc_pct is not None and seen["S2"].vwc_pct < 20.0


ACK_WALL_S = 1.0
"""The robot's acknowledgement timeout in wall seconds: the configured 0.5 s of world time
is 50 ms of wall time at speed 10, less than a loaded machine may take to schedule the
twin's thread."""


def _driver(world: SimWorld) -> FirebirdDriver:
    spec = replace(world.config.robot.spec, ack_timeout_s=ACK_WALL_S * world.speed)
    link = SerialLink(world.robot_port, spec.baudrate, timeout_s=0.05)
    return FirebirdDriver(
        link,
        spec,
        clock=world.clock.now,
        start_pose=world.dock_pose,
        time_scale=world.speed,
    )


def test_robot_drives_the_path_and_stalls_at_the_soil() -> None:
    with SimWorld(speed=10.0) as world:
        driver = _driver(world)
        try:
            # From the dock, facing up the field: straight ahead is the central subfield.
            out = driver.move(Forward(400.0))
            stop_at = world.firebird.true_pose
            # Back onto the path and round the bottom vertex towards the right: free path.
            back = driver.move(Forward(-(world.dock_pose.y_mm - stop_at.y_mm)))
            turn = driver.move(Rotate(-90.0 + 26.57))
            run = driver.move(Forward(150.0))
        finally:
            driver.close()
    assert not out.completed and out.done < 400.0
    fmap = world.field_map
    assert fmap.soil is not None
    r, c = fmap.cell_at_mm(stop_at.x_mm, stop_at.y_mm)
    assert fmap.soil[r, c] == 0
    ahead = fmap.cell_at_mm(stop_at.x_mm, stop_at.y_mm - fmap.cell_mm / 2)
    assert fmap.soil[ahead] > 0  # it stopped because the soil began, not before
    assert back.completed and turn.completed and run.completed


def test_robot_camera_sees_the_local_moisture() -> None:
    world = SimWorld(clock=ManualClock(), initial_vwc_pct=30.0, dry_pct_per_h=0.0, seed=2)
    profile = default_profile()
    fmap = world.field_map
    s3 = fmap.subfield("S3")
    # A viewpoint of S3 with the robot facing the soil, at two moisture levels.
    vp = s3.viewpoints[len(s3.viewpoints) // 2]
    x, y = fmap.cell_center_mm(vp)
    sr, sc = np.asarray(s3.cells).mean(axis=0)
    heading = math.degrees(math.atan2(-(sr - vp[0]), sc - vp[1]))
    pose = Pose(x, y, heading)
    world.firebird._pose = pose  # the twin is not running: place it by hand
    for level in (12.0, 36.0):
        world.set_moisture("S3", level)
        truth = world.view_vwc(pose)
        assert truth is not None
        est = estimate(world.robot_camera.grab(1.0), profile)
        assert est.vwc_pct == pytest.approx(truth, abs=2.5)
    # Facing along the path, away from any soil: the frame shows no soil to measure.
    world.firebird._pose = Pose(1000.0, 1450.0, -90.0)
    assert world.view_vwc() is None
    assert estimate(world.robot_camera.grab(1.0), profile).vwc_pct is None


def test_aerial_camera_shows_the_robot_where_it_really_is() -> None:
    world = SimWorld(clock=ManualClock(), seed=4)
    params = world.config.field.params
    for pose in (Pose(1000.0, 1450.0, 90.0), Pose(560.0, 1030.0, 145.0)):
        world.firebird._pose = pose
        seen = build_field_map(world.aerial_camera.grab(1.0), params).robot
        assert seen is not None
        assert math.hypot(seen.x_mm - pose.x_mm, seen.y_mm - pose.y_mm) < 15.0
        assert abs((seen.heading_deg - pose.heading_deg + 180) % 360 - 180) < 4.0


async def test_world_runs_on_the_shared_scaled_clock() -> None:
    with SimWorld(speed=40.0) as world:
        t0, s0 = world.clock.now(), world.firebird.sim_s
        await asyncio.sleep(0.25)
        dt_world = world.clock.now() - t0
        dt_twin = world.firebird.sim_s - s0
    assert dt_world == pytest.approx(10.0, rel=0.5)
    assert dt_twin == pytest.approx(dt_world, rel=0.2)


@pytest.mark.parametrize("mode", ["api2", "text"])
def test_coordinator_speaks_the_configured_mode(mode: str) -> None:
    import dataclasses

    base = Config.simulated()
    config = dataclasses.replace(base, network=dataclasses.replace(base.network, mode=mode))
    specs = {s.node: s for s in config.sensors}
    with SimWorld(speed=20.0, sample_interval_s=2.0, sensor_noise_pct=0.0, config=config) as world:
        feed = XBeeSensorFeed(world.xbee_port, mode, clock=time.monotonic).start()
        try:
            got = _samples(feed, 5)
        finally:
            feed.close()
    assert len(got) == 5
    for s in got:
        spec = specs[s.node]  # text lines name it as configured, API frames by address
        reading = convert(s, spec)
        assert reading.vwc_pct == pytest.approx(world.sensor_vwc(spec.subfield), abs=0.25)


# -- the paper's literal geometry ----------------------------------------------------------------


def test_the_world_is_the_paper_field_as_laid_out_and_one_loop(still_world: SimWorld) -> None:
    import networkx as nx

    from core.planner import plan

    truth, fmap = still_world.truth, still_world.field_map
    # The rhombus joins the edge midpoints: the path meets the tape at every vertex.
    assert truth.centre_line_mm.tolist() == [[1000, 0], [2000, 800], [1000, 1600], [0, 800]]
    assert fmap.pinch_points == ()
    # One connected loop of cells (an independent graph of the planner's moves).
    g = nx.Graph()
    free = {(int(r), int(c)) for r, c in np.argwhere(fmap.navigable)}
    for r, c in free:
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            n = (r + dr, c + dc)
            if n in free and (not (dr and dc) or {(r + dr, c), (r, c + dc)} <= free):
                g.add_edge((r, c), n)
    assert nx.number_connected_components(g) == 1 and len(g) == len(free)
    assert nx.cycle_basis(g)
    # From the dock to every subfield; the smoothed route keeps the robot's disc on the
    # true path and tape (the footprint may overhang the tape, never the soil).
    assert fmap.dock is not None
    dock = np.array([still_world.dock_pose.x_mm, still_world.dock_pose.y_mm])
    for sid in still_world.subfields:
        route = plan(fmap, fmap.dock, sid, start_heading_deg=90.0, smooth=True)
        pts = []
        for a, b in zip(route.path, route.path[1:], strict=False):
            pa, pb = np.array(fmap.cell_center_mm(a)), np.array(fmap.cell_center_mm(b))
            n = max(2, int(np.linalg.norm(pb - pa)) + 1)
            pts.append(pa + np.linspace(0.0, 1.0, n)[:, None] * (pb - pa))
        if pts:
            pts_mm = np.vstack(pts)
            # Leaving the dock is the dock's own business (test below): beyond its footprint.
            pts_mm = pts_mm[np.linalg.norm(pts_mm - dock, axis=1) > truth.robot_mm]
            clear = truth.clearance_mm(pts_mm, overhang_mm=truth.tape_mm)
            assert len(clear) == 0 or clear.min() >= truth.robot_mm / 2 - 2.5, (sid, clear)


def test_the_robot_docks_on_the_path_with_its_whole_footprint(still_world: SimWorld) -> None:
    truth, dock = still_world.truth, still_world.dock_pose
    clear = truth.clearance_mm(np.array([[dock.x_mm, dock.y_mm]]), overhang_mm=truth.tape_mm)
    assert clear[0] >= truth.robot_mm / 2


# -- the moisture field's own dry patches (issue 12) ----------------------------------------------


def test_natural_dry_patches_the_sensor_misses_dry_and_even_out() -> None:
    clock = ManualClock()
    plain = SimWorld(clock=clock, seed=5, initial_vwc_pct=30.0, dry_pct_per_h=0.0)
    world = SimWorld(
        clock=clock,
        seed=5,
        initial_vwc_pct=30.0,
        dry_pct_per_h=0.0,
        patches_per_subfield=2,
        patch_depth_pct=8.0,
        patch_dry_pct_per_h=1.0,
    )
    patches = world.natural_patches
    assert len(patches) == 2 * len(world.subfields)
    # Clear of every sensor: each reads within a tenth or two of what it would without them.
    for sid in world.subfields:
        assert world.sensor_vwc(sid) == pytest.approx(plain.sensor_vwc(sid), abs=0.25)
    # ... yet the soil at each patch's centre is drier by its depth (the rest of the pattern
    # is the same: the patches have their own random numbers).
    for p in patches:
        assert -8.0 <= p.delta_pct <= -4.0
        here = world.moisture_at(p.x_mm, p.y_mm)
        there = plain.moisture_at(p.x_mm, p.y_mm)
        assert here is not None and there is not None
        assert there - here >= -p.delta_pct - 0.5
    # They dry faster than the soil around them, then water evens them out again.
    clock.advance(5 * 3600.0)
    deeper = world.natural_patches
    assert [d.delta_pct for d in deeper] == pytest.approx([p.delta_pct - 5.0 for p in patches])
    world.irrigate("S1", 0.0)
    s1 = [k for k, p in enumerate(patches) if world._label_at(p.x_mm, p.y_mm) == 1]
    after = world.natural_patches
    assert [after[k].delta_pct for k in s1] == pytest.approx([patches[k].delta_pct for k in s1])


def test_truth_per_cell_is_the_raster_averaged_over_each_soil_cell(still_world: SimWorld) -> None:
    fmap = still_world.field_map
    truth = still_world.truth_per_cell(fmap)
    raster = still_world.moisture_raster()
    assert truth.shape == fmap.shape
    assert fmap.soil is not None
    assert np.isnan(truth[fmap.soil == 0]).all()
    k = int(fmap.cell_mm // RASTER_MM)
    checked = 0
    for r, c in np.argwhere(np.isfinite(truth))[::13]:
        block = raster[r * k : (r + 1) * k, c * k : (c + 1) * k]
        assert truth[r, c] == pytest.approx(float(np.nanmean(block)), abs=1e-4)
        checked += 1
    assert checked > 40 and np.isfinite(truth[fmap.soil > 0]).mean() > 0.95
