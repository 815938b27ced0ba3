"""`fieldwatch map`: aerial image -> navigable grid and subfields (ASCII render or JSON)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console

from console.maprender import render_map
from console.output import print_json
from core.aerial import AerialAnalysis, AerialParams, analyse_field
from core.errors import InputError
from core.grid import FieldMap, field_map_to_dict
from core.imageio import read_image


def positive_number(text: str) -> float:
    """An argparse type: a finite number greater than zero."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return value


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be within 0..1")
    return value


def _threshold(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= value <= 255:
        raise argparse.ArgumentTypeError(f"{text!r} must be within 0..255")
    return value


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
    if not (w > 0 and h > 0 and math.isfinite(w) and math.isfinite(h)):
        raise argparse.ArgumentTypeError(f"{text!r}: width and height must be positive")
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
    d = AerialParams()
    p.add_argument("image", metavar="IMAGE", help="aerial photo of the taped field")
    p.add_argument(
        "--field-mm",
        type=field_size,
        default=d.field_mm,
        metavar="WxH",
        help="inner size of the taped field in mm (default 2000x1600)",
    )
    p.add_argument(
        "--cell-mm",
        type=positive_number,
        default=d.cell_mm,
        help="grid cell side in mm (default 50)",
    )
    p.add_argument(
        "--robot-mm",
        type=positive_number,
        default=d.robot_mm,
        help="robot footprint diameter in mm (default 160)",
    )
    p.add_argument(
        "--min-white",
        type=_fraction,
        default=d.min_white,
        help="path fraction a navigable cell needs (default 0.5)",
    )
    p.add_argument(
        "--threshold",
        type=_threshold,
        default=None,
        metavar="T",
        help="binary threshold 0..255 on the flattened grey image (default: Otsu)",
    )
    p.add_argument(
        "--mm-per-px",
        type=positive_number,
        default=d.mm_per_px,
        help="resolution of the rectified field image (default 5)",
    )
    p.add_argument(
        "--clearance-mm",
        type=float,
        default=d.clearance_mm,
        help="extra margin between robot and soil in mm (default 5)",
    )
    p.add_argument(
        "--dock",
        type=point_mm,
        default=None,
        metavar="X,Y",
        help="robot dock in field mm, its pose when no marker is seen",
    )


def params_from_args(args: argparse.Namespace) -> AerialParams:
    """The AerialParams the shared aerial options ask for."""
    return AerialParams(
        field_mm=args.field_mm,
        cell_mm=args.cell_mm,
        robot_mm=args.robot_mm,
        min_white=args.min_white,
        threshold=args.threshold,
        mm_per_px=args.mm_per_px,
        clearance_mm=args.clearance_mm,
        dock_mm=args.dock,
    )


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
        help="write what the map was built from: the photo with the field outlined, "
        "the rectified field and its path mask (PNG files in DIR)",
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


def run(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    image = read_image(args.image)
    analysis = analyse_field(image, params)
    fmap = analysis.map
    if args.save_images is not None:
        save_images(args.save_images, image, analysis)
    if args.json:
        print_json(field_map_to_dict(fmap))
        return 0
    text = render_map(fmap)
    if sys.stdout.isatty():
        Console(highlight=False).print(text)
    else:
        sys.stdout.write(text.plain + "\n")
    sys.stdout.write(summary(fmap, analysis.robot_source) + "\n")
    return 0
