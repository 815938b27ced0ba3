"""A scripted engine speaking the control protocol: the unit seam for console tests.

The tests that claim a feature works run on the real in-process engine; this fake is for
what a real engine cannot be made to do on cue (refuse a command, vanish and come back,
send a burst of a thousand readings).
"""

from __future__ import annotations

import asyncio
import copy
from collections import deque
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest

Message = dict[str, Any]
T0 = "2026-06-01T10:00:00.000Z"


def iso(seconds: float) -> str:
    """T0 + seconds, as a protocol time."""
    whole = int(seconds)
    ms = round((seconds - whole) * 1000)
    h, rem = divmod(10 * 3600 + whole, 3600)
    m, s = divmod(rem, 60)
    return f"2026-06-01T{h:02d}:{m:02d}:{s:02d}.{ms:03d}Z"


def small_map() -> Message:
    """A 12 x 16 field: a ring path with a spine, two soil blocks S1 (left) and S2 (right)."""
    rows, cols = 12, 16
    nav = [["0"] * cols for _ in range(rows)]
    soil = [["0"] * cols for _ in range(rows)]
    for r in range(1, 11):
        for c in (1, 14, 7, 8):
            nav[r][c] = "1"
    for c in range(1, 15):
        nav[1][c] = nav[10][c] = "1"
    for r in range(3, 9):
        for c in range(3, 6):
            soil[r][c] = "1"
        for c in range(10, 13):
            soil[r][c] = "2"
    return {
        "rows": rows,
        "cols": cols,
        "cell_mm": 100.0,
        "field_mm": [1600.0, 1200.0],
        "navigable": ["".join(r) for r in nav],
        "soil": ["".join(r) for r in soil],
        "subfields": [
            {"id": "S1", "centroid": [5.5, 4.0], "viewpoints": [[5, 7]], "sensor": [5, 4]},
            {"id": "S2", "centroid": [5.5, 11.0], "viewpoints": [[5, 14]], "sensor": [5, 11]},
        ],
        "dock": [10, 7],
    }


def snapshot(t: float = 0.0) -> Message:
    return {
        "type": "snapshot",
        "time": iso(t),
        "subfields": [
            {
                "id": "S1",
                "vwc_pct": 31.2,
                "sensor_v": 2.41,
                "state": "ok",
                "age_s": 3.0,
                "history": [[iso(t - 60 * k), 31.0 + 0.1 * k] for k in range(10, 0, -1)],
                "alarm": False,
                "cooldown_until": None,
                "last_inspection": None,
            },
            {
                "id": "S2",
                "vwc_pct": None,
                "sensor_v": None,
                "state": "stale",
                "age_s": 400.0,
                "history": [],
                "alarm": False,
                "cooldown_until": None,
                "last_inspection": {
                    "verdict": "false-alarm",
                    "mean_vwc_pct": 33.0,
                    "time": iso(t - 3600),
                },
            },
        ],
        "robot": {
            "state": "idle",
            "pose": {"x_mm": 750.0, "y_mm": 1050.0, "heading_deg": 90.0},
            "cell": [10, 7],
            "battery_v": 11.8,
            "mission": None,
            "leg": None,
            "command": None,
        },
        "missions": [],
        "auto_dispatch": True,
        "links": {"sensors": "up", "robot": "up"},
        "map": small_map(),
    }


class FakeEngine:
    """Holds a snapshot, fans events out to its clients, answers commands with a handler."""

    def __init__(self, snap: Message | None = None) -> None:
        self.snap = snap or snapshot()
        self.commands: list[Message] = []
        self.queues: list[asyncio.Queue[Message | None]] = []
        self.up = True
        self.connects = 0
        self.handler: Callable[[Message], Message] = self.default_reply

    @staticmethod
    def default_reply(cmd: Message) -> Message:
        return {"type": "reply", "id": cmd.get("id"), "ok": True}

    def client(self) -> FakeClient:
        return FakeClient(self)

    def emit(self, *events: Message) -> None:
        for q in self.queues:
            for e in events:
                q.put_nowait(copy.deepcopy(e))

    def go_down(self) -> None:
        """The service vanishes: every stream ends and connects are refused."""
        self.up = False
        for q in self.queues:
            q.put_nowait(None)
        self.queues.clear()


class FakeClient:
    """An EngineClient on a FakeEngine."""

    def __init__(self, engine: FakeEngine) -> None:
        self.engine = engine
        self.queue: asyncio.Queue[Message | None] = asyncio.Queue()
        self.closed = False

    async def connect(self) -> Message:
        if not self.engine.up:
            raise ConnectionRefusedError("no service")
        self.engine.connects += 1
        self.engine.queues.append(self.queue)
        return copy.deepcopy(self.engine.snap)

    async def events(self) -> AsyncIterator[Message]:
        while True:
            event = await self.queue.get()
            if event is None:
                return
            yield event

    async def command(self, cmd: Message) -> Message:
        self.engine.commands.append(cmd)
        return self.engine.handler(cmd)

    async def close(self) -> None:
        self.closed = True
        if self.queue in self.engine.queues:
            self.engine.queues.remove(self.queue)


def event(kind: str, t: float, **fields: Any) -> Message:
    return {"type": "event", "kind": kind, "time": iso(t), **fields}


def bfs_path(
    nav: list[str], start: tuple[int, int], goal: tuple[int, int]
) -> list[tuple[int, int]]:
    """A 4-connected shortest path on `navigable` rows: the test's own, independent planner."""
    prev: dict[tuple[int, int], tuple[int, int] | None] = {start: None}
    todo = deque([start])
    while todo:
        cur = todo.popleft()
        if cur == goal:
            break
        r, c = cur
        for nxt in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if (
                0 <= nxt[0] < len(nav)
                and 0 <= nxt[1] < len(nav[0])
                and nav[nxt[0]][nxt[1]] == "1"
                and nxt not in prev
            ):
                prev[nxt] = cur
                todo.append(nxt)
    path = [goal]
    while prev[path[-1]] is not None:
        path.append(prev[path[-1]])  # type: ignore[arg-type]
    return path[::-1]


@pytest.fixture
def fake_engine() -> FakeEngine:
    return FakeEngine()


def screen_lines(app: Any) -> list[str]:
    """The characters on the app's screen now, one string per terminal row."""
    return [strip.text for strip in app.screen._compositor.render_strips()]


def screen_text(app: Any) -> str:
    return "\n".join(screen_lines(app))
