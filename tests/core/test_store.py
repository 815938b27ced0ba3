"""The store on real SQLite files: WAL, durability settings, round trips, queries, frames."""

from __future__ import annotations

import hashlib
import random
import sqlite3
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from core.clock import iso_utc as to_iso
from core.clock import parse_iso
from core.devices import MoveOutcome
from core.errors import InputError
from core.grid import Pose
from core.motion import Forward, Rotate
from core.paths import DB_NAME
from core.protocol import InspectionResult, ViewpointValue
from core.sensors import AlarmChange, SensorReading
from core.store import (
    Store,
    StoreError,
    StoreSchemaError,
)


def Result(*args: Any, threshold_pct: float | None = 20.0, **kw: Any) -> InspectionResult:
    """An inspection record as the engine hands it over, judged against 20 % by default."""
    if len(args) < 10:
        kw["threshold_pct"] = threshold_pct
    return InspectionResult(*args, **kw)


def reading(
    subfield: str = "S1", t: float = 1000.0, vwc: float | None = 30.0, **kw
) -> SensorReading:
    base = dict(
        subfield=subfield,
        node="0013A20040A1B2C3",
        channel="AD1",
        raw=512,
        pin_v=0.6,
        sensor_v=2.5,
        vwc_pct=vwc,
        state="ok",
        time_s=t,
    )
    base.update(kw)
    return SensorReading(**base)


@pytest.fixture
def store(tmp_path: Path):
    s = Store.open(tmp_path)
    yield s
    s.close()


def raw_conn(path: Path) -> sqlite3.Connection:
    """An independent connection, to check what is really in the file."""
    return sqlite3.connect(str(path))


def test_open_creates_the_file_in_wal_mode_with_full_sync_and_foreign_keys(tmp_path: Path) -> None:
    with Store.open(tmp_path / "data") as s:
        assert s.path == tmp_path / "data" / DB_NAME
        assert s.path.is_file()
        assert s.journal_mode == "wal"
        assert s.synchronous == "FULL"
        s.add_reading(reading())
        # While the writer is open, its log lives beside the database.
        assert (tmp_path / "data" / (DB_NAME + "-wal")).exists()
        with pytest.raises(ValueError, match="FOREIGN KEY"):
            s.add_leg(99, 0, MoveOutcome(Forward(10.0), 10.0, True), None, 1.0)
    # WAL is a property of the file: a fresh, unrelated connection sees it too.
    with raw_conn(tmp_path / "data" / DB_NAME) as c:
        assert c.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert c.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_reading_round_trip_with_nulls_and_nan(store: Store) -> None:
    a = reading("S1", 10.0, 31.25, raw=None, supply_v=3.29, rssi_dbm=-61.0)
    b = reading("S2", 11.0, float("nan"), state="fault", sensor_v=0.05)
    ida = store.add_reading(a)
    idb = store.add_reading(b)
    assert idb == ida + 1
    got = store.readings()
    assert got[0] == a
    assert got[1].vwc_pct is None  # NaN means "no value" and is stored as NULL
    assert got[1].state == "fault"


def test_batch_is_one_transaction_all_or_nothing(store: Store) -> None:
    assert store.add_readings([reading("S1", float(t)) for t in range(100)]) == 100
    bad = [reading("S2", 200.0), reading("S2", 201.0), reading(None, 202.0)]  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="nothing stored"):
        store.add_readings(bad)
    with pytest.raises(ValueError, match="state"):
        store.add_readings([reading("S2", 203.0), reading("S2", 204.0, state="soggy")])
    assert len(store.readings()) == 100
    assert store.readings(subfield="S2") == []
    assert store.add_readings([]) == 0


def test_add_batch_writes_readings_alarms_and_events_in_one_commit(store: Store) -> None:
    statements: list[str] = []
    store._db.conn.set_trace_callback(statements.append)
    change = AlarmChange("S1", "ok", "dry", 5.0, 12.0)
    store.add_batch(
        [reading("S1", float(t)) for t in range(5)], [change], [("alarm", 5.0, {"s": "S1"})]
    )
    store._db.conn.set_trace_callback(None)
    assert [s for s in statements if s.strip().upper() == "COMMIT"] == ["COMMIT"]
    assert len(store.readings()) == 5
    assert store.alarms() == [change]
    assert [e.payload for e in store.events()] == [{"s": "S1"}]


