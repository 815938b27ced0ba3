"""Schema versions: a v1 database from the field migrates forward with its data intact."""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import pytest

from core.paths import DB_NAME
from core.sensors import SensorReading
from core.store import MIGRATIONS, SCHEMA_VERSION, Store, StoreSchemaError

# The schema of version 1 exactly as it shipped, written out here rather than taken from the
# code: if someone edits migration 1 instead of appending a new one, databases already in the
# field would silently differ from new ones, and this test says so.
V1_SCHEMA = """
CREATE TABLE readings (id INTEGER PRIMARY KEY, time REAL NOT NULL, subfield TEXT NOT NULL,
    node TEXT NOT NULL, channel TEXT NOT NULL, raw INTEGER, pin_v REAL, sensor_v REAL,
    vwc_pct REAL, state TEXT NOT NULL);
CREATE INDEX readings_time ON readings (time);
CREATE TABLE alarms (id INTEGER PRIMARY KEY, time REAL NOT NULL, subfield TEXT NOT NULL,
    from_state TEXT NOT NULL, to_state TEXT NOT NULL, vwc_pct REAL);
CREATE TABLE missions (id INTEGER PRIMARY KEY AUTOINCREMENT, subfields TEXT NOT NULL,
    state TEXT NOT NULL CHECK (state IN
        ('queued', 'running', 'done', 'aborted', 'failed', 'interrupted')),
    reason TEXT, created REAL NOT NULL, started REAL, ended REAL);
CREATE TABLE legs (id INTEGER PRIMARY KEY,
    mission INTEGER NOT NULL REFERENCES missions (id) ON DELETE CASCADE, idx INTEGER NOT NULL,
    op TEXT NOT NULL CHECK (op IN ('rotate', 'forward')), amount REAL NOT NULL,
    done REAL NOT NULL, completed INTEGER NOT NULL, reason TEXT, x_mm REAL, y_mm REAL,
    heading_deg REAL, time REAL NOT NULL, UNIQUE (mission, idx));
CREATE TABLE inspections (id INTEGER PRIMARY KEY, mission INTEGER REFERENCES missions (id),
    subfield TEXT NOT NULL,
    verdict TEXT NOT NULL CHECK (verdict IN ('confirmed', 'false-alarm', 'incomplete')),
    mean_vwc_pct REAL, min_vwc_pct REAL, max_vwc_pct REAL, sensor_vwc_pct REAL,
    time REAL NOT NULL);
CREATE TABLE viewpoints (
    inspection INTEGER NOT NULL REFERENCES inspections (id) ON DELETE CASCADE,
    idx INTEGER NOT NULL, row INTEGER NOT NULL, col INTEGER NOT NULL, vwc_pct REAL,
    mean_gray REAL, frame TEXT, PRIMARY KEY (inspection, idx));
CREATE TABLE events (id INTEGER PRIMARY KEY, time REAL NOT NULL, kind TEXT NOT NULL,
    payload TEXT NOT NULL);
PRAGMA user_version = 1;
"""

V1_DATA = """
INSERT INTO readings VALUES (1, 100.0, 'S1', 'NODE1', 'AD1', 500, 0.59, 2.44, 31.5, 'ok');
INSERT INTO readings VALUES (2, 160.0, 'S1', 'NODE1', 'AD1', 610, 0.72, 3.0, 18.0, 'dry');
INSERT INTO readings VALUES (3, 130.0, 'S2', 'NODE2', 'AD2', NULL, 0.60, 2.5, 30.0, 'ok');
INSERT INTO alarms VALUES (1, 160.0, 'S1', 'ok', 'dry', 18.0);
INSERT INTO missions VALUES (7, '["S1"]', 'done', NULL, 161.0, 162.0, 200.0);
INSERT INTO legs VALUES (1, 7, 0, 'forward', 250.0, 250.0, 1, NULL, 1000.0, 1300.0, 90.0, 170.0);
INSERT INTO inspections VALUES (1, 7, 'S1', 'false-alarm', 33.0, 31.0, 35.0, 18.0, 190.0);
INSERT INTO viewpoints VALUES (1, 0, 12, 8, 33.0, 120.5, 'frames/m000007-S1-i000001-v1.png');
INSERT INTO events VALUES (1, 160.0, 'alarm', '{"subfield": "S1", "state": "dry"}');
"""


def make_v1(directory: Path) -> Path:
    db = directory / DB_NAME
    conn = sqlite3.connect(str(db))
    conn.executescript(V1_SCHEMA + V1_DATA)
    conn.close()
    return db


def schema_of(conn: sqlite3.Connection) -> dict[str, list[tuple]]:
    tables = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
    return {t: conn.execute(f"PRAGMA table_info({t})").fetchall() for t in sorted(tables)}


def test_migration_one_is_unchanged_since_it_shipped(tmp_path: Path) -> None:
    reference = sqlite3.connect(str(make_v1(tmp_path)))
    from_code = sqlite3.connect(":memory:")
    for statement in MIGRATIONS[0][1]:
        from_code.execute(statement)
    assert schema_of(from_code) == schema_of(reference)


