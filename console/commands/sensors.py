"""`fieldwatch sensors`: live decoded sensor readings from an XBee coordinator (not built yet)."""

from __future__ import annotations

import argparse

from core.errors import FieldwatchError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sensors", help="live decoded sensor readings from an XBee coordinator")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    raise FieldwatchError("`fieldwatch sensors` is not built yet")