def test_add_batch_is_all_or_nothing(store: Store) -> None:
    not_json = [("alarm", 1.0, {"v": float("nan")})]
    with pytest.raises(ValueError, match="JSON"):
        store.add_batch([reading("S1", 1.0)], [AlarmChange("S1", "ok", "dry", 1.0, 9.0)], not_json)
    with pytest.raises(ValueError, match="nothing stored"):
        store.add_batch([reading("S1", 2.0), reading(None, 3.0)])  # type: ignore[arg-type]
    assert store.readings() == [] and store.alarms() == [] and store.events() == []


def test_since_is_inclusive_and_ordered_by_time(store: Store) -> None:
    times = [5.0, 1.0, 3.0, 3.0, 9.0]
    store.add_readings([reading("S1", t) for t in times])
    assert [r.time_s for r in store.readings()] == sorted(times)
    assert [r.time_s for r in store.readings(since=3.0)] == [3.0, 3.0, 5.0, 9.0]
    assert [r.time_s for r in store.readings(since=9.5)] == []


def test_latest_readings_matches_an_independent_scan(store: Store) -> None:
    rng = random.Random(7)
    batch = [
        reading(f"S{rng.randint(1, 12)}", rng.uniform(0, 1e4), rng.uniform(0, 50))
        for _ in range(3000)
    ]
    store.add_readings(batch)
    expected: dict[str, SensorReading] = {}
    for r in batch:
        if r.subfield not in expected or r.time_s > expected[r.subfield].time_s:
            expected[r.subfield] = r
    got = store.latest_readings()
    assert set(got) == set(expected)
    for sub, r in expected.items():
        assert (got[sub].time_s, got[sub].vwc_pct) == (r.time_s, r.vwc_pct)


def test_latest_readings_on_an_empty_store(store: Store) -> None:
    assert store.latest_readings() == {}


def test_alarms_round_trip(store: Store) -> None:
    changes = [
        AlarmChange("S3", "ok", "dry", 50.0, 17.5),
        AlarmChange("S3", "dry", "ok", 60.0, None),
    ]
    for c in changes:
        store.add_alarm(c)
    assert store.alarms() == changes
    assert [a.time_s for a in store.alarms(since=55.0)] == [60.0]


def test_mission_lifecycle_and_legs(tmp_path: Path) -> None:
    now = [100.0]
    with Store.open(tmp_path, clock=lambda: now[0]) as s:
        m = s.create_mission(["S2", "S4"])
        assert s.mission(m).state == "queued"
        assert s.mission(m).created_s == 100.0
        now[0] = 110.0
        s.set_mission_state(m, "running")
        s.add_leg(m, 0, MoveOutcome(Rotate(-90.0), -90.0, True), Pose(1000, 1550, 0.0), 111.0)
        s.add_leg(
            m, 1, MoveOutcome(Forward(250.0), 120.5, False, "abort"), Pose(1120.5, 1550, 0.0), 112.0
        )
        with pytest.raises(ValueError, match="UNIQUE"):
            s.add_leg(m, 1, MoveOutcome(Forward(1.0), 1.0, True), None, 113.0)
        now[0] = 120.0
        s.set_mission_state(m, "aborted", reason="operator abort")
        got = s.mission(m)
        assert (got.state, got.reason, got.started_s, got.ended_s) == (
            "aborted",
            "operator abort",
            110.0,
            120.0,
        )
        assert got.subfields == ("S2", "S4")
        with pytest.raises(ValueError, match="aborted already"):
            s.set_mission_state(m, "running")
        with pytest.raises(KeyError):
            s.set_mission_state(999, "running")
        with pytest.raises(ValueError, match="mission state"):
            s.set_mission_state(m, "exploded")  # type: ignore[arg-type]
        legs = s.legs(m)
        assert [(g.index, g.op, g.amount, g.done, g.completed, g.reason) for g in legs] == [
            (0, "rotate", -90.0, -90.0, True, None),
            (1, "forward", 250.0, 120.5, False, "abort"),
        ]
        assert legs[1].pose == Pose(1120.5, 1550.0, 0.0)


def test_merged_requests_update_a_queued_missions_subfields(store: Store) -> None:
    m = store.create_mission(["S2"], time=1.0)
    store.set_mission_subfields(m, ["S2", "S5"])
    assert store.mission(m).subfields == ("S2", "S5")
    store.set_mission_state(m, "done", time=2.0)
    with pytest.raises(ValueError, match="final"):
        store.set_mission_subfields(m, ["S1"])
    with pytest.raises(KeyError):
        store.set_mission_subfields(404, ["S1"])
    assert store.mission(m).subfields == ("S2", "S5")


