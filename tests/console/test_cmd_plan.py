"""`fieldwatch plan` run as a program on generated aerial photos, checked against ground truth."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path

import cv2
import networkx as nx
import numpy as np
import pytest

from core.aerial import AerialParams, build_field_map
from core.grid import FieldMap, Pose
from core.imageio import read_image
from core.motion import command_from_dict, replay
from hardware.sim.aerial_image import AerialTruth, paper_scene, pose_on_path, render_aerial

REPO = Path(__file__).resolve().parents[2]


def grid_graph(grid: np.ndarray, connectivity: int) -> nx.Graph:
    """The map's move graph built here, independently: a diagonal needs both side cells free."""
    g = nx.Graph()
    free = {(int(r), int(c)) for r, c in np.argwhere(grid)}
    g.add_nodes_from(free)
    for r, c in free:
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            if (r + dr, c + dc) not in free:
                continue
            if dr and dc and connectivity == 4:
                continue
            if dr and dc and not {(r + dr, c), (r, c + dc)} <= free:
                continue
            g.add_edge((r, c), (r + dr, c + dc))
    return g


def valid_step(grid: np.ndarray, a, b, connectivity: int) -> bool:
    dr, dc = b[0] - a[0], b[1] - a[1]
    if max(abs(dr), abs(dc)) != 1 or not grid[a] or not grid[b]:
        return False
    if dr and dc:
        return connectivity == 8 and bool(grid[a[0] + dr, a[1]] and grid[a[0], a[1] + dc])
    return True


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "console", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )


def cut_path(image: np.ndarray, truth: AerialTruth, centres_mm, radius_mm: float) -> np.ndarray:
    """Paint soil-coloured discs across the path (in field mm), cutting the loop."""
    out = image.copy()
    a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    for cx, cy in centres_mm:
        ring = np.stack([cx + radius_mm * np.cos(a), cy + radius_mm * np.sin(a)], 1)
        px = cv2.perspectiveTransform(ring.reshape(-1, 1, 2), truth.mm_to_px).reshape(-1, 2)
        cv2.fillPoly(out, [np.round(px).astype(np.int32)], (45, 78, 118))
    return out


@pytest.fixture(scope="module")
def photos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, AerialTruth | None]]:
    folder = tmp_path_factory.mktemp("aerial")
    base = paper_scene()
    robot = pose_on_path(base, 0.3)
    made = {
        "robot": render_aerial(
            paper_scene(zoom=0.6, tilt_deg=12, rotation_deg=10, robot=robot, noise_sigma=3, seed=2)
        ),
        "dock": render_aerial(paper_scene(zoom=0.6, rotation_deg=-20, light_gradient=0.3, seed=6)),
        "wide": render_aerial(
            paper_scene(field_mm=(3000.0, 1200.0), zoom=0.75, rotation_deg=-10, seed=11)
        ),
    }
    img, truth = made["dock"]
    # Cut the rhombus loop on its top-right and bottom-left sides: two halves.
    made["cut"] = (cut_path(img, truth, [(1450.0, 450.0), (550.0, 1150.0)], 230.0), truth)
    out: dict[str, tuple[Path, AerialTruth | None]] = {}
    for name, (image, truth) in made.items():
        path = folder / f"{name}.png"
        assert cv2.imwrite(str(path), image)
        out[name] = (path, truth)
    blank = folder / "blank.png"
    assert cv2.imwrite(str(blank), np.full((480, 640, 3), 180, np.uint8))
    out["blank"] = (blank, None)
    garbage = folder / "garbage.png"
    garbage.write_bytes(b"this is not a PNG file")
    out["garbage"] = (garbage, None)
    return out


def the_map(photo: Path, **params: object) -> FieldMap:
    # The same pipeline in-process: the CLI's path is then checked on that grid.
    return build_field_map(read_image(photo), AerialParams(**params))  # type: ignore[arg-type]


def plan_json(*args: str) -> dict:
    out = run_cli("plan", *args, "--json")
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("\n") == 1
    return json.loads(out.stdout)


