"""Missions as pure functions: viewpoints, trip order, legs and verdicts, checked independently."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_engine_fixtures import DOCK, bfs_moves, dock_pose, make_field

from core.errors import PlanError
from core.grid import Pose
from core.mission import (
    MIN_TURN_DEG,
    NO_FRAME,
    ON_CENTRE_MM,
    Stop,
    ViewpointValue,
    cell_ahead,
    choose_viewpoints,
    face_heading,
    judge,
    plan_leg,
    plan_trip,
)
from core.motion import Forward, Rotate, normalize_deg, replay


def _min_pairwise(cells) -> float:
    pts = np.asarray(cells, float)
    return min(float(np.hypot(*(a - b))) for a, b in itertools.combinations(pts, 2))


def test_viewpoints_are_spread_along_the_border() -> None:
    fmap = make_field()
    for sub in fmap.subfields:
        chosen = choose_viewpoints(sub, 3)
        assert len(chosen) == 3 and len(set(chosen)) == 3
        assert set(chosen) <= set(sub.viewpoints)
        # Farthest-point sampling is within a factor 2 of the best possible spread.
        best = max(_min_pairwise(c) for c in itertools.combinations(sub.viewpoints, 3))
        assert _min_pairwise(chosen) >= best / 2
        assert choose_viewpoints(sub, 3) == chosen  # deterministic
    s1 = fmap.subfield("S1")
    assert len(choose_viewpoints(s1, 1)) == 1
    assert len(choose_viewpoints(s1, 10_000)) == len(set(s1.viewpoints))
    assert choose_viewpoints(s1, 0) == ()
    allowed = np.zeros_like(fmap.navigable)
    allowed[15:17, :] = True  # only the cross corridor below S1
    picked = choose_viewpoints(s1, 3, allowed=allowed)
    assert picked and all(r in (15, 16) for r, _ in picked)


def test_face_heading_points_at_the_nearest_soil() -> None:
    fmap = make_field()
    s1 = fmap.subfield("S1")
    # Below S1 (row 15) the soil is straight up: heading 90 (y grows downwards).
    assert face_heading(fmap, s1, (15, 10)) == pytest.approx(90.0)
    # Right of S1 (col 19) the soil is to the left: 180.
    assert face_heading(fmap, s1, (8, 19)) == pytest.approx(180.0)
    # Above-left corner of S1: diagonal down-right.
    assert face_heading(fmap, s1, (2, 2)) == pytest.approx(-45.0)
    for vp in s1.viewpoints:
        h = math.radians(face_heading(fmap, s1, vp))
        ahead = (round(vp[0] - math.sin(h)), round(vp[1] + math.cos(h)))
        assert fmap.soil[ahead] == 1, (vp, ahead)


def _trip_moves(nav, start, cells) -> int:
    total, here = 0, start
    for c in cells:
        d = bfs_moves(nav, here)[c]
        assert d >= 0
        total += int(d)
        here = c
    return total


def test_quick_trip_is_shortest_over_every_order_and_viewpoint() -> None:
    fmap = make_field()
    nav = fmap.navigable
    start = (2, 38)  # top-right corner of the ring
    trip = plan_trip(fmap, start, ["S3", "S1", "S4"], per_subfield=1)
    assert trip.stops[-1].cell == DOCK and trip.stops[-1].subfield is None
    assert sorted(s.subfield for s in trip.stops[:-1]) == ["S1", "S3", "S4"]
    got = _trip_moves(nav, start, [s.cell for s in trip.stops])
    # Brute force with the independent BFS: every order, every viewpoint choice.
    dist_from = {}

    def d(a, b):
        if a not in dist_from:
            dist_from[a] = bfs_moves(nav, a)
        return int(dist_from[a][b])

    best = math.inf
    vps = {sid: fmap.subfield(sid).viewpoints for sid in ("S1", "S3", "S4")}
    for order in itertools.permutations(vps):
        # Per order, the best viewpoint choice by dynamic programming over the chain.
        cost = {v: d(start, v) for v in vps[order[0]]}
        for sid in order[1:]:
            cost = {v: min(c + d(u, v) for u, c in cost.items()) for v in vps[sid]}
        best = min(best, min(c + d(v, DOCK) for v, c in cost.items()))
    assert got == best


def test_full_trip_visits_three_viewpoints_per_subfield_then_docks() -> None:
    fmap = make_field()
    trip = plan_trip(fmap, DOCK, ["S2", "S1"])
    by = {}
    for s in trip.stops[:-1]:
        by.setdefault(s.subfield, []).append(s.cell)
    assert set(by) == {"S1", "S2"}
    for sid, cells in by.items():
        assert len(cells) == 3
        assert set(cells) == set(choose_viewpoints(fmap.subfield(sid), 3))
    # Each subfield's viewpoints are visited together, not interleaved.
    order = [s.subfield for s in trip.stops[:-1]]
    assert order == sorted(order, key=order.index)
    assert trip.stops[-1].cell == DOCK


def test_unreachable_subfield_is_reported_not_planned() -> None:
    fmap = make_field()
    grid = fmap.navigable.copy()
    for v in fmap.subfield("S2").viewpoints:
        grid[v] = False
    trip = plan_trip(fmap, DOCK, ["S2", "S3"], navigable=grid)
    assert trip.unreachable == ("S2",)
    assert {s.subfield for s in trip.stops} == {"S3", None}


def test_dock_unreachable_is_a_plan_error() -> None:
    fmap = make_field()
    grid = fmap.navigable.copy()
    grid[29:, 17:23] = False
    grid[DOCK] = True
    with pytest.raises(PlanError, match="dock"):
        plan_trip(fmap, (2, 2), ["S1"], navigable=grid)


def _end_pose(fmap, pose, leg) -> Pose:
    return replay(pose, list(leg.commands))


def test_leg_replays_to_the_stop_facing_the_soil() -> None:
    fmap = make_field()
    s4 = fmap.subfield("S4")
    for vp in choose_viewpoints(s4, 3):
        stop = Stop(vp, "S4", face_heading(fmap, s4, vp))
        start = dock_pose(fmap)
        leg = plan_leg(fmap, start, stop, smooth=False)
        end = _end_pose(fmap, start, leg)
        x, y = fmap.cell_center_mm(vp)
        assert math.hypot(end.x_mm - x, end.y_mm - y) < 1e-6
        assert abs(normalize_deg(end.heading_deg - stop.face_deg)) < 0.5
        assert leg.final_heading_deg == pytest.approx(end.heading_deg)
        # Path: valid steps on navigable cells, as short as the independent search says.
        assert leg.path[0] == DOCK and leg.path[-1] == vp
        assert all(fmap.navigable[c] for c in leg.path)
        assert len(leg.path) - 1 == bfs_moves(fmap.navigable, DOCK)[vp]


def test_smoothed_leg_never_crosses_soil() -> None:
    fmap = make_field()
    stop = Stop((2, 2))
    start = dock_pose(fmap)
    leg = plan_leg(fmap, start, stop, smooth=True)
    pose = start
    for cmd in leg.commands:
        nxt = replay(pose, [cmd])
        for t in np.linspace(0, 1, 50):
            x = pose.x_mm + t * (nxt.x_mm - pose.x_mm)
            y = pose.y_mm + t * (nxt.y_mm - pose.y_mm)
            assert fmap.navigable[fmap.cell_at_mm(x, y)], (x, y)
        pose = nxt
    assert fmap.cell_at_mm(pose.x_mm, pose.y_mm) == (2, 2)


def test_leg_from_an_off_centre_pose_first_drives_to_the_centre() -> None:
    fmap = make_field()
    x, y = fmap.cell_center_mm(DOCK)
    start = Pose(x + 18.0, y - 12.0, 30.0)
    stop = Stop((16, 19))
    leg = plan_leg(fmap, start, stop)
    end = replay(start, list(leg.commands))
    cx, cy = fmap.cell_center_mm((16, 19))
    assert math.hypot(end.x_mm - cx, end.y_mm - cy) < 1e-6
    assert isinstance(leg.commands[0], Rotate)


def test_leg_to_a_blocked_cell_is_a_plan_error() -> None:
    fmap = make_field()
    grid = fmap.navigable.copy()
    grid[16, 19] = False
    with pytest.raises(PlanError):
        plan_leg(fmap, dock_pose(fmap), Stop((16, 19)), navigable=grid)


def test_cell_ahead_follows_the_path() -> None:
    fmap = make_field()
    x, y = fmap.cell_center_mm(DOCK)
    path = [DOCK, (29, 19), (28, 19)]
    assert cell_ahead(fmap, Pose(x, y, 90.0), path) == (29, 19)
    # A smoothed path jumping several cells: the first step on the way.
    assert cell_ahead(fmap, Pose(x, y, 90.0), [DOCK, (20, 19)]) == (29, 19)
    # Off the path: one cell along the heading.
    assert cell_ahead(fmap, Pose(x, y, 0.0), [(0, 0)]) == (30, 20)


def _vv(cell, vwc, reason=None) -> ViewpointValue:
    return ViewpointValue(cell, vwc, None if vwc is None else 105.0, 0.9, True, reason)


def test_verdicts() -> None:
    dry = [_vv((1, 1), 12.0), _vv((1, 2), 14.0), _vv((1, 3), 16.0)]
    r = judge(3, "S2", dry, threshold_pct=20.0, sensor_vwc_pct=15.3, time_s=10.0)
    assert r.verdict == "confirmed" and r.reason is None
    assert (r.mean_vwc_pct, r.min_vwc_pct, r.max_vwc_pct) == pytest.approx((14.0, 12.0, 16.0))
    assert r.sensor_vwc_pct == 15.3 and r.mission == 3 and r.subfield == "S2"
    wet = [_vv((1, 1), 12.0), _vv((1, 2), 30.0), _vv((1, 3), 33.0)]
    assert judge(3, "S2", wet, threshold_pct=20.0, sensor_vwc_pct=15.0, time_s=1).verdict == (
        "false-alarm"
    )
    # Exactly at the threshold is not under it.
    at = [_vv((1, 1), 20.0)]
    assert judge(1, "S1", at, threshold_pct=20.0, sensor_vwc_pct=None, time_s=1).verdict == (
        "false-alarm"
    )
    failed = [_vv((1, 1), 12.0), _vv((1, 2), None, NO_FRAME)]
    r = judge(1, "S1", failed, threshold_pct=20.0, sensor_vwc_pct=None, time_s=1)
    assert r.verdict == "incomplete" and "no frame" in (r.reason or "")
    assert r.mean_vwc_pct == pytest.approx(12.0)
    unusable = [_vv((1, 1), None, "too little soil"), _vv((1, 2), 25.0)]
    r = judge(1, "S1", unusable, threshold_pct=20.0, sensor_vwc_pct=None, time_s=1)
    assert r.verdict == "false-alarm"  # one unusable frame is skipped, not a failure
    nothing = [_vv((1, 1), None, "too little soil")]
    r = judge(1, "S1", nothing, threshold_pct=20.0, sensor_vwc_pct=None, time_s=1)
    assert r.verdict == "incomplete" and "too little soil" in (r.reason or "")
    r = judge(
        1, "S1", dry, threshold_pct=20.0, sensor_vwc_pct=None, time_s=1, cut_short="low battery"
    )
    assert r.verdict == "incomplete" and r.reason == "low battery"


def test_report_payload_is_one_short_parseable_line() -> None:
    from core.mission import MAX_REPORT_BYTES, report_payload

    r = judge(
        3,
        "S2",
        [_vv((1, 1), 12.0), _vv((1, 2), 16.1), _vv((1, 3), 14.5)],
        threshold_pct=20.0,
        sensor_vwc_pct=15.3,
        time_s=1,
    )
    assert report_payload(r) == b"FW1 3 S2 confirmed 14.2 12.0 16.1 15.3"
    empty = judge(4, "S5", [], threshold_pct=20.0, sensor_vwc_pct=None, time_s=1)
    assert report_payload(empty) == b"FW1 4 S5 incomplete - - - -"
    long_id = judge(
        5, "Ä" * 200, [_vv((1, 1), 30.0)], threshold_pct=20.0, sensor_vwc_pct=1.0, time_s=1
    )
    payload = report_payload(long_id)
    assert len(payload) <= MAX_REPORT_BYTES and payload.isascii()
    assert payload.split()[-5:] == [b"false-alarm", b"30.0", b"30.0", b"30.0", b"1.0"]


FIELD = make_field()
FREE = [tuple(map(int, c)) for c in np.argwhere(FIELD.navigable)]


@settings(max_examples=40)
@given(
    start=st.sampled_from(FREE),
    goal=st.sampled_from(FREE),
    heading=st.floats(-179.9, 180.0),
    dx=st.floats(-20.0, 20.0),
    dy=st.floats(-20.0, 20.0),
    face=st.one_of(st.none(), st.floats(-179.9, 180.0)),
)
def test_any_leg_replays_onto_its_stop_over_the_path_only(start, goal, heading, dx, dy, face):
    x, y = FIELD.cell_center_mm(start)
    pose = Pose(x + dx, y + dy, heading)
    leg = plan_leg(FIELD, pose, Stop(goal, None, face), max_leg_mm=500.0)
    end = replay(pose, list(leg.commands))
    gx, gy = FIELD.cell_center_mm(goal)
    # An offset within ON_CENTRE_MM is not worth a move: it is carried to the goal unchanged.
    off = math.hypot(dx, dy)
    carried = (dx, dy) if off <= ON_CENTRE_MM else (0.0, 0.0)
    # A turn under MIN_TURN_DEG towards the centre is skipped: off x sin(0.5 deg) at most.
    slack = off * math.sin(math.radians(MIN_TURN_DEG)) if off > ON_CENTRE_MM else 0.0
    assert math.hypot(end.x_mm - gx - carried[0], end.y_mm - gy - carried[1]) <= slack + 1e-6
    if face is not None:
        assert abs(normalize_deg(end.heading_deg - face)) < 0.5
    # Every straight move stays on navigable cells (sampled densely along it).
    here = pose
    for cmd in leg.commands:
        nxt = replay(here, [cmd])
        for t in np.linspace(0.0, 1.0, 12):
            px = here.x_mm + t * (nxt.x_mm - here.x_mm) - carried[0]
            py = here.y_mm + t * (nxt.y_mm - here.y_mm) - carried[1]
            assert FIELD.navigable[FIELD.cell_at_mm(px, py)], (cmd, px, py)
        if isinstance(cmd, Forward):
            assert 0 < cmd.mm <= 500.0 + 1e-9
        here = nxt