def test_mark_interrupted_only_touches_unfinished_missions(tmp_path: Path) -> None:
    with Store.open(tmp_path, clock=lambda: 5.0) as s:
        queued = s.create_mission(["S1"], time=1.0)
        running = s.create_mission(["S2"], time=2.0)
        s.set_mission_state(running, "running", time=3.0)
        done = s.create_mission(["S3"], time=1.0)
        s.set_mission_state(done, "done", time=4.0)
        assert s.mark_interrupted(time=50.0) == [queued, running]
        assert s.mission(queued).state == "interrupted"
        assert s.mission(running).ended_s == 50.0
        assert "running" in (s.mission(running).reason or "")
        assert s.mission(done).state == "done"
        assert s.mission(done).ended_s == 4.0
        assert s.mark_interrupted() == []
        assert [m.id for m in s.missions(states=["interrupted"])] == [queued, running]


def soil_frame(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8)


def test_inspection_with_frames_saved_losslessly_beside_the_database(store: Store) -> None:
    m = store.create_mission(["S2"], time=1.0)
    frames = [soil_frame(1), None, soil_frame(3)]
    vps = (
        ViewpointValue((10, 4), 14.0, 106.1, 0.93),
        ViewpointValue((11, 4), None, None, None, True, "no frame"),
        ViewpointValue((12, 5), 16.5, 98.0, 0.71, False),
    )
    result = Result(m, "S2", "confirmed", 15.25, 14.0, 16.5, vps, 15.3, 2.0, 20.0)
    i = store.add_inspection(result, frames)
    (got,) = store.inspections()
    assert got.id == i and got.mission == m and got.verdict == "confirmed"
    assert (got.mean_vwc_pct, got.min_vwc_pct, got.max_vwc_pct, got.sensor_vwc_pct) == (
        15.25,
        14.0,
        16.5,
        15.3,
    )
    assert got.threshold_pct == 20.0 and got.reason is None and got.time_s == 2.0
    assert [
        (v.cell, v.vwc_pct, v.mean_gray, v.soil_fraction, v.in_range, v.reason)
        for v in got.viewpoints
    ] == [(v.cell, v.vwc_pct, v.mean_gray, v.soil_fraction, v.in_range, v.reason) for v in vps]
    assert got.viewpoints[1].frame is None
    for k in (0, 2):
        path = got.viewpoints[k].frame
        assert path is not None and path.parent == store.path.parent / "frames"
        assert path.name.startswith(f"m{m:06d}-S2-") and path.name.endswith(f"-v{k + 1}.png")
        back = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(back, frames[k])
    assert sorted(p.name for p in (store.path.parent / "frames").iterdir()) == sorted(
        v.frame.name for v in got.viewpoints if v.frame is not None
    )


def test_a_rejected_inspection_leaves_no_row_and_no_file(store: Store) -> None:
    orphan = Result(
        12345, "S1", "false-alarm", 30.0, 29.0, 31.0, (ViewpointValue((1, 1), 30.0),), 18.0, 1.0
    )
    with pytest.raises(ValueError, match="FOREIGN KEY"):
        store.add_inspection(orphan, [soil_frame(0)])  # no mission 12345
    assert store.inspections() == []
    frames = store.path.parent / "frames"
    assert not frames.exists() or list(frames.iterdir()) == []
    incomplete = Result(
        None, "S1", "incomplete", None, None, None, (ViewpointValue((1, 1), None),), 18.0, 1.0
    )
    with pytest.raises(ValueError, match="frames for"):
        store.add_inspection(incomplete, [None, None])
    with pytest.raises(ValueError, match="verdict"):
        store.add_inspection(Result(None, "S1", "maybe", None, None, None, (), None, 1.0))
    assert store.inspections() == []
    store.add_inspection(incomplete)  # no frames at all is fine
    (got,) = store.inspections()
    assert got.mission is None and got.viewpoints[0].frame is None


def test_the_record_comes_back_as_it_went_in_with_its_id_and_frames(store: Store) -> None:
    """One inspection record from engine to store and back: equal field for field, plus the
    row id and where each frame was saved."""
    m = store.create_mission(["S4"], time=1.0)
    vps = (ViewpointValue((3, 7), 22.0, 101.0, 0.8), ViewpointValue((4, 7), None, reason="x"))
    result = InspectionResult(m, "S4", "incomplete", 22.0, 22.0, 22.0, vps, 18.5, 9.0, 20.0, "y")
    i = store.add_inspection(result, [soil_frame(5), None])
    (got,) = store.inspections()
    frame = store.path.parent / "frames" / got.viewpoints[0].frame.name  # type: ignore[union-attr]
    assert frame.is_file()
    expected = replace(
        result, id=i, viewpoints=(replace(vps[0], frame=frame), replace(vps[1], frame=None))
    )
    assert got == expected


