"""`fieldwatch map`: aerial image -> navigable grid and subfields (ASCII render or JSON)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console

from console.cli import setting
from console.maprender import render_map
from console.output import print_json
from core.aerial import AerialAnalysis, AerialParams, analyse_field
from core.checks import pair_positive, refusal
from core.config import load_config
from core.errors import InputError
from core.grid import FieldMap, field_map_to_dict
from core.imageio import read_image
from core.sensor_map import SensorPlace, match_sensors, sensor_cells


def field_size(text: str) -> tuple[float, float]:
    """`2000x1600` -> (2000.0, 1600.0): the field's inner width and height in mm."""
    parts = text.lower().replace("×", "x").split("x")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT in mm, e.g. 2000x1600")
    try:
        w, h = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not WIDTHxHEIGHT in mm, e.g. 2000x1600"
        ) from None
    problem = pair_positive((w, h))
    if problem:
        raise argparse.ArgumentTypeError(f"{text!r}: {refusal([w, h], problem)}")
    return (w, h)


def point_mm(text: str) -> tuple[float, float]:
    """`1000,1550` -> (1000.0, 1550.0): a field point (x, y) in mm."""
    parts = text.split(",")
    try:
        x, y = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not X,Y in mm, e.g. 1000,1550") from None
    return (x, y)


def add_aerial_options(p: argparse.ArgumentParser) -> None:
    """The aerial pipeline's options, shared by `fieldwatch map` and `fieldwatch plan`."""
    p.add_argument("image", metavar="IMAGE", help="aerial photo of the taped field")
    p.add_argument(
        "--field-mm",
        type=field_size,
        default=None,
        metavar="WxH",
        help="inner size of the taped field in mm (default 2000x1600)",
    )
    p.add_argument(
        "--cell-mm",
        type=setting("field.cell_mm"),
        default=None,
        help="grid cell side in mm (default 50)",
    )
    p.add_argument(
        "--robot-mm",
        type=setting("field.robot_mm"),
        default=None,
        help="robot footprint diameter in mm (default 160)",
    )
    p.add_argument(
        "--min-white",
        type=setting("field.min_white"),
        default=None,
        help="path fraction a navigable cell needs (default 0.5)",
    )
    p.add_argument(
        "--threshold",
        type=setting("field.threshold"),
        default=None,
        metavar="T",
        help="binary threshold 0..255 on the flattened grey image (default: Otsu)",
    )
    p.add_argument(
        "--mm-per-px",
        type=setting("field.mm_per_px"),
        default=None,
        help="resolution of the rectified field image (default 5)",
    )
    p.add_argument(
        "--clearance-mm",
        type=setting("field.clearance_mm"),
        default=None,
        help="extra margin between robot and soil in mm (default 5)",
    )
    p.add_argument(
        "--dock",
        type=point_mm,
        default=None,
        metavar="X,Y",
        help="robot dock in field mm, its pose when no marker is seen",
    )
    p.add_argument(
        "--edge-overhang-mm",
        type=setting("field.edge_overhang_mm"),
        default=None,
        metavar="MM",
        help="how far beyond the field's edge the robot's footprint plus clearance may reach "
        "onto the tape (default: the tape's width measured in the photo; 0: the edge is a wall)",
    )


_OPTION_FIELDS = {
    "field_mm": "field_mm",
    "cell_mm": "cell_mm",
    "robot_mm": "robot_mm",
    "min_white": "min_white",
    "threshold": "threshold",
    "mm_per_px": "mm_per_px",
    "clearance_mm": "clearance_mm",
    "dock": "dock_mm",
    "edge_overhang_mm": "edge_overhang_mm",
}
"""Shared aerial option (argparse dest) -> the AerialParams field it sets."""


def params_from_args(args: argparse.Namespace, base: AerialParams | None = None) -> AerialParams:
    """The AerialParams the shared aerial options ask for: `base` (the defaults, or a
    config's [field]) with every option given on the command line in its place."""
    given = {
        field: getattr(args, dest)
        for dest, field in _OPTION_FIELDS.items()
        if getattr(args, dest, None) is not None
    }
    return dataclasses.replace(base or AerialParams(), **given)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "map",
        help="aerial image -> navigable grid and subfields",
        description="Find the taped field in an aerial photo and print its navigable grid, "
        "subfields and robot (ASCII render and summary, or --json).",
    )
    add_aerial_options(p)
    p.add_argument(
        "--save-images",
        metavar="DIR",
        default=None,
        help="write what the map was built from, in DIR (created when missing): the photo "
        "with the field outlined (outline.jpg), the rectified field (rectified.png) and its "
        "path mask (path.png)",
    )
    p.add_argument(
        "--config",
        metavar="F",
        default=None,
        help="a fieldwatch config: its [field] settings are the defaults (options given here "
        "win), and its [[sensors]] are listed with the subfield each lies in",
    )
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(run=run)


