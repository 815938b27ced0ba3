"""`fieldwatch export`: export stored readings, inspections or events (not built yet)."""

from __future__ import annotations

import argparse

from core.errors import FieldwatchError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export stored readings, inspections or events")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    raise FieldwatchError("`fieldwatch export` is not built yet")
