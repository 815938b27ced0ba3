"""`fieldwatch map` end to end in a subprocess: render, summary, JSON, exit codes, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from hardware.sim.aerial_image import paper_scene, pose_on_path, render_aerial


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "console", "map", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.fixture(scope="module")
def photo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    scene = paper_scene(
        robot=pose_on_path(paper_scene(), 0.6),
        zoom=0.6,
        rotation_deg=12,
        tilt_deg=10,
        noise_sigma=5,
        clutter=1,
        jpeg_quality=85,
    )
    image, truth = render_aerial(scene)
    path = tmp_path_factory.mktemp("aerial") / "field.jpg"
    cv2.imwrite(str(path), image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    return path, truth


def test_text_render_and_summary(photo: tuple[Path, object]) -> None:
    path, truth = photo
    out = run_cli(str(path))
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    grid = lines[:32]
    assert all(len(line) == 40 for line in grid)
    assert set("".join(grid)) <= set(".#12345R")
    assert sum(line.count("R") for line in grid) == 1
    r = next(i for i, line in enumerate(grid) if "R" in line)
    c = grid[r].index("R")
    assert (r, c) == (int(truth.robot.y_mm // 50), int(truth.robot.x_mm // 50))
    # Corner cells are soil of S1, S2, S4, S5; the middle is S3.
    assert (grid[0][0], grid[0][-1], grid[-1][0], grid[-1][-1], grid[16][20]) == tuple("12453")
    text = out.stdout
    assert "grid 32 x 40 cells of 50 mm" in text
    for k in range(1, 6):
        assert f"S{k}" in text
    assert "viewpoints" in text and "(marker)" in text
    assert out.stderr == ""


def test_json_document(photo: tuple[Path, object]) -> None:
    path, truth = photo
    out = run_cli(str(path), "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)  # exactly one document
    assert doc["rows"] == 32 and doc["cols"] == 40
    assert doc["cell_mm"] == 50 and doc["field_mm"] == [2000, 1600]
    assert len(doc["navigable"]) == 32 and all(len(r) == 40 for r in doc["navigable"])
    assert set("".join(doc["navigable"])) == {"0", "1"}
    assert len(doc["soil"]) == 32 and set("".join(doc["soil"])) <= set("012345")
    assert [s["id"] for s in doc["subfields"]] == ["S1", "S2", "S3", "S4", "S5"]
    for s in doc["subfields"]:
        assert len(s["centroid"]) == 2 and s["viewpoints"] and s["cells"]
        for r, c in s["viewpoints"]:
            assert doc["navigable"][r][c] == "1"
    robot = doc["robot"]
    assert robot["cell"] == [int(truth.robot.y_mm // 50), int(truth.robot.x_mm // 50)]
    assert abs(robot["heading_deg"] - truth.robot.heading_deg) < 3
    assert np.abs(np.array(doc["corners_px"]) - truth.corners_px).max() < 3
    assert doc["dock"] is not None and doc["navigable"][doc["dock"][0]][doc["dock"][1]] == "1"
    assert doc["sensors"] == {}


def test_options_change_the_grid(photo: tuple[Path, object]) -> None:
    path, _truth = photo
    out = run_cli(
        str(path), "--json", "--cell-mm", "100", "--robot-mm", "100", "--dock", "1000,1500"
    )
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert (doc["rows"], doc["cols"], doc["cell_mm"]) == (16, 20, 100)
    assert doc["dock"] == [15, 10]
    strict = json.loads(run_cli(str(path), "--json", "--threshold", "254").stdout)
    # Nothing is path any more, except under the robot, which stands where it stands.
    free = [
        (r, c) for r, row in enumerate(strict["navigable"]) for c, v in enumerate(row) if v == "1"
    ]
    assert free == [tuple(strict["robot"]["cell"])]


def test_dock_pose_without_marker(tmp_path: Path) -> None:
    image, _truth = render_aerial(paper_scene(zoom=0.6))
    path = tmp_path / "empty.png"
    cv2.imwrite(str(path), image)
    none = run_cli(str(path))
    assert "robot: no marker seen" in none.stdout and "R" not in none.stdout.split("\n. ")[0]
    docked = run_cli(str(path), "--dock", "1000,1450")
    assert "robot: cell (29, 20) at (1000, 1450) mm, heading 90.0 deg (dock)" in docked.stdout
    assert "dock: (29, 20)" in docked.stdout


def test_save_images(photo: tuple[Path, object], tmp_path: Path) -> None:
    path, truth = photo
    out = tmp_path / "debug" / "map"
    result = run_cli(str(path), "--save-images", str(out))
    assert result.returncode == 0, result.stderr
    rectified = cv2.imread(str(out / "rectified.png"), cv2.IMREAD_UNCHANGED)
    mask = cv2.imread(str(out / "path.png"), cv2.IMREAD_UNCHANGED)
    outline = cv2.imread(str(out / "outline.jpg"))
    assert rectified.shape == mask.shape == (320, 400)  # 2000 x 1600 mm at 5 mm/px
    assert outline.shape == cv2.imread(str(path)).shape
    # The path mask agrees with the true path, away from its edges.
    true_path = truth.path_mask(5.0)
    core = truth.clearance_mm(np.array([[1360.0, 380.0], [640.0, 1220.0]]))
    assert (core > 50).all()
    assert mask[380 // 5, 1360 // 5] == 255 and mask[1220 // 5, 640 // 5] == 255
    assert ((mask > 0) == true_path).mean() > 0.97
    # The outline is drawn in red along the true field edge.
    x, y = ((truth.corners_px[0] + truth.corners_px[1]) / 2).round().astype(int)
    b, g, r = outline[y, x].astype(int)
    assert r > 150 and g < 100 and b < 100


def test_save_images_to_an_impossible_directory(photo: tuple[Path, object], tmp_path: Path) -> None:
    path, _truth = photo
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    one_line_error(run_cli(str(path), "--save-images", str(blocker / "sub")), 2, "cannot")


def test_other_field_size(tmp_path: Path) -> None:
    image, _truth = render_aerial(paper_scene(field_mm=(3000.0, 1200.0), zoom=0.75))
    path = tmp_path / "wide.png"
    cv2.imwrite(str(path), image)
    doc = json.loads(run_cli(str(path), "--json", "--field-mm", "3000x1200").stdout)
    assert (doc["rows"], doc["cols"], doc["field_mm"]) == (24, 60, [3000, 1200])


def one_line_error(out: subprocess.CompletedProcess[str], status: int, *words: str) -> None:
    assert out.returncode == status, (out.returncode, out.stderr)
    assert out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert "Traceback" not in out.stderr
    for word in words:
        assert word in lines[0]


def test_missing_image(tmp_path: Path) -> None:
    one_line_error(run_cli(str(tmp_path / "nope.png")), 2, "nope.png", "no such")


def test_unreadable_image(tmp_path: Path) -> None:
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"this is no jpeg")
    one_line_error(run_cli(str(bad)), 2, "bad.jpg", "not a readable image")


def test_no_field_in_image(tmp_path: Path) -> None:
    blank = tmp_path / "lawn.png"
    cv2.imwrite(str(blank), np.full((480, 640, 3), (60, 140, 80), np.uint8))
    one_line_error(run_cli(str(blank)), 2, "no field")
    one_line_error(run_cli(str(blank), "--json"), 2, "no field")


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (["--field-mm", "2000"], "--field-mm"),
        (["--field-mm", "0x1600"], "--field-mm"),
        (["--field-mm", "axb"], "--field-mm"),
        (["--cell-mm", "-5"], "--cell-mm"),
        (["--cell-mm", "abc"], "--cell-mm"),
        (["--min-white", "2"], "--min-white"),
        (["--threshold", "300"], "--threshold"),
        (["--dock", "12"], "--dock"),
    ],
)
def test_malformed_options(photo: tuple[Path, object], args: list[str], word: str) -> None:
    path, _truth = photo
    one_line_error(run_cli(str(path), *args), 2, word)


def test_cell_smaller_than_a_pixel_is_an_input_error(photo: tuple[Path, object]) -> None:
    path, _truth = photo
    one_line_error(run_cli(str(path), "--cell-mm", "2"), 2, "cell size")


# -- the tape, pinch points and sensors --------------------------------------------------------


@pytest.fixture(scope="module")
def paper_photo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The paper's field as the paper lays it out: the path meets the tape at each vertex."""
    image, _truth = render_aerial(paper_scene())
    path = tmp_path_factory.mktemp("paper") / "field.png"
    cv2.imwrite(str(path), image)
    return path