def check_document(doc: dict, fmap: FieldMap, connectivity: int = 8) -> None:
    path = [tuple(c) for c in doc["path"]]
    assert path[0] == tuple(doc["from"]) and path[-1] == tuple(doc["to"])
    if not doc["smoothed"]:
        grid = fmap.navigable
        assert all(valid_step(grid, a, b, connectivity) for a, b in itertools.pairwise(path))
        graph = grid_graph(grid, connectivity)
        assert doc["moves"] == nx.shortest_path_length(graph, path[0], path[-1]) == len(path) - 1
    commands = [command_from_dict(c) for c in doc["commands"]]
    x, y = fmap.cell_center_mm(path[0])
    end = replay(Pose(x, y, doc["start_heading_deg"]), commands)
    gx, gy = fmap.cell_center_mm(path[-1])
    # Commands are rounded to a micrometre in JSON.
    assert (end.x_mm, end.y_mm) == pytest.approx((gx, gy), abs=1e-3)
    lengths = sum(np.hypot(a[0] - b[0], a[1] - b[1]) for a, b in itertools.pairwise(path))
    assert doc["length_mm"] == pytest.approx(lengths * fmap.cell_mm, abs=1e-3)


def test_from_robot_to_subfields(photos) -> None:
    photo, truth = photos["robot"]
    fmap = the_map(photo)
    graph = grid_graph(fmap.navigable, 8)
    true_cell = fmap.cell_at_mm(truth.robot.x_mm, truth.robot.y_mm)
    for sid in ("S1", "S3", "S5"):  # a corner, the centre, the far corner
        doc = plan_json(str(photo), "--from", "robot", "--to", sid)
        assert doc["from_source"] == "marker"
        assert max(abs(a - b) for a, b in zip(doc["from"], true_cell, strict=True)) <= 1
        assert abs(((doc["start_heading_deg"] - truth.robot.heading_deg + 180) % 360) - 180) < 5
        assert doc["subfield"] == sid and doc["snapped"] is False
        viewpoints = {tuple(v) for v in fmap.subfield(sid).viewpoints}
        assert tuple(doc["to"]) in viewpoints
        start = tuple(doc["from"])
        assert doc["moves"] == min(
            nx.shortest_path_length(graph, start, v)
            for v in viewpoints
            if nx.has_path(graph, start, v)
        )
        check_document(doc, fmap)
        # Every cell of the route lies on the real path of the photo.
        centres = np.array([fmap.cell_center_mm(tuple(c)) for c in doc["path"]])
        assert (truth.centre_line_distance_mm(centres) < truth.path_mm / 2).all()


def test_default_start_is_the_robot_and_commands_are_ops(photos) -> None:
    photo, _ = photos["robot"]
    doc = plan_json(str(photo), "--to", "s3")
    assert doc["from_source"] == "marker"
    assert set(doc) >= {"path", "moves", "length_mm", "commands", "from", "to", "snapped"}
    for c in doc["commands"]:
        assert (c["op"], set(c)) in {("rotate", {"op", "deg"}), ("forward", {"op", "mm"})}


def test_dock_when_no_marker(photos) -> None:
    photo, _ = photos["dock"]
    fmap = the_map(photo)
    assert fmap.robot is None
    doc = plan_json(str(photo), "--from", "robot", "--to", "S2")
    assert doc["from_source"] == "dock"
    assert tuple(doc["from"]) == fmap.dock
    assert doc["start_heading_deg"] == AerialParams().dock_heading_deg
    check_document(doc, fmap)


def test_cell_to_cell_four_connected_and_smooth(photos) -> None:
    photo, _ = photos["dock"]
    fmap = the_map(photo)
    a, b = fmap.dock, fmap.subfield("S1").viewpoints[0]
    arg_a, arg_b = f"{a[0]},{a[1]}", f"{b[0]},{b[1]}"
    doc4 = plan_json(str(photo), "--from", arg_a, "--to", arg_b, "--connectivity", "4")
    assert doc4["connectivity"] == 4
    check_document(doc4, fmap, connectivity=4)
    doc8 = plan_json(str(photo), "--from", arg_a, "--to", arg_b, "--heading", "90")
    check_document(doc8, fmap)
    assert doc8["moves"] <= doc4["moves"]
    smooth = plan_json(str(photo), "--from", arg_a, "--to", arg_b, "--smooth", "--heading", "90")
    assert smooth["smoothed"] is True
    assert smooth["moves"] == doc8["moves"]
    assert len(smooth["path"]) < len(doc8["path"])
    assert smooth["length_mm"] < doc8["length_mm"]
    check_document(smooth, fmap)


