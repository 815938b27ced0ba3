"""Crash safety: a writer killed with SIGKILL loses nothing it acknowledged."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

from core.paths import DB_NAME
from core.store import Store

# The child acknowledges on stdout only after the store call returned, exactly as the engine
# acknowledges a reading only once the store has it. It never stops on its own.
WRITER = textwrap.dedent(
    """
    import sys
    from core.sensors import SensorReading as Reading
    from core.store import Store

    s = Store.open(sys.argv[1])
    done = s.create_mission(["S1"], time=1.0)
    s.set_mission_state(done, "done", time=2.0)
    queued = s.create_mission(["S3"], time=3.0)
    running = s.create_mission(["S2", "S4"], time=3.0)
    s.set_mission_state(running, "running", time=4.0)
    print("missions", done, queued, running, flush=True)
    n = 0
    while True:
        if n % 2:
            s.add_readings(
                [Reading("S2", "N2", "AD1", n, 0.5, 2.0, 20.0, "ok", 10.0 + n + k / 10)
                 for k in range(10)]
            )
            print("batch", n, flush=True)
        else:
            rid = s.add_reading(Reading("S1", "N1", "AD1", n, 0.6, 2.4, 30.0, "ok", 10.0 + n))
            print("one", n, rid, flush=True)
        n += 1
    """
)


def test_sigkill_mid_stream_keeps_every_acknowledged_reading(tmp_path: Path) -> None:
    repo = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(repo)}
    child = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(tmp_path)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert child.stdout is not None
    acked_single: dict[int, int] = {}
    acked_batches: list[int] = []
    try:
        head = child.stdout.readline().split()
        assert head[0] == "missions", head
        done, queued, running = (int(x) for x in head[1:])
        # Kill it while it is writing as fast as it can, at an arbitrary point.
        while len(acked_single) + len(acked_batches) < 300:
            line = child.stdout.readline().split()
            assert line, "writer died on its own"
            if line[0] == "one":
                acked_single[int(line[1])] = int(line[2])
            else:
                acked_batches.append(int(line[1]))
        child.send_signal(signal.SIGKILL)
        for line in child.stdout:  # whatever was acknowledged before the kill landed
            parts = line.split()
            if parts and parts[0] == "one":
                acked_single[int(parts[1])] = int(parts[2])
            elif parts and parts[0] == "batch":
                acked_batches.append(int(parts[1]))
    finally:
        child.kill()
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL

    # A reader (fieldwatch export) straight after the crash, before any writer recovers the
    # log, already sees everything acknowledged.
    with Store.open(tmp_path, readonly=True) as r:
        seen = {(x.subfield, x.raw, x.time_s) for x in r.readings()}
    for n in acked_single:
        assert ("S1", n, 10.0 + n) in seen
    for n in acked_batches:
        assert ("S2", n, 10.0 + n) in seen

    with sqlite3.connect(str(tmp_path / DB_NAME)) as c:
        assert c.execute("PRAGMA integrity_check").fetchone()[0] == "ok"

    with Store.open(tmp_path, clock=lambda: 1e6) as s:
        got = s.readings()
        singles = {r.raw: r.time_s for r in got if r.subfield == "S1"}
        for n in acked_single:
            assert singles.get(n) == 10.0 + n, f"acknowledged reading {n} lost"
        batch_rows: dict[int, int] = {}
        for r in got:
            if r.subfield == "S2":
                batch_rows[r.raw] = batch_rows.get(r.raw, 0) + 1
        for n in acked_batches:
            assert batch_rows.get(n) == 10, f"acknowledged batch {n} lost or torn"
        # A batch is all or nothing even when the kill lands inside it.
        assert all(count == 10 for count in batch_rows.values())

        assert s.mark_interrupted() == [queued, running]
        assert s.mission(running).state == "interrupted"
        assert s.mission(queued).state == "interrupted"
        assert s.mission(done).state == "done"
        assert s.mark_interrupted() == []
