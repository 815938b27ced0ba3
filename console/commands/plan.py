"""`fieldwatch plan`: shortest path and robot commands on an aerial image (not built yet)."""

from __future__ import annotations

import argparse

from core.errors import FieldwatchError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="shortest path and robot commands on an aerial image")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    raise FieldwatchError("`fieldwatch plan` is not built yet")