def test_max_leg(photos) -> None:
    photo, _ = photos["dock"]
    doc = plan_json(str(photo), "--to", "S4", "--smooth", "--max-leg-mm", "120")
    assert all(c["mm"] <= 120 + 1e-6 for c in doc["commands"] if c["op"] == "forward")
    check_document(doc, the_map(photo))


def test_goal_on_soil_snaps_only_when_asked(photos) -> None:
    photo, _ = photos["dock"]
    fmap = the_map(photo)
    soil = fmap.subfield("S3").centroid
    goal = f"{round(soil[0])},{round(soil[1])}"
    out = run_cli("plan", str(photo), "--to", goal, "--json")
    assert out.returncode == 2 and out.stdout == ""
    assert len(out.stderr.strip().splitlines()) == 1
    assert "not navigable" in out.stderr
    doc = plan_json(str(photo), "--to", goal, "--snap")
    assert doc["snapped"] is True
    assert doc["snapped_from"] == [round(soil[0]), round(soil[1])]
    assert fmap.navigable[tuple(doc["to"])]
    check_document(doc, fmap)


def test_field_size_options(photos) -> None:
    photo, truth = photos["wide"]
    doc = plan_json(
        str(photo), "--field-mm", "3000x1200", "--cell-mm", "60", "--robot-mm", "150", "--to", "S3"
    )
    assert doc["cell_mm"] == 60.0
    fmap = the_map(photo, field_mm=(3000.0, 1200.0), cell_mm=60.0, robot_mm=150.0)
    assert fmap.shape == (20, 50)
    check_document(doc, fmap)
    centres = np.array([fmap.cell_center_mm(tuple(c)) for c in doc["path"]])
    assert (truth.centre_line_distance_mm(centres) < truth.path_mm / 2).all()


def one_line_error(*args: str) -> str:
    out = run_cli("plan", *args)
    assert out.returncode == 2, (out.returncode, out.stderr)
    assert out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert "Traceback" not in out.stderr
    return lines[0]


def test_unreachable_goal(photos) -> None:
    photo, _ = photos["cut"]
    fmap = the_map(photo)
    graph = grid_graph(fmap.navigable, 8)
    free = np.argwhere(fmap.navigable)
    # Nearest navigable cells to the rhombus's right and left corners.
    right = tuple(free[np.argmin(((free - [16, 37]) ** 2).sum(1))])
    left = tuple(free[np.argmin(((free - [16, 2]) ** 2).sum(1))])
    assert not nx.has_path(graph, right, left)  # the photo really is cut
    line = one_line_error(
        str(photo), "--from", f"{right[0]},{right[1]}", "--to", f"{left[0]},{left[1]}"
    )
    assert "cannot be reached" in line


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("missing.png", "--to", "S1"), "no such image file"),
        (("@garbage", "--to", "S1"), "not a readable image"),
        (("@blank", "--to", "S1"), "no field found"),
        (("@dock", "--to", "S9"), "unknown subfield S9"),
        (("@dock", "--to", "1;2"), "expected R,C or a subfield"),
        (("@dock", "--from", "a,b", "--to", "S1"), "expected R,C or robot"),
        (("@dock", "--to", "0,0"), "goal (0, 0) is not navigable"),
        (("@dock", "--from", "99,1", "--to", "S1"), "start (99, 1) is off the grid"),
        (("@dock", "--to", "S1", "--connectivity", "6"), "invalid choice"),
        (("@dock", "--to", "S1", "--field-mm", "2000by1600"), "WIDTHxHEIGHT"),
        (("@dock", "--to", "S1", "--cell-mm", "-5"), "greater than 0"),  # the config's own words
        (("@dock",), "--to"),
    ],
)
def test_bad_input_is_one_line_status_2(photos, args, expected) -> None:
    resolved = [str(photos[a[1:]][0]) if a.startswith("@") else a for a in args]
    assert expected in one_line_error(*resolved)


