"""`fieldwatch moisture`: soil image(s) -> volumetric water content (not built yet)."""

from __future__ import annotations

import argparse

from core.errors import FieldwatchError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("moisture", help="soil image(s) -> volumetric water content")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    raise FieldwatchError("`fieldwatch moisture` is not built yet")
