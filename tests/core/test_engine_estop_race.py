"""An e-stop that crosses the last move's completion still leaves the robot e-stopped."""

from __future__ import annotations

from pathlib import Path

from test_engine import DOCK, make_rig
from test_engine_fixtures import wait_for

from core.devices import MoveOutcome
from core.motion import Command


async def test_estop_arriving_as_the_final_move_completes_holds_until_reset(
    tmp_path: Path,
) -> None:
    rig = await make_rig(tmp_path)
    real_move = rig.robot.move
    fired: list[bool] = []

    async def move(command: Command) -> MoveOutcome:
        outcome = await real_move(command)
        # The operator's e-stop arrives while the completed move's reply is on its way: the
        # robot did finish, but from now on nothing may move until reset.
        last = rig.engine.robot_state == "returning" and rig.robot.cell() == DOCK
        if last and outcome.completed and not fired:
            fired.append(True)
            await rig.engine.estop()
        return outcome

    rig.robot.move = move  # type: ignore[method-assign]
    assert (await rig.engine.handle({"cmd": "inspect", "subfield": "S3", "quick": True}))["ok"]
    await wait_for(lambda: bool(fired) and not rig.engine.busy, rig.clock)
    await rig.settle(5.0)
    assert rig.engine.robot_state == "estopped"
    refused = await rig.engine.handle({"id": 2, "cmd": "inspect", "subfield": "S1"})
    assert not refused["ok"] and "e-stop" in refused["error"]
    assert (await rig.engine.handle({"id": 3, "cmd": "reset"}))["ok"]
    assert rig.engine.robot_state == "idle"
