"""`fieldwatch robot`: drive the Firebird V by hand over its serial link, one action at a time."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import time
from collections.abc import Iterator
from typing import Any

from console.cli import setting
from console.output import print_json
from core.checks import positive, require
from core.devices import MoveOutcome
from core.errors import DeviceError, InputError
from core.grid import Pose
from core.motion import Forward, Rotate, command_to_dict
from core.robot import RobotSpec
from hardware.firebird import FirebirdDriver
from hardware.serialport import SerialLink
from hardware.sim.firebird_twin import FirebirdTwin

SIM = "sim"
ACTIONS = ("ping", "forward", "back", "turn", "stop", "buzz", "battery")
_NEEDS_AMOUNT = {"forward": "MM", "back": "MM", "turn": "DEG"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "robot",
        help="drive the robot by hand",
        description="Send one action to the Firebird V and report what it did. "
        "forward/back MM drive straight, turn DEG spins in place (positive: left), "
        "stop halts it, buzz sounds the buzzer, ping checks it answers, battery reads "
        "its voltage (position protocol only). Ctrl-C during a move stops the robot.",
    )
    p.add_argument("action", choices=ACTIONS, metavar="ACTION", help=" | ".join(ACTIONS))
    p.add_argument("amount", nargs="?", help="millimetres for forward/back, degrees for turn")
    p.add_argument(
        "--port", help="serial port or pyserial URL (`sim`: a simulated robot); or [robot] port"
    )
    p.add_argument(
        "--protocol",
        choices=("keypad", "position"),
        help="position: encoder firmware (docs/robot.md), the one for missions and the "
        "default, as in the config; keypad: the stock NEX/e-Yantra firmware "
        "(default: [robot] protocol of --config, else position)",
    )
    p.add_argument(
        "--baud",
        type=setting("robot.baudrate"),
        help="baud rate (default: [robot] baudrate of --config, else 9600)",
    )
    p.add_argument("--config", help="fieldwatch TOML config: [robot] port and description")
    p.add_argument(
        "--speed",
        type=setting("robot.speed_mm_s"),
        metavar="MM_S",
        help="calibrated forward speed",
    )
    p.add_argument(
        "--spin", type=setting("robot.spin_deg_s"), metavar="DEG_S", help="calibrated spin rate"
    )
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(run=run)


def _amount(args: argparse.Namespace) -> float | None:
    unit = _NEEDS_AMOUNT.get(args.action)
    if unit is None:
        if args.amount is not None:
            raise InputError(f"`robot {args.action}` takes no amount (got {args.amount!r})")
        return None
    if args.amount is None:
        raise InputError(f"`robot {args.action}` needs an amount: robot {args.action} {unit}")
    try:
        value = float(args.amount)
    except ValueError:
        raise InputError(f"{args.action}: {args.amount!r} is not a number of {unit}") from None
    if not math.isfinite(value):
        raise InputError(f"{args.action}: {args.amount!r} is not a number of {unit}")
    if args.action in ("forward", "back"):
        require(f"{args.action} distance", value, positive, InputError)
    return value


def _spec(args: argparse.Namespace) -> tuple[str | None, RobotSpec]:
    port: str | None = args.port
    spec = RobotSpec()  # the position protocol, as a config without `protocol` says
    if args.config:
        from core.config import load_config

        config = load_config(args.config)
        spec = config.robot.spec
        port = port or config.robot.port
    changes: dict[str, Any] = {}
    if args.protocol:
        changes["protocol"] = args.protocol
    if args.baud:
        changes["baudrate"] = args.baud
    for name, value in (("speed_mm_s", args.speed), ("spin_deg_s", args.spin)):
        if value is not None:
            changes[name] = value
    return port, dataclasses.replace(spec, **changes)


@contextlib.contextmanager
def _robot_port(port: str, spec: RobotSpec) -> Iterator[str]:
    if port != SIM:
        yield port
        return
    with FirebirdTwin(spec.protocol, spec=spec, start_pose=Pose(0.0, 0.0, 0.0)) as twin:
        yield twin.port


def _pose_json(pose: Pose) -> dict[str, float]:
    return {
        "x_mm": round(pose.x_mm, 1),
        "y_mm": round(pose.y_mm, 1),
        "heading_deg": round(pose.heading_deg, 2),
    }


def _move_json(outcome: MoveOutcome) -> dict[str, Any]:
    return {
        "command": command_to_dict(outcome.command),
        "done": round(outcome.done, 2),
        "completed": outcome.completed,
        "reason": outcome.reason,
    }


def run(args: argparse.Namespace) -> int:
    amount = _amount(args)
    port, spec = _spec(args)
    if not port:
        raise InputError("no robot port: give --port (or a --config with [robot] port)")
    with _robot_port(port, spec) as device:
        link = SerialLink(device, spec.baudrate, timeout_s=0.05)
        driver = FirebirdDriver(link, spec, start_pose=Pose(0.0, 0.0, 0.0))
        try:
            result = _act(driver, args.action, amount, port)
        finally:
            driver.close()
    result = {"action": args.action, "port": port, "protocol": spec.protocol, **result}
    if args.json:
        print_json(result)
    else:
        print(_describe(result))
    # A move that stopped early (deadline, stall) is a failure of the command.
    return 0 if result.get("ok", True) else 1


def _no_answer(port: str, spec: RobotSpec, what: str) -> DeviceError:
    return DeviceError(
        f"robot on {port} did not answer {what} ({spec.protocol} protocol, {spec.baudrate} baud): "
        "is it switched on, and are the radio/cable and --protocol right?"
    )


def _act(driver: FirebirdDriver, action: str, amount: float | None, port: str) -> dict[str, Any]:
    spec = driver.spec
    if action == "ping":
        t0 = time.monotonic()
        if not driver.ping():
            raise _no_answer(port, spec, "a ping")
        return {"ok": True, "round_trip_ms": round((time.monotonic() - t0) * 1000, 1)}
    if action == "stop":
        driver.stop()
        if not driver.ping():
            raise _no_answer(port, spec, "after the stop")
        return {"ok": True}
    if action == "buzz":
        if not driver.buzz(0.3):
            raise _no_answer(port, spec, "the buzzer command")
        return {"ok": True}
    if action == "battery":
        if spec.protocol != "position":
            raise InputError(
                "the keypad firmware cannot report its battery; use --protocol position"
            )
        volts = driver.battery_v()
        if volts is None:
            raise _no_answer(port, spec, "BATT?")
        return {"ok": True, "battery_v": volts}
    assert amount is not None
    if action == "forward":
        cmd: Forward | Rotate = Forward(amount)
    elif action == "back":
        cmd = Forward(-amount)
    else:
        cmd = Rotate(amount)
    try:
        outcome = driver.move(cmd)
    except KeyboardInterrupt:
        # Never leave the robot driving because the operator pressed Ctrl-C.
        with contextlib.suppress(DeviceError):
            driver.stop()
        raise
    return {"ok": outcome.completed, **_move_json(outcome), "pose": _pose_json(driver.pose)}


def _describe(result: dict[str, Any]) -> str:
    action = result["action"]
    where = f"robot on {result['port']} ({result['protocol']})"
    if action == "ping":
        return f"{where}: answers, round trip {result['round_trip_ms']} ms"
    if action == "battery":
        return f"{where}: battery {result['battery_v']:.2f} V"
    if action in ("stop", "buzz"):
        return f"{where}: {action} acknowledged"
    if result["command"]["op"] == "rotate":
        # As asked: `turn -45` is a turn of -45 degrees (to the right), not of 45.
        unit, asked = "deg", result["command"]["deg"]
    else:
        # `back 60` is sent as forward -60: the distance asked is 60.
        unit, asked = "mm", abs(result["command"]["mm"])
    state = "completed" if result["completed"] else f"stopped early ({result['reason']})"
    return f"{where}: {action} {asked:g} {unit}: did {result['done']:+.1f} {unit}, {state}"