def test_text_output_draws_the_path_and_lists_commands(photos) -> None:
    photo, _ = photos["robot"]
    doc = plan_json(str(photo), "--to", "S4")
    out = run_cli("plan", str(photo), "--to", "S4")
    assert out.returncode == 0, out.stderr
    fmap = the_map(photo)
    rows, cols = fmap.shape
    lines = out.stdout.splitlines()
    grid = lines[:rows]
    assert all(len(line) == cols for line in grid)
    robot_cell = tuple(doc["from"])
    for r, c in doc["path"]:
        assert grid[r][c] == ("R" if (r, c) == robot_cell else "*")
    # Nothing else is marked as path.
    assert sum(line.count("*") for line in grid) == len(doc["path"]) - 1
    numbered = [line for line in lines[rows:] if line.strip()[:1].isdigit() and ". " in line]
    assert len(numbered) == len(doc["commands"])
    for line, c in zip(numbered, doc["commands"], strict=True):
        assert line.split(". ", 1)[1].startswith(c["op"])
    assert f"{doc['moves']} moves" in out.stdout


def test_configured_dock_is_the_start_without_marker(photos) -> None:
    photo, _ = photos["dock"]
    fmap = the_map(photo, dock_mm=(1000.0, 1450.0))
    doc = plan_json(str(photo), "--dock", "1000,1450", "--to", "S1")
    assert doc["from_source"] == "dock"
    assert tuple(doc["from"]) == fmap.cell_at_mm(1000.0, 1450.0)
    assert doc["start_heading_deg"] == 90.0
    check_document(doc, fmap)


def test_robot_off_the_navigable_cells_starts_from_the_nearest() -> None:
    # The unit seam: a map whose robot stands on a cell that is not navigable.
    from console.commands.plan import robot_start
    from core.grid import FieldMap as Map

    nav = np.zeros((6, 8), bool)
    nav[2, 1:7] = True
    fmap = Map(nav, 50.0, (400.0, 300.0), robot=Pose(175.0, 175.0, 30.0))  # cell (3, 3)
    cell, heading, source, moved = robot_start(fmap, AerialParams(), "marker")
    assert (cell, heading, source, moved) == ((2, 3), 30.0, "marker", (3, 3))
    on_path = Map(nav, 50.0, (400.0, 300.0), robot=Pose(175.0, 125.0, 0.0))
    assert robot_start(on_path, AerialParams(), "marker") == ((2, 3), 0.0, "marker", None)
    docked = Map(nav, 50.0, (400.0, 300.0), dock=(2, 6))
    assert robot_start(docked, AerialParams(), None) == ((2, 6), 90.0, "dock", None)


def test_an_unreachable_subfield_says_where_the_path_is_too_narrow(tmp_path: Path) -> None:
    # The case: the paper's field with the edge a wall (no overhang onto the
    # tape) splits at the vertices; from the top-left edge S2 is out of reach.
    image, _truth = render_aerial(paper_scene())
    photo = tmp_path / "field.png"
    assert cv2.imwrite(str(photo), image)
    line = one_line_error(str(photo), "--from", "8,10", "--to", "S2", "--edge-overhang-mm", "0")
    assert line.startswith("fieldwatch: error: subfield S2 cannot be reached from start (8, 10): ")
    assert "the path narrows to " in line
    assert "; the robot needs 170 mm (--robot-mm 160 + 2 x --clearance-mm 5)" in line
    assert "(--edge-overhang-mm)" in line  # the top vertex lies against the tape
    width = float(line.split("narrows to ")[1].split(" mm")[0])
    x, y = (float(v) for v in line.split(" mm at (")[1].split(") mm")[0].split(", "))
    assert abs(width - 160.0) <= 10.0 and abs(x - 1000.0) <= 50.0 and abs(y - 80.0) <= 50.0
    # With the tape as ground (the default: its measured width), the same plan succeeds.
    doc = plan_json(str(photo), "--from", "8,10", "--to", "S2")
    assert doc["subfield"] == "S2"