def test_v1_database_migrates_forward_with_data_intact(tmp_path: Path) -> None:
    make_v1(tmp_path)
    with Store.open(tmp_path) as s:
        assert s.schema_version == SCHEMA_VERSION
        got = s.readings()
        assert [(r.subfield, r.time_s, r.raw, r.vwc_pct, r.state) for r in got] == [
            ("S1", 100.0, 500, 31.5, "ok"),
            ("S2", 130.0, None, 30.0, "ok"),
            ("S1", 160.0, 610, 18.0, "dry"),
        ]
        assert all(r.supply_v is None and r.rssi_dbm is None for r in got)
        assert {k: v.time_s for k, v in s.latest_readings().items()} == {"S1": 160.0, "S2": 130.0}
        assert [(a.previous, a.state, a.vwc_pct) for a in s.alarms()] == [("ok", "dry", 18.0)]
        m = s.mission(7)
        assert (m.subfields, m.state, m.ended_s) == (("S1",), "done", 200.0)
        assert s.legs(7)[0].pose is not None and s.legs(7)[0].pose.y_mm == 1300.0
        (insp,) = s.inspections()
        assert insp.verdict == "false-alarm" and insp.viewpoints[0].cell == (12, 8)
        assert insp.threshold_pct is None and insp.viewpoints[0].in_range
        assert insp.viewpoints[0].frame == tmp_path / "frames" / "m000007-S1-i000001-v1.png"
        assert s.events()[0].payload == {"subfield": "S1", "state": "dry"}
        # New columns are usable at once, and ids continue after the old ones.
        new_id = s.add_reading(
            SensorReading("S2", "NODE2", "AD2", 400, 0.5, 2.1, 25.0, "ok", 300.0, 3.3, -70.0)
        )
        assert new_id == 4
        assert s.create_mission(["S2"], time=301.0) == 8
    with sqlite3.connect(str(tmp_path / DB_NAME)) as c:
        assert c.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert c.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert c.execute("PRAGMA foreign_key_check").fetchall() == []


def test_a_failing_migration_rolls_back_and_leaves_version_one(tmp_path: Path) -> None:
    db = make_v1(tmp_path)
    # A stray object with the name migration 2 creates makes that migration fail half-way.
    with sqlite3.connect(str(db)) as c:
        c.execute("CREATE INDEX readings_subfield_time ON readings (subfield)")
    with pytest.raises(StoreSchemaError, match=r"version 2 failed.*left at version 1"):
        Store.open(tmp_path)
    with sqlite3.connect(str(db)) as c:
        assert c.execute("PRAGMA user_version").fetchone()[0] == 1
        columns = [r[1] for r in c.execute("PRAGMA table_info(readings)")]
        assert "supply_v" not in columns  # the ALTERs before the failure were rolled back
        assert c.execute("SELECT count(*) FROM readings").fetchone()[0] == 3


def test_readonly_reads_an_old_database_without_migrating_the_file(tmp_path: Path) -> None:
    db = make_v1(tmp_path)
    before = hashlib.sha256(db.read_bytes()).hexdigest()
    with Store.open(tmp_path, readonly=True) as r:
        assert len(r.readings()) == 3
        assert r.readings()[0].supply_v is None
    assert hashlib.sha256(db.read_bytes()).hexdigest() == before
    with sqlite3.connect(str(db)) as c:
        assert c.execute("PRAGMA user_version").fetchone()[0] == 1


def test_a_newer_schema_is_a_clear_error_and_the_file_is_left_alone(tmp_path: Path) -> None:
    db = make_v1(tmp_path)
    with sqlite3.connect(str(db)) as c:
        c.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 5}")
    before = hashlib.sha256(db.read_bytes()).hexdigest()
    for readonly in (False, True):
        with pytest.raises(StoreSchemaError, match=f"version {SCHEMA_VERSION + 5} is newer"):
            Store.open(tmp_path, readonly=readonly)
    assert hashlib.sha256(db.read_bytes()).hexdigest() == before


def test_an_empty_file_is_a_new_database(tmp_path: Path) -> None:
    (tmp_path / DB_NAME).touch()
    with Store.open(tmp_path, readonly=True) as r:
        assert r.readings() == [] and r.inspections() == [] and r.events() == []
    assert (tmp_path / DB_NAME).stat().st_size == 0
    with Store.open(tmp_path) as s:
        assert s.schema_version == SCHEMA_VERSION


def test_processes_opening_a_new_database_at_once_all_succeed(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    repo = Path(__file__).resolve().parents[2]
    code = (
        "import sys, time\n"
        "from core.store import Store\n"
        "time.sleep(max(0.0, float(sys.argv[2]) - time.time()))\n"  # line up the starts
        "Store.open(sys.argv[1]).close()\n"
    )
    import time

    start_at = str(time.time() + 1.5)
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code, str(tmp_path), start_at],
            env={**os.environ, "PYTHONPATH": str(repo)},
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(4)
    ]
    for p in procs:
        _, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
    with Store.open(tmp_path) as s:
        assert s.schema_version == SCHEMA_VERSION


def test_the_verdict_rebuild_keeps_viewpoints_and_their_cascade(tmp_path: Path) -> None:
    make_v1(tmp_path)
    with Store.open(tmp_path) as s:
        (insp,) = s.inspections()
        assert insp.verdict == "false-alarm" and len(insp.viewpoints) == 1
    with sqlite3.connect(str(tmp_path / DB_NAME)) as c:
        c.execute("PRAGMA foreign_keys = ON")
        refs = c.execute("PRAGMA foreign_key_list(viewpoints)").fetchall()
        assert [(r[2], r[6]) for r in refs] == [("inspections", "CASCADE")]
        c.execute(
            "INSERT INTO inspections (mission, subfield, verdict, time) VALUES (7, 'S2', 'ok', 9)"
        )
        with pytest.raises(sqlite3.IntegrityError):
            c.execute(
                "INSERT INTO inspections (mission, subfield, verdict, time)"
                " VALUES (7, 'S2', 'maybe', 9)"
            )
        c.execute("DELETE FROM inspections WHERE id = 1")
        assert c.execute("SELECT COUNT(*) FROM viewpoints").fetchone()[0] == 0
        assert [r[1] for r in c.execute("PRAGMA index_list(inspections)")] == ["inspections_time"]
