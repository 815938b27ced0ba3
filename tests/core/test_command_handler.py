"""The command handler on its own: each protocol command becomes the call it names on a fake
`Controls`, with the arguments it carries, and every reply is well formed."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pytest
from test_engine_fixtures import make_field

from core.clock import ManualClock
from core.engine.commands import CommandHandler, history_messages
from core.errors import DeviceError, InputError
from core.grid import FieldMap
from core.mission import InspectionResult
from core.protocol import Message


class FakeControls:
    """Records each call the handler makes; `fail` makes the next call raise it."""

    def __init__(self) -> None:
        self.clock = ManualClock()
        self.latch_generation = 4
        self.auto_dispatch = True
        self.calls: list[tuple[str, Any]] = []
        self.fail: Exception | None = None

    def _call(self, name: str, arg: Any = None) -> None:
        self.calls.append((name, arg))
        if self.fail is not None:
            raise self.fail

    async def estop(self) -> None:
        self._call("estop")

    async def abort(self, reason: str = "aborted by operator") -> bool:
        self._call("abort")
        return True

    async def reset(self, seen: int | None = None) -> None:
        self._call("reset", seen)

    async def inspect(self, subfields: Sequence[str] | str, *, quick: bool | None = None) -> Any:
        self._call("inspect", (subfields, quick))
        return 12, ["S4"]

    async def switch_auto_dispatch(self, on: bool) -> None:
        self._call("auto_dispatch", on)
        self.auto_dispatch = on

    async def refresh_map(self) -> FieldMap:
        self._call("refresh_map")
        return make_field()

    async def return_to_dock(self) -> int:
        self._call("dock")
        return 31

    def history(self, limit: int = 50) -> list[Message]:
        self._call("history", limit)
        return [{"subfield": "S1"}] * min(limit, 2)

    def snapshot_message(self) -> Message:
        self._call("snapshot")
        return {"type": "snapshot"}


def reply(cid: Any, **fields: Any) -> Message:
    return {"type": "reply", "id": cid, "ok": True, **fields}


CASES: list[tuple[dict[str, Any], tuple[str, Any], dict[str, Any]]] = [
    ({"cmd": "estop"}, ("estop", None), {}),
    ({"cmd": "abort"}, ("abort", None), {"aborted": True}),
    ({"cmd": "reset"}, ("reset", 4), {}),  # the latch generation when it arrived
    ({"cmd": "inspect", "subfield": "S2"}, ("inspect", (["S2"], None)), {}),
    (
        {"cmd": "inspect", "subfields": ["S1", "S3"], "quick": True},
        ("inspect", (["S1", "S3"], True)),
        {},
    ),
    ({"cmd": "inspect", "dry": True}, ("inspect", ("dry", None)), {}),
    ({"cmd": "auto_dispatch", "on": False}, ("auto_dispatch", False), {"auto_dispatch": False}),
    ({"cmd": "refresh_map"}, ("refresh_map", None), {"subfields": 4}),
    ({"cmd": "history", "limit": 1}, ("history", 1), {"inspections": [{"subfield": "S1"}]}),
    ({"cmd": "history"}, ("history", 50), {"inspections": [{"subfield": "S1"}] * 2}),
    ({"cmd": "dock"}, ("dock", None), {"mission": 31}),
    ({"cmd": "snapshot"}, ("snapshot", None), {"snapshot": {"type": "snapshot"}}),
]


@pytest.mark.parametrize(("cmd", "call", "fields"), CASES)
async def test_each_command_is_its_call(
    cmd: dict[str, Any], call: tuple[str, Any], fields: dict[str, Any]
) -> None:
    controls = FakeControls()
    got = await CommandHandler(controls).handle({"id": "c1", **cmd})
    assert controls.calls == [call]
    if cmd["cmd"] == "inspect":
        fields = {"mission": 12, "merged": ["S4"]}
    assert got == reply("c1", **fields)


async def test_ping_answers_the_clocks_time_and_calls_nothing() -> None:
    controls = FakeControls()
    got = await CommandHandler(controls).handle({"id": 1, "cmd": "ping"})
    assert got == reply(1, time="2026-01-01T00:00:00.000Z") and controls.calls == []


async def test_a_reset_carries_the_generation_it_was_sent_under() -> None:
    controls = FakeControls()
    await CommandHandler(controls).handle({"cmd": "reset"}, seen_latch=2)
    assert controls.calls == [("reset", 2)]


@pytest.mark.parametrize(
    ("cmd", "error"),
    [
        ({"cmd": "inspect", "subfields": "S1"}, "list of subfield ids"),
        ({"cmd": "inspect", "subfield": "S1", "quick": 1}, '"quick"'),
        ({"cmd": "inspect"}, "inspect needs"),
        ({"cmd": "auto_dispatch", "on": 1}, '"on"'),
        ({"cmd": "history", "limit": True}, '"limit"'),
        ({"cmd": "fly"}, "unknown command 'fly'"),
        ({"cmd": None}, '"cmd" string'),
    ],
)
async def test_a_bad_command_is_refused_before_any_call(cmd: dict[str, Any], error: str) -> None:
    controls = FakeControls()
    got = await CommandHandler(controls).handle({"id": 9, **cmd})
    assert got["ok"] is False and got["id"] == 9 and error in got["error"]
    assert controls.calls == []


async def test_what_a_call_raises_becomes_the_reply() -> None:
    controls = FakeControls()
    handler = CommandHandler(controls)
    controls.fail = InputError("the robot is e-stopped: reset first")
    got = await handler.handle({"id": 5, "cmd": "dock"})
    assert got == {"type": "reply", "id": 5, "ok": False, "error": controls.fail.args[0]}
    controls.fail = DeviceError("reset failed: no answer")
    assert (await handler.handle({"cmd": "reset"}))["error"] == "reset failed: no answer"
    controls.fail = ZeroDivisionError("bug")
    got = await handler.handle({"id": 6, "cmd": "abort"})
    assert got["ok"] is False and got["error"] == "internal error: ZeroDivisionError: bug"


async def test_lines_and_ids() -> None:
    controls = FakeControls()
    handler = CommandHandler(controls)
    assert (await handler.handle_line(b'{"id": 3, "cmd": "estop"}')) == reply(3)
    assert (await handler.handle_line("[" * 100_000))["error"].startswith("malformed")
    assert (await handler.handle_line("{"))["id"] is None
    for odd in (True, [1], float("inf")):
        assert (await handler.handle({"id": odd, "cmd": "ping"}))["id"] is None
    assert controls.calls == [("estop", None)]


def test_history_messages_are_the_latest_oldest_first() -> None:
    clock = ManualClock()
    results = [
        InspectionResult(i, "S1", "ok", 30.0 + i, 30.0, 30.0, (), 25.0, clock.now() + 60 * i, 20.0)
        for i in range(4)
    ]
    got = history_messages(results, 2, clock)
    assert [m["mission"] for m in got] == [2, 3]
    assert [m["time"] for m in got] == ["2026-01-01T00:02:00.000Z", "2026-01-01T00:03:00.000Z"]
    assert history_messages(results, 0, clock) == []