def test_the_paper_field_is_one_piece_with_the_tape_as_ground(paper_photo: Path) -> None:
    out = run_cli(str(paper_photo))
    assert out.returncode == 0, out.stderr
    assert "tape: 50 mm wide; edge overhang 50 mm" in out.stdout
    assert "!" not in "".join(out.stdout.splitlines()[:32])
    doc = json.loads(run_cli(str(paper_photo), "--json").stdout)
    assert doc["pinch_points"] == [] and doc["tape_mm"] == pytest.approx(50.0, abs=1.5)
    assert doc["edge_overhang_mm"] == doc["tape_mm"] and doc["robot_needs_mm"] == 170.0


def test_with_the_edge_a_wall_the_vertices_are_pinch_points(paper_photo: Path) -> None:
    out = run_cli(str(paper_photo), "--edge-overhang-mm", "0")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    grid = lines[:32]
    marks = {(r, c) for r, line in enumerate(grid) for c, ch in enumerate(line) if ch == "!"}
    assert "! too narrow" in lines[32]
    doc = json.loads(run_cli(str(paper_photo), "--edge-overhang-mm", "0", "--json").stdout)
    pinches = doc["pinch_points"]
    assert doc["edge_overhang_mm"] == 0.0 and len(pinches) == 4
    assert all(set(p) == {"x_mm", "y_mm", "width_mm"} for p in pinches)
    # One at each vertex (edge midpoints), each marked on the map in its cell.
    for x, y in ((1000, 0), (2000, 800), (1000, 1600), (0, 800)):
        p = min(pinches, key=lambda p: abs(p["x_mm"] - x) + abs(p["y_mm"] - y))
        assert abs(p["x_mm"] - x) <= 110 and abs(p["y_mm"] - y) <= 110
        assert (int(p["y_mm"] // 50), int(p["x_mm"] // 50)) in marks
    assert len(marks) == 4
    text = out.stdout
    assert text.count("pinch point: ") == 4 and "the robot needs 170 mm" in text


def test_a_negative_overhang_is_a_one_line_error(paper_photo: Path) -> None:
    one_line_error(run_cli(str(paper_photo), "--edge-overhang-mm", "-5"), 2, "--edge-overhang-mm")


def _sensor_config(tmp_path: Path, positions: dict[str, tuple[float, float]]) -> Path:
    text = '[field]\ncamera = "sim"\n[robot]\nport = "sim"\n[network]\nport = "sim"\n'
    for k in range(1, 6):
        text += f'[[sensors]]\nsubfield = "S{k}"\nnode = "0013A20041A7000{k}"\n'
        if f"S{k}" in positions:
            x, y = positions[f"S{k}"]
            text += f'position_mm = [{x}, {y}]\nname = "bed {k}"\n'
    path = tmp_path / "fw.toml"
    path.write_text(text, encoding="utf-8")
    return path


BEDS = {"S1": (300, 250), "S2": (1700, 250), "S3": (1000, 800), "S4": (300, 1350)}


def test_with_a_config_the_sensors_are_listed_by_subfield(
    paper_photo: Path, tmp_path: Path
) -> None:
    cfg = _sensor_config(tmp_path, BEDS)
    out = run_cli(str(paper_photo), "--config", str(cfg))
    assert out.returncode == 0, out.stderr
    assert '0013A20041A70002 AD1 -> S2 "bed 2"  at (1700, 250) mm, cell (5, 34)' in out.stdout
    assert "0013A20041A70005 AD1 -> S5  position not given" in out.stdout
    doc = json.loads(run_cli(str(paper_photo), "--config", str(cfg), "--json").stdout)
    assert doc["sensors"] == {"S1": [5, 6], "S2": [5, 34], "S3": [16, 20], "S4": [27, 6]}
    by_node = {s["node"]: s for s in doc["sensor_map"]}
    assert by_node["0013A20041A70003"]["name"] == "bed 3"
    assert by_node["0013A20041A70005"]["position_mm"] is None


def test_a_sensor_in_the_wrong_subfield_is_a_one_line_error(
    paper_photo: Path, tmp_path: Path
) -> None:
    cfg = _sensor_config(tmp_path, {**BEDS, "S4": (1700, 1350)})
    one_line_error(
        run_cli(str(paper_photo), "--config", str(cfg)),
        2,
        "sensors[3] (node 0013A20041A70004) at (1700, 1350) mm",
        "lies in subfield S5",
    )
    cfg = _sensor_config(tmp_path, {**BEDS, "S1": (500, 400)})  # on the path
    one_line_error(
        run_cli(str(paper_photo), "--config", str(cfg)),
        2,
        "(500, 400) mm",
        "outside every subfield",
    )
