"""Store speed: readings per second (one by one, batched; FULL vs NORMAL sync) and restart lookups.

Each figure is the median of several repeats, printed beside a reference measured in the same
run: plain sqlite3 `executemany` into the same table with the same pragmas, and a plain
GROUP BY for the latest reading per subfield.
"""

from __future__ import annotations

import sqlite3
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from core.sensors import SensorReading
from core.store import MIGRATIONS, Store

REPEATS = 9
TARGET_PER_S = 1000.0  # the engine's design load: 500 subfields every half second


def batch(n: int, t0: float, subfields: int = 500) -> list[SensorReading]:
    return [
        SensorReading(
            f"S{k % subfields + 1}",
            f"NODE{k % subfields:04d}",
            "AD1",
            500,
            0.59,
            2.44,
            30.0 - (k % 7),
            "ok",
            t0 + k * 0.001,
        )
        for k in range(n)
    ]


def median_time(fn: Callable[[], object]) -> float:
    fn()  # warm up: first-use page allocation and caches are not what is measured
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def raw_reference(path: Path, sync: str) -> sqlite3.Connection:
    conn = sqlite3.connect(str(path), isolation_level=None)
    conn.execute("PRAGMA journal_mode = WAL")
    conn.execute(f"PRAGMA synchronous = {sync}")
    for _, statements in MIGRATIONS:
        for st in statements:
            conn.execute(st)
    return conn


def raw_insert(conn: sqlite3.Connection, rows: list[SensorReading]) -> None:
    conn.execute("BEGIN IMMEDIATE")
    conn.executemany(
        "INSERT INTO readings (subfield, node, channel, raw, pin_v, sensor_v, vwc_pct, state,"
        " time, supply_v, rssi_dbm) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
        [
            (
                r.subfield,
                r.node,
                r.channel,
                r.raw,
                r.pin_v,
                r.sensor_v,
                r.vwc_pct,
                r.state,
                r.time_s,
                r.supply_v,
                r.rssi_dbm,
            )
            for r in rows
        ],
    )
    conn.execute("COMMIT")


def test_reading_ingest_rates(tmp_path: Path) -> None:
    print()
    results: dict[str, float] = {}
    for sync in ("FULL", "NORMAL"):
        store = Store.open(tmp_path / f"store-{sync}.db", synchronous=sync)  # type: ignore[arg-type]
        conn = raw_reference(tmp_path / f"raw-{sync}.db", sync)
        singles = batch(200, 0.0)

        def one_by_one(store: Store = store, rows: list[SensorReading] = singles) -> None:
            for r in rows:
                store.add_reading(r)

        t_single = median_time(one_by_one)
        for size in (100, 500):
            rows = batch(size, 1e6)
            t_batch = median_time(lambda rows=rows, store=store: store.add_readings(rows))
            t_raw = median_time(lambda rows=rows, conn=conn: raw_insert(conn, rows))
            results[f"{sync} batch{size}"] = size / t_batch
            results[f"{sync} raw{size}"] = size / t_raw
            print(
                f"store {sync:6} batch of {size:3}: {size / t_batch:10,.0f} readings/s "
                f"({t_batch * 1e3:6.2f} ms per commit) | reference raw sqlite3 executemany: "
                f"{size / t_raw:10,.0f} readings/s ({t_raw * 1e3:6.2f} ms)"
            )
        results[f"{sync} single"] = len(singles) / t_single
        print(
            f"store {sync:6} one at a time  : {len(singles) / t_single:10,.0f} readings/s "
            f"({t_single / len(singles) * 1e3:6.3f} ms per acknowledged reading)"
        )
        store.close()
        conn.close()
    print(f"design load: {TARGET_PER_S:,.0f} readings/s")
    # Batched, durable (FULL) ingest carries the design load with a wide margin...
    assert results["FULL batch100"] >= 2 * TARGET_PER_S
    # ...and the Store's checks and conversions cost little over bare sqlite3.
    assert results["FULL batch500"] >= results["FULL raw500"] / 4


def test_latest_readings_on_a_long_history(tmp_path: Path) -> None:
    store = Store.open(tmp_path, synchronous="NORMAL")
    n, subfields = 200_000, 500
    for start in range(0, n, 20_000):
        store.add_readings(batch(20_000, float(start), subfields))
    t_latest = median_time(store.latest_readings)
    conn = sqlite3.connect(str(store.path))

    def group_by() -> list[tuple]:
        return conn.execute("SELECT subfield, max(time) FROM readings GROUP BY subfield").fetchall()

    t_ref = median_time(group_by)
    got = store.latest_readings()
    assert len(got) == subfields
    expected = dict(group_by())
    assert all(got[s].time_s == expected[s] for s in expected)
    print(
        f"\nlatest_readings over {n:,} readings / {subfields} subfields: {t_latest * 1e3:.1f} ms "
        f"(full rows) | reference GROUP BY max(time): {t_ref * 1e3:.1f} ms (times only)"
    )
    conn.close()
    store.close()
    assert t_latest < 1.0