def test_inspections_since_and_limit_keep_the_newest(store: Store) -> None:
    for t in range(10):
        store.add_inspection(
            Result(None, f"S{t % 5 + 1}", "false-alarm", float(t), None, None, (), None, float(t))
        )
    assert [i.time_s for i in store.inspections(limit=3)] == [7.0, 8.0, 9.0]
    assert [i.time_s for i in store.inspections(since=6.0)] == [6.0, 7.0, 8.0, 9.0]
    assert [i.time_s for i in store.inspections(since=2.0, limit=2)] == [8.0, 9.0]
    assert store.inspections(limit=0) == []


def test_events_round_trip_and_reject_non_json(store: Store) -> None:
    payload = {"subfield": "S1", "vwc_pct": 28.4, "path": [[1, 2], [3, 4]], "note": "séché"}
    store.add_event("reading", 3.0, payload)
    store.add_event("fault", 1.0, {"source": "robot", "message": "no acknowledgement"})
    got = store.events()
    assert [(e.kind, e.time_s) for e in got] == [("fault", 1.0), ("reading", 3.0)]
    assert got[1].payload == payload
    assert [e.kind for e in store.events(kind="fault")] == ["fault"]
    assert [e.kind for e in store.events(since=2.0)] == ["reading"]
    with pytest.raises(ValueError, match="JSON"):
        store.add_event("reading", 4.0, {"vwc_pct": float("nan")})
    with pytest.raises(ValueError, match="JSON"):
        store.add_event("reading", 4.0, {"x": object()})
    assert len(store.events()) == 2


def test_a_reader_sees_acknowledged_writes_while_the_writer_is_open(tmp_path: Path) -> None:
    with Store.open(tmp_path) as w:
        w.add_readings([reading("S1", float(t)) for t in range(5)])
        with Store.open(tmp_path, readonly=True) as r:
            assert len(r.readings()) == 5
            w.add_reading(reading("S1", 99.0))
            assert [x.time_s for x in r.readings(since=50.0)] == [99.0]


def test_readonly_never_changes_the_database_file(tmp_path: Path) -> None:
    with Store.open(tmp_path) as w:
        w.add_readings([reading("S1", float(t)) for t in range(50)])
    db = tmp_path / DB_NAME
    before = hashlib.sha256(db.read_bytes()).hexdigest()
    with Store.open(db, readonly=True) as r:
        assert len(r.readings()) == 50
        with pytest.raises(StoreError):
            r.add_reading(reading("S1", 100.0))
    assert hashlib.sha256(db.read_bytes()).hexdigest() == before


def test_readonly_missing_database_is_an_error_and_creates_nothing(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="no such database"):
        Store.open(tmp_path / "nowhere" / DB_NAME, readonly=True)
    assert not (tmp_path / "nowhere").exists()


def test_not_a_database_is_one_clear_error(tmp_path: Path) -> None:
    (tmp_path / DB_NAME).write_bytes(b"this is a text file, not SQLite\n" * 100)
    with pytest.raises(StoreSchemaError, match="not a fieldwatch database"):
        Store.open(tmp_path)
    with pytest.raises(StoreSchemaError, match="not a fieldwatch database"):
        Store.open(tmp_path, readonly=True)


def test_unwritable_location_is_a_store_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(StoreError, match="cannot open"):
        Store.open(blocker / "sub" / DB_NAME)


def test_iso_time_helpers_agree_with_datetime() -> None:
    t = datetime(2026, 12, 13, 22, 0, 5, 250000, tzinfo=UTC).timestamp()
    assert to_iso(t) == "2026-12-13T22:00:05.250Z"
    assert parse_iso("2026-12-13T22:00:05.250Z") == t
    assert parse_iso("2026-12-13T23:00:05.250+01:00") == t
    assert parse_iso("2026-12-13T22:00:05.25") == t  # no offset means UTC
    assert parse_iso("2026-12-13") == datetime(2026, 12, 13, tzinfo=UTC).timestamp()
    for bad in ("yesterday", "2026-13-01", "", "12/13/2026"):
        with pytest.raises(InputError, match="ISO 8601"):
            parse_iso(bad)
