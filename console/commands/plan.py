"""`fieldwatch plan`: shortest path and robot commands on an aerial image."""

from __future__ import annotations

import argparse
import math
import re
import sys

from rich.console import Console

from console.cli import checked
from console.commands.field_map import add_aerial_options, params_from_args
from console.maprender import render_map
from console.output import print_json
from core.aerial import AerialParams, analyse_field
from core.checks import positive
from core.errors import PlanError
from core.grid import Cell, FieldMap
from core.imageio import read_image
from core.motion import Rotate, command_to_dict
from core.planner import Plan, UnreachableError, nearest_navigable, plan, trace

_CELL = re.compile(r"^\s*(-?\d+)\s*,\s*(-?\d+)\s*$")
_SUBFIELD = re.compile(r"^[sS](\d+)$")


def parse_from(text: str) -> Cell | str:
    """`R,C` or `robot`."""
    if text.strip().lower() == "robot":
        return "robot"
    m = _CELL.match(text)
    if not m:
        raise argparse.ArgumentTypeError(f"expected R,C or robot, got {text!r}")
    return (int(m.group(1)), int(m.group(2)))


def parse_to(text: str) -> Cell | str:
    """`R,C` or a subfield id `S<n>`."""
    m = _SUBFIELD.match(text.strip())
    if m:
        return f"S{int(m.group(1))}"
    m = _CELL.match(text)
    if not m:
        raise argparse.ArgumentTypeError(f"expected R,C or a subfield such as S3, got {text!r}")
    return (int(m.group(1)), int(m.group(2)))


def degrees(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected degrees, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected degrees, got {text!r}")
    return value


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help="shortest path and robot commands on an aerial image",
        description="Find the field in an aerial image, plan the shortest route between two "
        "cells (or to a subfield's nearest viewpoint) and print the robot's commands.",
    )
    add_aerial_options(p)
    p.add_argument(
        "--from",
        dest="start",
        type=parse_from,
        default="robot",
        metavar="R,C|robot",
        help="start cell, or `robot`: the marker's pose, else the dock (default: robot)",
    )
    p.add_argument(
        "--to",
        dest="goal",
        type=parse_to,
        required=True,
        metavar="R,C|S<n>",
        help="goal cell, or a subfield: its nearest viewpoint",
    )
    p.add_argument("--connectivity", type=int, choices=(8, 4), default=8)
    p.add_argument("--smooth", action="store_true", help="straight line-of-sight legs")
    p.add_argument(
        "--snap",
        action="store_true",
        help="a goal cell on soil moves to the nearest reachable navigable cell",
    )
    p.add_argument(
        "--heading",
        type=degrees,
        default=None,
        metavar="DEG",
        help="start heading (default: the marker's or the dock's with --from robot, else 0)",
    )
    p.add_argument(
        "--max-leg-mm",
        type=checked(positive),
        default=None,
        metavar="MM",
        help="split straight legs longer than this",
    )
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(run=run)


def robot_start(
    fmap: FieldMap, params: AerialParams, robot_source: str | None
) -> tuple[Cell, float, str, Cell | None]:
    """Where `--from robot` starts: (cell, heading, source, the robot's own cell if moved).

    The marker's (or configured dock's) pose, else the map's dock. A robot standing
    where its centre's cell is not navigable (at the edge of the path) starts from the
    nearest navigable cell, and the caller says so.
    """
    if fmap.robot is not None:
        cell = fmap.cell_at_mm(fmap.robot.x_mm, fmap.robot.y_mm)
        if not fmap.in_bounds(cell):
            raise PlanError(f"the robot is outside the field, at cell {list(cell)}")
        heading, source = fmap.robot.heading_deg, robot_source or "marker"
    elif fmap.dock is not None:
        cell, heading, source = (
            (int(fmap.dock[0]), int(fmap.dock[1])),
            params.dock_heading_deg,
            "dock",
        )
    else:
        raise PlanError("no robot marker in the image and no dock on the map: give --from R,C")
    if fmap.navigable[cell]:
        return cell, heading, source, None
    near = nearest_navigable(fmap.navigable, cell)
    if near is None:
        raise PlanError("no navigable cell on the map")
    return near, heading, source, cell