def save_images(directory: str, image: np.ndarray, analysis: AerialAnalysis) -> None:
    """outline.jpg, rectified.png and path.png in `directory` (created when missing)."""
    out = Path(directory)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the directory ({exc.strerror})") from None
    outline = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    corners = analysis.map.corners_px
    if corners is not None:
        width = max(2, round(max(image.shape[:2]) / 500))
        pts = np.round(corners).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(outline, [pts], True, (0, 0, 255), width, cv2.LINE_AA)
        cv2.circle(outline, (int(pts[0, 0, 0]), int(pts[0, 0, 1])), 4 * width, (0, 255, 255), -1)
    for name, picture in (
        ("outline.jpg", outline),
        ("rectified.png", analysis.rectified),
        ("path.png", analysis.white),
    ):
        if not cv2.imwrite(str(out / name), picture):
            raise InputError(f"{out / name}: cannot write the image")


def summary(fmap: FieldMap, robot_source: str | None) -> str:
    """The lines under the render: grid, subfields, robot, dock."""
    rows, cols = fmap.shape
    lines = [
        f"grid {rows} x {cols} cells of {fmap.cell_mm:g} mm "
        f"(field {fmap.field_mm[0]:g} x {fmap.field_mm[1]:g} mm), "
        f"{int(fmap.navigable.sum())} navigable",
        f"{len(fmap.subfields)} subfields:",
    ]
    for s in fmap.subfields:
        lines.append(
            f"  {s.id:>4}  {len(s.cells):5d} cells  centroid ({s.centroid[0]:.1f}, "
            f"{s.centroid[1]:.1f})  {len(s.viewpoints)} viewpoints"
        )
    if fmap.robot is not None:
        cell = fmap.cell_at_mm(fmap.robot.x_mm, fmap.robot.y_mm)
        lines.append(
            f"robot: cell ({cell[0]}, {cell[1]}) at ({fmap.robot.x_mm:.0f}, "
            f"{fmap.robot.y_mm:.0f}) mm, heading {fmap.robot.heading_deg:.1f} deg "
            f"({robot_source or 'given'})"
        )
    else:
        lines.append("robot: no marker seen")
    lines.append(f"dock: {fmap.dock if fmap.dock is not None else 'none (no navigable cell)'}")
    return "\n".join(lines)


def edge_lines(analysis: AerialAnalysis) -> list[str]:
    """The tape measured, the overhang used, and every pinch point with its width."""
    fmap = analysis.map
    tape = "not measured" if analysis.tape_mm is None else f"{analysis.tape_mm:.0f} mm wide"
    lines = [f"tape: {tape}; edge overhang {analysis.edge_overhang_mm:.0f} mm"]
    need = fmap.clearance.needed_mm if fmap.clearance is not None else None
    for p in fmap.pinch_points:
        cell = fmap.cell_at_mm(p.x_mm, p.y_mm)
        lines.append(
            f"pinch point: {p.width_mm:.0f} mm wide at ({p.x_mm:.0f}, {p.y_mm:.0f}) mm, "
            f"cell ({cell[0]}, {cell[1]})"
            + (f"; the robot needs {need:.0f} mm" if need is not None else "")
        )
    return lines


def sensor_lines(places: tuple[SensorPlace, ...]) -> list[str]:
    """One line per configured sensor: node, channel -> subfield, name, position."""
    lines = ["sensors:"]
    for p in places:
        name = f' "{p.spec.name}"' if p.spec.name else ""
        if p.spec.position_mm is None:
            where = "position not given"
        else:
            x, y = p.spec.position_mm
            where = f"at ({x:g}, {y:g}) mm, cell ({p.cell[0]}, {p.cell[1]})"  # type: ignore[index]
        lines.append(f"  {p.spec.node} {p.spec.channel} -> {p.spec.subfield}{name}  {where}")
    return lines


def sensor_document(places: tuple[SensorPlace, ...]) -> list[dict]:
    """The `sensor_map` list of `map --json`."""
    return [
        {
            "sensor": p.index,
            "node": p.spec.node,
            "channel": p.spec.channel,
            "subfield": p.spec.subfield,
            "name": p.spec.name,
            "position_mm": list(p.spec.position_mm) if p.spec.position_mm else None,
            "cell": list(p.cell) if p.cell is not None else None,
        }
        for p in places
    ]


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config) if args.config is not None else None
    params = params_from_args(args, config.field.params if config else None)
    image = read_image(args.image)
    analysis = analyse_field(image, params)
    fmap = analysis.map
    places = match_sensors(fmap, config.sensors) if config else ()
    fmap = dataclasses.replace(fmap, sensors={**fmap.sensors, **sensor_cells(places)})
    if args.save_images is not None:
        save_images(args.save_images, image, analysis)
    if args.json:
        doc = field_map_to_dict(fmap)
        doc["tape_mm"] = None if analysis.tape_mm is None else round(analysis.tape_mm, 1)
        doc["edge_overhang_mm"] = round(analysis.edge_overhang_mm, 1)
        if fmap.clearance is not None:
            doc["robot_needs_mm"] = fmap.clearance.needed_mm
        if config is not None:
            doc["sensor_map"] = sensor_document(places)
        print_json(doc)
        return 0
    text = render_map(fmap)
    if sys.stdout.isatty():
        Console(highlight=False).print(text)
    else:
        sys.stdout.write(text.plain + "\n")
    lines = [summary(fmap, analysis.robot_source), *edge_lines(analysis)]
    if config is not None:
        lines += sensor_lines(places)
    sys.stdout.write("\n".join(lines) + "\n")
    return 0
