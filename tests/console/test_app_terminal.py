"""The console in a real terminal: any size from 80 x 24 up, resized at any moment, and below.

The screen is read as drawn, through Textual's public screenshot export. The study field
runs the real engine on virtual time (console.screenshots' rig: a stand-in robot stepping
in virtual time, sensors sampled at fixed virtual instants), so two runs given the same
virtual time reach the same engine state, and a resized console can be compared with a
fresh start at the size it ended on.
"""

from __future__ import annotations

import difflib
import itertools
import re
import time
from collections.abc import Iterable

import pytest
from conftest import FakeEngine, event
from screen import screen_lines, screen_text
from textual.pilot import Pilot
from textual.widget import Widget
from waiting import until

from console.app import ConsoleOptions, FieldwatchApp
from console.engine_client import InProcessClient
from console.screenshots import START, VirtualClock, build
from console.widgets.event_log import EventLog, log_text
from console.widgets.robot import RobotPanel

Size = tuple[int, int]


def panel_rows(app: FieldwatchApp, widget: Widget, rows: list[str] | None = None) -> list[str]:
    """What `widget` shows inside its border, as drawn."""
    rows = rows if rows is not None else screen_lines(app)
    r = widget.content_region
    return [line[r.x : r.right] for line in rows[r.y : r.bottom]]


_SPLIT = (
    (re.compile(r"\d$"), re.compile(r"^(%|°|mm\b|V\b|legs?\b|cells?\b)")),
    (re.compile(r"\b(rotate|forward)$"), re.compile(r"^[+-]?\d")),
)


def split_units(lines: Iterable[str]) -> list[tuple[str, str]]:
    """Pairs of consecutive lines where a number was wrapped apart from its unit, or a
    robot command apart from its amount."""
    lines = [line.strip() for line in lines]
    return [
        (a, b)
        for a, b in itertools.pairwise(lines)
        for end, start in _SPLIT
        if end.search(a) and start.search(b)
    ]


async def settle(pilot: Pilot, app: FieldwatchApp, timeout: float = 30.0) -> list[str]:
    """Let the console apply and draw all it was sent (virtual time stands still meanwhile):
    the screen no longer changes over three looks in a row."""
    deadline = time.monotonic() + timeout
    last, same = None, 0
    while same < 3:
        assert time.monotonic() < deadline, "the screen never settled"
        await pilot.pause(0.05)
        rows = screen_lines(app)
        same = same + 1 if rows == last else 0
        last = rows
    assert last is not None
    return last


class StudyField:
    """The simulated study field's real engine on virtual time, and a console on it."""

    def __init__(self) -> None:
        self.clock = VirtualClock(START, auto=False)
        _, self.engine = build(self.clock)
        self.app = FieldwatchApp(
            lambda: InProcessClient(self.engine),
            ConsoleOptions(target="study field", tick_s=0.02, retry_s=0.05, live_clock=False),
            engine=self.engine,
        )

    async def run(self, seconds: int) -> None:
        for _ in range(seconds):
            await self.clock.run_for(1.0)


class Drawn:
    """The screen at the end of `drive`, and the robot and events panels on it."""

    def __init__(self, app: FieldwatchApp) -> None:
        self.size = (app.size.width, app.size.height)
        self.rows = screen_lines(app)
        self.dashboard = app.screen is app.query_one(RobotPanel).screen
        self.robot = panel_rows(app, app.query_one(RobotPanel), self.rows)
        self.events = panel_rows(app, app.query_one(EventLog), self.rows)


async def drive(start: Size, resizes: tuple[Size, ...]) -> Drawn:
    """A quarter of an hour of readings, a trip over both dry subfields, then an e-stop;
    the terminal resized to each of `resizes` in turn, spread over the run (at the same
    virtual instants in every run). Returns the screen as drawn at the end."""
    field = StudyField()
    app = field.app
    async with app.run_test(size=start) as pilot:
        await until(pilot, lambda: app.connected)
        slots = iter(resizes)

        async def slot() -> None:
            size = next(slots, None)
            if size is not None:
                await pilot.resize_terminal(*size)
                await settle(pilot, app)

        await field.run(600)
        await slot()
        await field.run(300)
        await slot()
        await settle(pilot, app)
        # Asked of the engine, not with `d`: at 60 x 20 the dashboard's keys are off.
        reply = await field.engine.handle({"id": 1, "cmd": "inspect", "dry": True})
        assert reply["ok"], reply
        await field.run(7)
        await slot()
        await field.run(7)
        for size in slots:
            await pilot.resize_terminal(*size)
            await settle(pilot, app)
        await settle(pilot, app)
        await pilot.press("space")  # e-stop: a priority key, live at every size
        await until(pilot, lambda: field.engine.robot_state == "estopped")
        rows = await settle(pilot, app)
        if app.size.width >= 80 and app.size.height >= 24:
            shows_the_newest_line(app, rows)
        return Drawn(app)


