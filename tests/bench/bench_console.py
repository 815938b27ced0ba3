"""Console benchmark: key-press-to-screen latency and CPU with 200 subfields at 10 readings/s.

The console is driven by its pilot while a feeder pushes 2,000 reading events per second
into its client; the same measurements with no data flowing are the reference. Medians of
several presses; CPU is this process's CPU time over the run divided by the wall time.
"""

from __future__ import annotations

import asyncio
import statistics
import time
from collections.abc import AsyncIterator
from typing import Any

from screen import screen_lines
from textual import events

from console.app import ConsoleOptions, FieldwatchApp
from console.widgets.event_log import EventLog

Message = dict[str, Any]
N_SUBFIELDS = 200
RATE_PER_SUBFIELD = 10.0
PRESSES = 25
T0 = 1_780_300_800.0  # 2026-06-01T08:00:00Z


def iso(t: float) -> str:
    from datetime import UTC, datetime

    return datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def big_map() -> Message:
    """A 48 x 60 field: a grid of paths around 40 soil blocks (map labels 1..40)."""
    rows, cols = 48, 60
    nav = [["1"] * cols for _ in range(rows)]
    soil = [["0"] * cols for _ in range(rows)]
    subfields = []
    k = 0
    for br in range(5):
        for bc in range(8):
            k += 1
            r0, c0 = 2 + br * 9, 2 + bc * 7
            for r in range(r0, r0 + 6):
                for c in range(c0, c0 + 4):
                    nav[r][c] = "0"
                    soil[r][c] = "0123456789abcdefghijklmnopqrstuvwxyz#####"[min(k, 36)]
            subfields.append(
                {"id": f"S{k}", "centroid": [r0 + 2.5, c0 + 1.5], "viewpoints": [[r0 - 1, c0]]}
            )
    return {
        "rows": rows,
        "cols": cols,
        "cell_mm": 50.0,
        "field_mm": [cols * 50.0, rows * 50.0],
        "navigable": ["".join(r) for r in nav],
        "soil": ["".join(r) for r in soil],
        "subfields": subfields,
        "dock": [47, 0],
    }


class FeedClient:
    """An EngineClient whose events are pushed by the benchmark; replies ok at once."""

    def __init__(self) -> None:
        self.queue: asyncio.Queue[Message] = asyncio.Queue()
        self.sent = 0

    async def connect(self) -> Message:
        return {
            "type": "snapshot",
            "time": iso(T0),
            "subfields": [
                {
                    "id": f"S{i}",
                    "vwc_pct": 30.0,
                    "sensor_v": 2.5,
                    "state": "ok",
                    "age_s": 1.0,
                    "history": [[iso(T0 - 60 * k), 30.0 + k % 5] for k in range(120, 0, -1)],
                }
                for i in range(1, N_SUBFIELDS + 1)
            ],
            "robot": {
                "state": "idle",
                "pose": {"x_mm": 25.0, "y_mm": 2375.0, "heading_deg": 0.0},
                "cell": [47, 0],
                "battery_v": 12.0,
                "mission": None,
            },
            "missions": [],
            "auto_dispatch": True,
            "links": {"sensors": "up", "robot": "up"},
            "map": big_map(),
        }

    async def events(self) -> AsyncIterator[Message]:
        while True:
            yield await self.queue.get()

    async def command(self, cmd: Message) -> Message:
        return {"type": "reply", "id": cmd.get("id"), "ok": True}

    async def close(self) -> None:
        pass


async def feed(client: FeedClient, stop: asyncio.Event, period_s: float = 0.05) -> None:
    """Every `period_s`, one batch of readings so each subfield gets RATE_PER_SUBFIELD per s."""
    per_batch = round(N_SUBFIELDS * RATE_PER_SUBFIELD * period_s)
    t_engine = T0
    i = 0
    start = time.perf_counter()
    batches = 0
    while not stop.is_set():
        for _ in range(per_batch):
            sid = f"S{i % N_SUBFIELDS + 1}"
            t_engine += 1.0 / (N_SUBFIELDS * RATE_PER_SUBFIELD)
            v = 25.0 + 5.0 * ((i * 7919) % 1000) / 1000.0
            client.queue.put_nowait(
                {
                    "type": "event",
                    "kind": "reading",
                    "time": iso(t_engine),
                    "subfield": sid,
                    "node": "0013A20040A1B2C3",
                    "vwc_pct": v,
                    "sensor_v": 2.4,
                    "state": "ok",
                }
            )
            i += 1
        client.sent += per_batch
        batches += 1
        # Keep the average rate right even when a batch is late.
        delay = start + batches * period_s - time.perf_counter()
        await asyncio.sleep(max(delay, 0.0))


