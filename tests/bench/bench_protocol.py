"""Protocol encode/decode speed: today's dataclasses + json against msgspec Structs + msgspec.json.

A realistic snapshot (5 subfields with 240-point trends, a mission with a 100-cell path) and a
reading event, each encoded to a JSON line the way the service writes it and decoded the way
the console reads it. Each figure is the median of several repeats; msgspec's column, measured
in the same run on Structs of the same fields, is the reference (skipped when not installed).
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable
from datetime import datetime
from typing import Any

from console.service import encode
from core.grid import Pose
from core.motion import Forward
from core.protocol import (
    ActiveMission,
    EngineState,
    InspectionResult,
    MissionView,
    ReadingEvent,
    RobotView,
    SubfieldView,
    event_from_message,
)

REPEATS = 9
READINGS_PER_S = 1000.0  # the engine's design load: 500 subfields every half second
T = 1_765_663_205.25


def snapshot_value() -> EngineState:
    subs = tuple(
        SubfieldView(
            id=f"S{k}",
            state="ok",
            vwc_pct=30.0 + k,
            sensor_v=2.41,
            age_s=3.0,
            history=tuple((T - 60.0 * (240 - i), 25.0 + (i % 13) / 4) for i in range(240)),
            last_inspection=InspectionResult(  # what a snapshot's summary carries
                None, "S1", "false-alarm", 33.0, None, None, (), None, T - 1800.0, None
            ),
            node=f"0013A20041B2C3D{k}",
            name=f"bed {k}",
        )
        for k in range(1, 6)
    )
    path = tuple((10 + i // 40, i % 40) for i in range(100))
    mission = ActiveMission(3, ("S2", "S4"), 2, 7, path, path[:30], ((5, 14), (9, 12)), path[:40])
    robot = RobotView("driving", Pose(1000.0, 1550.0, 90.0), (31, 20), 11.8, mission, Forward(50))
    return EngineState(
        T, subs, robot, (MissionView(3, ("S2", "S4"), "running"),), True, {"sensors": "up"}
    )


READING = ReadingEvent(T, "S1", "0013A20041B2C3D4", 28.4, 2.105, "ok", "AD1", 512, 0.6012)


def median_us(fn: Callable[[], object], inner: int) -> float:
    fn()  # warm up
    runs = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        runs.append((time.perf_counter() - start) / inner)
    return statistics.median(runs) * 1e6


try:
    import msgspec
except ImportError:  # the bench then prints our column alone
    msgspec = None

if msgspec is not None:
    # The same messages as msgspec Structs (times as datetimes, which msgspec parses in C):
    # what adopting msgspec for the protocol would look like.

    class MPose(msgspec.Struct):
        x_mm: float
        y_mm: float
        heading_deg: float

    class MLast(msgspec.Struct):
        verdict: str
        mean_vwc_pct: float | None
        time: datetime

    class MSubfield(msgspec.Struct):
        id: str
        vwc_pct: float | None
        sensor_v: float | None
        state: str
        age_s: float | None
        history: list[tuple[datetime, float]]
        alarm: bool
        cooldown_until: datetime | None
        last_inspection: MLast | None
        node: str | None
        name: str | None
        queued: bool

    class MActive(msgspec.Struct):
        id: int
        subfields: list[str]
        leg: int
        legs: int
        path: list[tuple[int, int]]
        driven: list[tuple[int, int]]
        viewpoints: list[tuple[int, int]]
        leg_path: list[tuple[int, int]]

    class MCommand(msgspec.Struct):
        op: str
        mm: float | None = None
        deg: float | None = None

    class MRobot(msgspec.Struct):
        state: str
        pose: MPose | None
        cell: tuple[int, int] | None
        battery_v: float | None
        mission: MActive | None
        leg: int | None
        command: MCommand | None

    class MMission(msgspec.Struct):
        id: int
        subfields: list[str]
        state: str
        reason: str | None

    class MSnapshot(msgspec.Struct, tag_field="type", tag="snapshot"):
        time: datetime
        subfields: list[MSubfield]
        robot: MRobot
        missions: list[MMission]
        auto_dispatch: bool
        links: dict[str, str]
        map: dict[str, Any] | None

    class MReading(msgspec.Struct, tag_field="kind", tag="reading"):
        type: str
        time: datetime
        subfield: str
        node: str
        vwc_pct: float | None
        sensor_v: float | None
        state: str
        channel: str | None
        raw: int | None
        pin_v: float | None


def test_protocol_encode_and_decode() -> None:
    snap, reading = snapshot_value(), READING
    snap_line, reading_line = encode(snap.to_message()), encode(reading.to_message())
    ours = {
        "snapshot encode": median_us(lambda: encode(snap.to_message()), 50),
        "snapshot decode": median_us(lambda: EngineState.from_message(json.loads(snap_line)), 50),
        "reading encode": median_us(lambda: encode(reading.to_message()), 5000),
        "reading decode": median_us(lambda: event_from_message(json.loads(reading_line)), 5000),
    }
    ref: dict[str, float] = {}
    if msgspec is not None:
        enc = msgspec.json.Encoder()
        snap_dec = msgspec.json.Decoder(MSnapshot)
        read_dec = msgspec.json.Decoder(MReading)
        snap_s, read_s = snap_dec.decode(snap_line), read_dec.decode(reading_line)
        # Encoding from Structs; the engine would also have to build them from its state,
        # which the dataclass column includes (to_message builds the dict).
        ref = {
            "snapshot encode": median_us(lambda: enc.encode(snap_s) + b"\n", 50),
            "snapshot decode": median_us(lambda: snap_dec.decode(snap_line), 50),
            "reading encode": median_us(lambda: enc.encode(read_s) + b"\n", 5000),
            "reading decode": median_us(lambda: read_dec.decode(reading_line), 5000),
        }
    print()
    print(
        f"protocol messages: snapshot {len(snap_line):,} bytes (5 subfields x 240-point trend, "
        f"100-cell path), reading event {len(reading_line)} bytes; median of {REPEATS} runs"
    )
    for name, us in ours.items():
        other = f"   msgspec {ref[name]:8.1f} µs  (x{us / ref[name]:.1f})" if ref else ""
        print(f"  {name:16s} dataclasses+json {us:8.1f} µs{other}")
    # The engine builds each event's dict once (to_message); the service writes it as JSON
    # once per subscriber; the console decodes it in its own process.
    as_dict = reading.to_message()
    dumps_us = median_us(lambda: encode(as_dict), 5000)
    engine_share = READINGS_PER_S * (ours["reading encode"] - dumps_us) / 1e6
    per_client = READINGS_PER_S * dumps_us / 1e6
    print(
        f"  at the design load ({READINGS_PER_S:,.0f} readings/s): building the events takes "
        f"{engine_share * 100:.1f} % of each 1 s engine tick, writing them "
        f"{per_client * 100:.1f} % per subscriber; a snapshot (per attach) "
        f"{ours['snapshot encode'] / 1e4:.1f} %"
    )
    # Generous bounds (a loaded 2-core machine): far below the tick either way.
    assert ours["snapshot encode"] < 200_000 and ours["reading encode"] < 2_000
