"""`fieldwatch robot`: drive the robot by hand (not built yet)."""

from __future__ import annotations

import argparse

from core.errors import FieldwatchError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("robot", help="drive the robot by hand")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    raise FieldwatchError("`fieldwatch robot` is not built yet")