class TimedApp(FieldwatchApp):
    """The console, noting when each frame was handed to the terminal driver."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.frames: list[float] = []

    def post_display_hook(self) -> None:
        self.frames.append(time.perf_counter())


async def press_and_wait(app: TimedApp, log: EventLog, key: str) -> tuple[float, float]:
    """(handled, shown) seconds after a key press: its log line written, then a frame drawn.

    The key goes in as the terminal driver sends it (a Key event posted to the app), but
    without the pilot's wait-for-idle, which under load waits for a quiet moment that never
    comes.
    """
    before = len(log.lines_shown)
    t0 = time.perf_counter()
    app.post_message(events.Key(key, key))
    while len(log.lines_shown) == before:
        await asyncio.sleep(0.001)
    handled = time.perf_counter()
    while not app.frames or app.frames[-1] <= handled:
        await asyncio.sleep(0.001)
    return handled - t0, app.frames[-1] - t0


async def measure(flowing: bool) -> dict[str, float]:
    client = FeedClient()
    app = TimedApp(lambda: client, ConsoleOptions(target="bench", retry_s=0.1))
    async with app.run_test(size=(120, 40)) as pilot:
        while not app.connected:
            await pilot.pause(0.05)
        stop = asyncio.Event()
        feeder = asyncio.create_task(feed(client, stop)) if flowing else None
        await pilot.pause(1.0)  # warm up: the first ticks rebuild the table
        log = app.query_one(EventLog)
        wall0, cpu0, sent0 = time.perf_counter(), time.process_time(), client.sent
        latencies, handled = [], []
        for k in range(PRESSES):
            h, shown = await press_and_wait(app, log, "i")
            handled.append(h)
            latencies.append(shown)
            assert f"inspection of S{k + 1} requested" in log.lines_shown[-1]
            app.post_message(events.Key("down", None))
            await asyncio.sleep(0.2)  # presses spaced like a person's
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        events_sent = client.sent - sent0
        # What the operator sees: the last request is on the rendered screen.
        lines = screen_lines(app)
        assert any(f"inspection of S{PRESSES} requested" in line for line in lines), "\n".join(
            lines
        )
        stop.set()
        if feeder:
            await feeder
    return {
        "latency_ms": statistics.median(latencies) * 1000,
        "latency_p90_ms": statistics.quantiles(latencies, n=10)[-1] * 1000,
        "handled_ms": statistics.median(handled) * 1000,
        "cpu_cores": cpu / wall,
        "events_per_s": events_sent / wall,
    }


REPEATS = 3


def _median(runs: list[dict[str, float]], key: str) -> float:
    return statistics.median(r[key] for r in runs)


def test_console_keypress_latency_and_cpu_under_load() -> None:
    idle_runs, busy_runs = [], []
    for _ in range(REPEATS):  # interleaved, so load from others on the box hits both alike
        idle_runs.append(asyncio.run(measure(flowing=False)))
        busy_runs.append(asyncio.run(measure(flowing=True)))
    busy = {k: _median(busy_runs, k) for k in busy_runs[0]}
    idle = {k: _median(idle_runs, k) for k in idle_runs[0]}
    print()
    print(
        f"console, {N_SUBFIELDS} subfields x {RATE_PER_SUBFIELD:.0f} readings/s "
        f"({busy['events_per_s']:.0f} events/s delivered); {PRESSES} presses per run, "
        f"median of {REPEATS} runs"
    )
    print(
        f"  key -> visible on screen  median {busy['latency_ms']:6.1f} ms  "
        f"p90 {busy['latency_p90_ms']:6.1f} ms   (no data flowing: median "
        f"{idle['latency_ms']:6.1f} ms, p90 {idle['latency_p90_ms']:6.1f} ms)"
    )
    print(
        f"  key handled by the app    median {busy['handled_ms']:6.1f} ms            "
        f"(no data flowing: {idle['handled_ms']:6.1f} ms)"
    )
    print(
        f"  CPU                        {busy['cpu_cores']:.2f} cores            "
        f"(no data flowing: {idle['cpu_cores']:.2f} cores)"
    )
    assert busy["events_per_s"] > 0.8 * N_SUBFIELDS * RATE_PER_SUBFIELD
    assert busy["latency_ms"] < 100.0
    assert busy["cpu_cores"] < 1.0