def shows_the_newest_line(app: FieldwatchApp, rows: list[str]) -> None:
    """The events panel ends with the newest line of the log, after the e-stop."""
    shown = " ".join(" ".join(panel_rows(app, app.query_one(EventLog), rows)).split())
    newest = " ".join(log_text(app.state.log[-1]).plain.split())
    assert "E-STOP sent" in shown, shown
    assert shown.endswith(newest), (shown, newest)


_FRESH: dict[Size, Drawn] = {}


async def fresh(size: Size) -> Drawn:
    """What a console started at `size` draws at the end of `drive` (once per size)."""
    if size not in _FRESH:
        _FRESH[size] = await drive(size, ())
    return _FRESH[size]


def same_screen(got: list[str], want: list[str]) -> None:
    diff = "\n".join(difflib.unified_diff(want, got, "fresh start", "resized", lineterm=""))
    assert got == want, "\n" + diff


# (start, resizes): each ends at the size compared with a fresh start.
RESIZES = [
    ((120, 40), ((80, 24),)),
    ((80, 24), ((120, 40), (60, 20), (80, 24))),
    ((80, 24), ((120, 40),)),
    ((60, 20), ((100, 30), (80, 24), (120, 40))),
    ((120, 40), ((80, 24), (100, 30))),
    ((120, 40), ((60, 20),)),
]


def _name(start: Size, resizes: tuple[Size, ...]) -> str:
    return "-".join(f"{w}x{h}" for w, h in (start, *resizes))


@pytest.mark.parametrize(("start", "resizes"), RESIZES, ids=[_name(*r) for r in RESIZES])
async def test_after_any_resize_the_screen_is_what_a_fresh_start_draws(
    start: Size, resizes: tuple[Size, ...]
) -> None:
    drawn = await drive(start, resizes)
    end = resizes[-1]
    assert drawn.size == end and len(drawn.rows) == end[1]
    same_screen(drawn.rows, (await fresh(end)).rows)
    if drawn.dashboard:
        assert not split_units(drawn.robot), drawn.robot
        assert not split_units(drawn.events), drawn.events


async def test_below_80x24_a_one_line_notice_and_the_estop_still_works() -> None:
    field = StudyField()
    app = field.app
    async with app.run_test(size=(60, 20)) as pilot:
        await until(pilot, lambda: app.connected)
        await field.run(30)
        rows = await settle(pilot, app)
        assert rows[0].strip() == "fieldwatch needs 80 x 24; this terminal is 60 x 20"
        assert all(not row.strip() for row in rows[1:]), rows
        await pilot.press("space")
        await until(pilot, lambda: field.engine.robot_state == "estopped")
        for size, notice in (
            ((79, 24), "this terminal is 79 x 24"),
            ((80, 23), "this terminal is 80 x 23"),
        ):
            await pilot.resize_terminal(*size)
            rows = await settle(pilot, app)
            assert rows[0].strip().endswith(notice) and not "".join(rows[1:]).strip()
        await pilot.resize_terminal(80, 24)
        rows = await settle(pilot, app)
        text = "\n".join(rows)
        assert "fieldwatch needs" not in text
        for title in ("Sensors (5)", "Field map", "Robot", "Events", "E-STOPPED"):
            assert title in text
        shows_the_newest_line(app, rows)


@pytest.mark.parametrize("size", [(80, 24), (100, 30)])
async def test_no_number_is_wrapped_apart_from_its_unit_on_the_study_field(size: Size) -> None:
    drawn = await fresh(size)
    text = "\n".join(drawn.rows)
    assert "inspected: false-alarm" in text and "Mission  #1 S2, S4" in text
    assert not split_units(drawn.robot), drawn.robot
    assert not split_units(drawn.events), drawn.events


async def test_no_number_is_wrapped_apart_from_its_unit_at_the_edge(
    fake_engine: FakeEngine,
) -> None:
    # Lines whose unit falls just past the panel's edge at 80 x 24 (a scripted engine:
    # the real one cannot be made to say exactly this).
    snap = fake_engine.snap
    snap["robot"]["mission"] = {
        "id": 3,
        "subfields": ["S1", "S2"],
        "leg": 10,
        "legs": 12,
        "path": [[10, 7], [9, 7]],
        "driven": [[10, 7]],
        "viewpoints": [[5, 7]],
    }
    snap["robot"]["state"] = "driving"
    snap["robot"]["command"] = {"op": "rotate", "deg": -124.0}
    app = FieldwatchApp(fake_engine.client, ConsoleOptions(target="test engine", tick_s=0.02))
    async with app.run_test(size=(80, 24)) as pilot:
        await until(pilot, lambda: app.connected)
        fake_engine.emit(
            event(
                "inspection",
                5,
                subfield="S2",
                verdict="false-alarm",
                mean_vwc_pct=33.5,
                sensor_vwc_pct=15.6,
            )
        )
        await until(pilot, lambda: "S2 inspected" in screen_text(app))
        rows = await settle(pilot, app)
        robot = panel_rows(app, app.query_one(RobotPanel), rows)
        events = panel_rows(app, app.query_one(EventLog), rows)
        assert any("rotate -124°" in line for line in robot), robot
        assert any("33.5 %" in line for line in events), events
        assert not split_units(robot) and not split_units(events), (robot, events)