def run(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    analysis = analyse_field(read_image(args.image), params)
    fmap = analysis.map
    source, heading, moved_from = "cell", 0.0, None
    if args.start == "robot":
        start, heading, source, moved_from = robot_start(fmap, params, analysis.robot_source)
    else:
        start = args.start
    if args.heading is not None:
        heading = args.heading
    try:
        result = plan(
            fmap,
            start,
            args.goal,
            start_heading_deg=heading,
            connectivity=args.connectivity,
            smooth=args.smooth,
            snap=args.snap,
            max_leg_mm=args.max_leg_mm,
        )
    except UnreachableError as exc:
        # Where the path is too narrow, named in this command's own options.
        raise PlanError(exc.describe(options=True)) from None
    if args.json:
        doc = plan_document(result, fmap, start, heading, source, args)
        doc["from_moved_from"] = list(moved_from) if moved_from else None
        print_json(doc)
    else:
        _print_text(result, fmap, start, heading, source, args)
        if moved_from is not None:
            sys.stdout.write(
                f"the robot's cell {list(moved_from)} is not navigable: "
                f"planned from the nearest navigable cell {list(start)}\n"
            )
    return 0


def plan_document(
    result: Plan,
    fmap: FieldMap,
    start: Cell,
    heading: float,
    source: str,
    args: argparse.Namespace,
) -> dict:
    """The `fieldwatch plan --json` document."""
    goal = args.goal if isinstance(args.goal, str) else list(args.goal)
    return {
        "from": list(start),
        "from_source": source,
        "to": list(result.goal),
        "goal": goal,
        "subfield": result.subfield,
        "snapped": result.snapped_from is not None,
        "snapped_from": list(result.snapped_from) if result.snapped_from else None,
        "connectivity": args.connectivity,
        "smoothed": bool(args.smooth),
        "cell_mm": fmap.cell_mm,
        "start_heading_deg": heading,
        "final_heading_deg": result.final_heading_deg,
        "path": [list(c) for c in result.path],
        "moves": result.moves,
        "length_mm": round(result.length_mm, 3),
        "commands": [_rounded(command_to_dict(c)) for c in result.commands],
    }


def _rounded(d: dict) -> dict:
    # Sub-micrometre digits are float noise, not information.
    return {k: round(v, 6) if isinstance(v, float) else v for k, v in d.items()}


def _describe(c: object) -> str:
    if isinstance(c, Rotate):
        side = "left" if c.deg > 0 else "right"
        return f"rotate {c.deg:+.1f} deg ({side})"
    return f"forward {c.mm:.1f} mm"  # type: ignore[attr-defined]


def plan_summary(result: Plan, start: Cell, heading: float, source: str) -> str:
    """The lines under the render: where from and to, totals, then one line per command."""
    where = {"marker": " (robot marker)", "dock": " (dock)"}.get(source, "")
    goal = (
        f"{result.subfield} viewpoint {list(result.goal)}" if result.subfield else list(result.goal)
    )
    lines = [f"from {list(start)}{where} heading {heading:.1f} deg to {goal}"]
    if result.snapped_from is not None:
        lines.append(
            f"goal {list(result.snapped_from)} is not navigable: snapped to {list(result.goal)}"
        )
    lines.append(
        f"{result.moves} moves, {result.length_mm:.0f} mm, {len(result.commands)} commands, "
        f"final heading {result.final_heading_deg:.1f} deg"
    )
    lines.extend(f"{i:3d}. {_describe(c)}" for i, c in enumerate(result.commands, 1))
    return "\n".join(lines)


def _print_text(
    result: Plan,
    fmap: FieldMap,
    start: Cell,
    heading: float,
    source: str,
    args: argparse.Namespace,
) -> None:
    drawn = trace(result.path) if args.smooth else list(result.path)
    text = render_map(fmap, path=drawn)
    if sys.stdout.isatty():
        Console(highlight=False).print(text)
    else:
        sys.stdout.write(text.plain + "\n")
    sys.stdout.write(plan_summary(result, start, heading, source) + "\n")
