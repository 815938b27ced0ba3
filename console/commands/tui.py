"""`fieldwatch console`: the operator console, in-process or attached to `fieldwatch serve`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from core.errors import FieldwatchError, InputError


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
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if not (sys.stdin.isatty() and sys.stdout.isatty()):
        raise FieldwatchError("the console needs a terminal (for scripts: fieldwatch serve)")
    app = build_app(args)
    app.run()
    return int(app.return_code or 0)


def build_app(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """The console app the arguments ask for (not yet running)."""
    from console.app import ConsoleOptions, FieldwatchApp

    if args.attach:
        from console.service import SocketClient

        path = str(args.attach)
        if not Path(path).exists():
            # Not fatal: the console waits for the service and says so.
            pass
        return FieldwatchApp(
            lambda: SocketClient(path),
            ConsoleOptions(target=f"attached to {path}", reconnect=True),
        )
    if args.config is not None and not Path(args.config).is_file():
        raise InputError(f"config file not found: {args.config}")
    raise FieldwatchError("the in-process engine is not available yet")
