"""The e-stop latch: a reset clears only the presses it has seen (core/safety.py, the engine)."""

from __future__ import annotations

import asyncio
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st
from test_engine import make_rig

from core.safety import EstopLatch


def test_a_press_after_the_reset_was_asked_for_survives_it() -> None:
    latch = EstopLatch()
    latch.press()
    seen = latch.presses  # the operator asks for a reset now
    latch.press()  # ...and somebody presses e-stop while it is on its way
    assert not latch.release(seen) and latch.engaged
    assert latch.release(latch.presses) and not latch.engaged


@given(st.lists(st.sampled_from(["press", "reset"]), max_size=40))
def test_the_latch_is_engaged_exactly_when_the_last_event_was_a_press(events: list[str]) -> None:
    # A second model, from the operator's side: resets asked for and done at once.
    latch = EstopLatch()
    for event in events:
        if event == "press":
            latch.press()
        else:
            latch.release(latch.presses)
    assert latch.engaged == (bool(events) and events[-1] == "press")


async def test_an_estop_landing_while_the_robot_is_reset_wins(tmp_path: Path) -> None:
    rig = await make_rig(tmp_path)
    assert (await rig.engine.handle({"id": 1, "cmd": "estop"}))["ok"]
    gate = asyncio.Event()
    real_reset = rig.robot.reset

    async def slow_reset() -> None:
        await gate.wait()  # the robot takes its time to answer the reset
        await real_reset()

    rig.robot.reset = slow_reset  # type: ignore[method-assign]
    reset = asyncio.create_task(rig.engine.handle({"id": 2, "cmd": "reset"}))
    await asyncio.sleep(0)
    estop = await asyncio.wait_for(rig.engine.handle({"id": 3, "cmd": "estop"}), 5.0)
    gate.set()
    reply = await asyncio.wait_for(reset, 5.0)
    assert estop["ok"] and not reply["ok"] and "e-stop" in reply["error"]
    assert rig.engine.robot_state == "estopped" and rig.robot.estopped
    refused = await rig.engine.handle({"id": 4, "cmd": "inspect", "subfield": "S1"})
    assert not refused["ok"]
    assert (await rig.engine.handle({"id": 5, "cmd": "reset"}))["ok"]
    assert rig.engine.robot_state == "idle" and not rig.robot.estopped


async def test_a_reset_asked_for_before_an_estop_cannot_clear_it(tmp_path: Path) -> None:
    rig = await make_rig(tmp_path)
    seen = rig.engine.latch_generation  # a reset arrives (queued behind other commands)
    assert (await rig.engine.handle({"id": 1, "cmd": "estop"}))["ok"]
    reply = await rig.engine.handle({"id": 2, "cmd": "reset"}, seen_latch=seen)
    assert not reply["ok"] and rig.engine.robot_state == "estopped"


async def test_a_reset_the_robot_does_not_answer_leaves_it_e_stopped(tmp_path: Path) -> None:
    rig = await make_rig(tmp_path)
    assert (await rig.engine.handle({"id": 1, "cmd": "estop"}))["ok"]

    async def silent() -> bool:
        return False

    rig.robot.ping = silent  # type: ignore[method-assign]
    reply = await rig.engine.handle({"id": 2, "cmd": "reset"})
    assert not reply["ok"] and "does not answer" in reply["error"]
    assert rig.engine.robot_state == "estopped"  # the latch holds: not merely "fault"
