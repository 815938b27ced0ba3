"""`fieldwatch moisture` run as a program on generated soil photos and a camera source."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from hardware.sim.soil_image import render_soil

REPO = Path(__file__).resolve().parents[2]


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "console", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )


def _paper_curve(g: float) -> float:
    return 0.0544 * g * g - 14.984 * g + 996.78


@pytest.fixture(scope="module")
def photos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[float | None, Path]]:
    folder = tmp_path_factory.mktemp("photos")
    scenes = {
        "wet": (40.0, render_soil(40.0, clutter=0.2, shadows=0.1, seed=1).frame),
        "mid": (25.0, render_soil(25.0, clutter=0.1, seed=2).frame),
        "dry": (2.0, render_soil(2.0, seed=3).frame),
        "weeds": (None, render_soil(25.0, clutter=0.8, seed=4).frame),
        "black": (None, np.zeros((480, 640, 3), np.uint8)),
    }
    out = {}
    for name, (vwc, frame) in scenes.items():
        path = folder / f"{name}.png"
        assert cv2.imwrite(str(path), frame)
        out[name] = (vwc, path)
    return out


def test_json_frames_and_combined(photos: dict) -> None:
    names = ["wet", "mid", "dry", "weeds", "black"]
    out = run_cli("moisture", *[str(photos[n][1]) for n in names], "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    frames = {Path(f["image"]).stem: f for f in doc["frames"]}
    assert list(frames) == names
    for f in frames.values():
        assert set(f) >= {"image", "vwc_pct", "mean_gray", "soil_fraction", "in_range", "reason"}
    for n in ("wet", "mid"):
        f = frames[n]
        assert f["in_range"] and f["reason"] is None
        assert f["vwc_pct"] == pytest.approx(_paper_curve(f["mean_gray"]), abs=0.02)
        assert f["vwc_pct"] == pytest.approx(photos[n][0], abs=5.0)
    dry = frames["dry"]
    assert dry["in_range"] is False and dry["mean_gray"] > 109
    assert dry["vwc_pct"] == pytest.approx(_paper_curve(109.0), abs=0.01)
    assert frames["weeds"]["vwc_pct"] is None and frames["weeds"]["reason"] == "too_little_soil"
    assert frames["black"]["vwc_pct"] is None and frames["black"]["reason"] == "blank"
    values = [frames[n]["vwc_pct"] for n in ("wet", "mid", "dry")]
    c = doc["combined"]
    assert c["mean"] == pytest.approx(sum(values) / 3, abs=0.01)
    assert c["min"] == pytest.approx(min(values), abs=0.01)
    assert c["max"] == pytest.approx(max(values), abs=0.01)
    assert c["spread"] == pytest.approx(max(values) - min(values), abs=0.02)


def test_text_one_line_per_image_then_combined(photos: dict) -> None:
    out = run_cli("moisture", str(photos["mid"][1]), str(photos["dry"][1]), str(photos["black"][1]))
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 4
    assert lines[0].startswith(str(photos["mid"][1])) and "VWC" in lines[0] and "grey" in lines[0]
    assert "OUT OF RANGE" in lines[1]
    assert "no estimate" in lines[2] and "blank" in lines[2]
    assert lines[3].startswith("combined:") and "from 2 of 3" in lines[3]


def test_nothing_usable_is_status_1(photos: dict) -> None:
    out = run_cli("moisture", str(photos["black"][1]), "--json")
    assert out.returncode == 1
    assert json.loads(out.stdout)["combined"] is None


def test_camera_source_goes_through_the_camera_driver(photos: dict) -> None:
    # hardware.camera treats an image path as a camera that always shows that image.
    out = run_cli("moisture", "--camera", str(photos["mid"][1]), "--json")
    assert out.returncode == 0, out.stderr
    frames = json.loads(out.stdout)["frames"]
    assert frames[0]["image"] == f"camera:{photos['mid'][1]}"
    direct = json.loads(run_cli("moisture", str(photos["mid"][1]), "--json").stdout)["frames"]
    assert frames[0]["mean_gray"] == direct[0]["mean_gray"]


def _one_line_error(out: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert "Traceback" not in out.stderr
    for needle in needles:
        assert needle in lines[0]


def test_unreadable_image_stops_before_any_output(photos: dict, tmp_path: Path) -> None:
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not a png at all")
    out = run_cli("moisture", str(photos["mid"][1]), str(junk))
    _one_line_error(out, "junk.png", "not a readable image")
    assert out.stdout == ""
    _one_line_error(run_cli("moisture", str(tmp_path / "missing.png")), "no such image")


def test_invalid_profile_names_the_key(photos: dict, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('soil = "x"\ncoefficients = [1.0, 2.0]\ngray_range = [110, 100]\n', "utf-8")
    _one_line_error(
        run_cli("moisture", str(photos["mid"][1]), "--calibration", str(bad)), "gray_range"
    )


def test_no_image_and_no_camera_and_missing_camera(tmp_path: Path) -> None:
    _one_line_error(run_cli("moisture"), "IMAGE")
    _one_line_error(run_cli("moisture", "--camera", str(tmp_path / "nocam")), "nocam")


def _absent_camera_index() -> int:
    return next(n for n in range(7, 64) if not Path(f"/dev/video{n}").exists())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="V4L2 device names")
def test_a_camera_index_with_no_device_is_one_line_and_status_2() -> None:
    n = _absent_camera_index()
    out = run_cli("moisture", "--camera", str(n), "--json")
    # One line of ours: no OpenCV `[ WARN:0@...]` lines before it.
    _one_line_error(out, f"camera {n}", "no such camera", f"/dev/video{n}")
    assert out.stdout == ""


@pytest.mark.parametrize(
    ("timeout", "expected"),
    [
        ("-1", "a number greater than 0"),
        ("0", "a number greater than 0"),
        ("nan", "a number"),
        ("soon", "a number"),
    ],
)
def test_timeout_is_checked_as_the_configs_camera_timeout_is(
    photos: dict, timeout: str, expected: str
) -> None:
    out = run_cli("moisture", str(photos["mid"][1]), "--timeout", timeout)
    # The words `[camera] timeout_s = -1` gets in a config file.
    _one_line_error(out, "argument --timeout: ", timeout, f" is not valid, expected {expected} (")
    assert out.stdout == ""
