"""`fieldwatch console`: the operator console, in-process or attached to `fieldwatch serve`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from core.errors import FieldwatchError, InputError

if TYPE_CHECKING:
    from console.app import FieldwatchApp
    from console.compose import System

DEMO_SPEED = 10.0
"""How much faster than real time the built-in simulated field runs by default."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "console",
        help="operator console (TUI), on the simulated field without a config",
        description=(
            "The operator console. Without options: an engine in this process on the "
            "built-in simulated field. --config: an engine on the hardware the file "
            "describes. --attach: a client of `fieldwatch serve` (quitting never stops it)."
        ),
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument("--config", type=Path, metavar="F", help="configuration file (TOML)")
    where.add_argument(
        "--attach", metavar="SOCKET", help="control socket of a running `fieldwatch serve`"
    )
    p.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="N",
        help=f"simulated field only: run N times faster than real time (default {DEMO_SPEED:g})",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    check_args(args)
    # Before anything is built: a simulated field would start its twins for nothing.
    if not (sys.stdin.isatty() and sys.stdout.isatty()):
        raise FieldwatchError("the console needs a terminal (without one: fieldwatch serve)")
    app = build_app(args)
    app.run()
    return int(app.return_code or 0)


def check_args(args: argparse.Namespace) -> None:
    """Raise InputError for options that do not go together or make no sense."""
    if args.speed is not None and (args.attach or args.config):
        raise InputError("--speed is for the built-in simulated field (no --config, --attach)")
    if args.speed is not None and not args.speed > 0:
        raise InputError(f"--speed must be a positive number, got {args.speed:g}")
    if args.config is not None and not Path(args.config).is_file():
        raise InputError(f"config file not found: {args.config}")


def build_app(args: argparse.Namespace) -> FieldwatchApp:
    """The console app the arguments ask for (not yet running)."""
    from console.app import ConsoleOptions, FieldwatchApp
    from console.engine_client import InProcessClient

    check_args(args)
    if args.attach:
        from console.socket_client import SocketClient

        path = str(args.attach)
        return FieldwatchApp(
            lambda: SocketClient(path), ConsoleOptions(target=f"attached to {path}")
        )
    system, target = _system(args)
    return FieldwatchApp(
        lambda: InProcessClient(system.engine), ConsoleOptions(target=target), engine=system
    )


def _system(args: argparse.Namespace) -> tuple[System, str]:
    from console.compose import build_from_config, build_simulated

    if args.config is not None:
        from core.config import load_config

        config = load_config(args.config)
        return build_from_config(config), f"{args.config} (in-process)"
    speed = args.speed or DEMO_SPEED
    system = build_simulated(speed, store=False)
    if system.world is not None:
        demo_scenario(system.world)
    return system, f"simulated field ×{speed:g} (in-process)"


def demo_scenario(world: object) -> None:
    """Make something happen soon on the demo field: one subfield about to read dry, and
    a dry spot right at another one's sensor (a false alarm the robot will dismiss)."""
    subfields = list(getattr(world, "subfields", ()))
    if len(subfields) >= 2:
        world.set_moisture(subfields[1], 19.0)  # type: ignore[attr-defined]
        world.set_drying(3.0, subfields[1])  # type: ignore[attr-defined]
    if len(subfields) >= 4:
        world.dry_spot_at_sensor(subfields[3], delta_pct=-16.0)  # type: ignore[attr-defined]
