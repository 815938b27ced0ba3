"""The `fieldwatch` command line: parses arguments and maps errors to exit statuses.

Exit status 0 on success, 2 for bad input (`core.errors.InputError` or a malformed
argument) with one line on stderr, 1 for any other failure, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from importlib import import_module

from console import lifecycle
from core.errors import FieldwatchError, InputError

# Subcommand modules under console.commands, in the order `--help` lists them.
COMMANDS = (
    "tui",
    "serve",
    "field_map",
    "plan",
    "moisture",
    "calibrate",
    "sensors",
    "robot",
    "ports",
    "export",
)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors, so bad arguments read like every other bad input."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="fieldwatch",
        description="Soil-moisture monitoring with sparse sensors and an inspection robot.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        import_module(f"console.commands.{name}").add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    run = getattr(args, "run", None)
    if run is None:
        # `fieldwatch` alone is `fieldwatch console`: what a newcomer sees first.
        args = parser.parse_args(["console"])
        run = args.run
    try:
        try:
            return int(run(args) or 0)
        except BaseException:
            # Last resort: whatever escaped, no robot of this process is left driving.
            lifecycle.halt_all()
            raise
    except InputError as exc:
        print(f"fieldwatch: error: {exc}", file=sys.stderr)
        return 2
    except FieldwatchError as exc:
        print(f"fieldwatch: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
