"""`fieldwatch map`: aerial image -> navigable grid and subfields (not built yet)."""

from __future__ import annotations

import argparse

from core.errors import FieldwatchError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("map", help="aerial image -> navigable grid and subfields")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    raise FieldwatchError("`fieldwatch map` is not built yet")
