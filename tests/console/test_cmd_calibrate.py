"""`fieldwatch calibrate` run as a program: the Table II fit, profiles out, bad input."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import cv2
import pytest

from core.calibration import load_profile
from hardware.sim.soil_image import render_soil

REPO = Path(__file__).resolve().parents[2]
TABLE2_REL = "data/table2-gray-vs-moisture.csv"


def run_cli(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "console", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=cwd,
    )


def _table2() -> str:
    """The paper's Table II as the repository ships it (what the docs tell users to run)."""
    return TABLE2_REL


DOCUMENTED_RUN = re.compile(r"`fieldwatch calibrate (\S+\.csv)`.{0,300}?prints\s+`([^`]+)`", re.S)


def test_the_documented_calibration_runs_as_written() -> None:
    # docs/moisture.md names a file and the equation it gives: both as a user gets them,
    # from the top of a checkout (no `../shared/...`: users have only the repository).
    text = (REPO / "docs" / "moisture.md").read_text(encoding="utf-8")
    runs = [(m.group(1), m.group(2)) for m in DOCUMENTED_RUN.finditer(text)]
    assert runs, "docs/moisture.md shows no calibrate run"
    for csv_path, equation in runs:
        assert (REPO / csv_path).is_file(), csv_path
        assert not csv_path.startswith(".."), csv_path
        out = run_cli("calibrate", csv_path)
        assert out.returncode == 0, out.stderr
        assert f"# {equation}" in out.stdout.splitlines()


def test_table2_chooses_order_2_and_prints_the_papers_coefficients(tmp_path: Path) -> None:
    out = run_cli("calibrate", _table2())
    assert out.returncode == 0, out.stderr
    equation = next(line for line in out.stdout.splitlines() if "vwc_pct =" in line)
    numbers = [float(n) for n in re.findall(r"\d+\.\d+", equation)]
    signs = re.findall(r"= (-?)\S+ g\^2 ([-+]) \S+ g ([-+])", equation)
    assert signs == [("", "-", "+")], equation
    a, b, c = numbers
    assert (round(a, 4), round(b, 3), round(c, 2)) == (0.0544, 14.984, 996.78)
    assert "order 2" in out.stdout
    # Without --out, stdout is the profile itself (the report as TOML comments).
    profile_file = tmp_path / "p.toml"
    profile_file.write_text(out.stdout, encoding="utf-8")
    p = load_profile(profile_file)
    assert (round(p.coefficients[0], 4), round(p.coefficients[1], 3)) == (0.0544, -14.984)
    assert round(p.coefficients[2], 2) == 996.78
    assert p.gray_range == (98.0, 109.0)
    assert p.stats is not None and p.stats.order == 2 and p.stats.n == 9


def test_order_1_on_request_and_json(tmp_path: Path) -> None:
    out = run_cli("calibrate", _table2(), "--order", "1", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["order"] == 1 and len(doc["coefficients"]) == 2
    assert doc["profile"]["coefficients"] == doc["coefficients"]
    assert set(doc) >= {"mse", "loo_mse", "r2", "gray_range", "n"}


def test_out_writes_a_profile_and_prints_the_report(tmp_path: Path) -> None:
    target = tmp_path / "loam.toml"
    out = run_cli(
        "calibrate", _table2(), "--soil", "test loam", "--normalize", "card",
        "--card", "0.8,0,0.2,0.15", "--card-gray", "120", "--out", str(target),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "MSE" in out.stdout and "LOO MSE" in out.stdout and "R²" in out.stdout
    assert f"wrote {target}" in out.stdout
    p = load_profile(target)
    assert p.soil == "test loam"
    assert p.normalization == "card"
    assert p.card_rect == (0.8, 0.0, 0.2, 0.15) and p.card_gray == 120.0
    assert tomllib.loads(target.read_text())["fitted_from"] == "table2-gray-vs-moisture.csv"


def test_calibrating_from_photos_then_measuring_other_photos(tmp_path: Path) -> None:
    rows = ["image,vwc_pct"]
    for i, vwc in enumerate((5, 10, 15, 20, 25, 30, 35, 40, 45, 50)):
        im = render_soil(float(vwc), clutter=0.1, seed=300 + i)
        assert cv2.imwrite(str(tmp_path / f"cal-{vwc}.png"), im.frame)
        rows.append(f"cal-{vwc}.png,{vwc}")
    (tmp_path / "samples.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    out = run_cli("calibrate", "samples.csv", "--out", "mine.toml", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    checks = []
    for i, vwc in enumerate((12.0, 33.0, 47.0)):
        im = render_soil(vwc, clutter=0.25, shadows=0.1, noise=3.0, seed=900 + i)
        name = tmp_path / f"check-{i}.png"
        assert cv2.imwrite(str(name), im.frame)
        checks.append((vwc, str(name)))
    out = run_cli(
        "moisture", *[n for _, n in checks], "--calibration", str(tmp_path / "mine.toml"), "--json"
    )
    assert out.returncode == 0, out.stderr
    frames = json.loads(out.stdout)["frames"]
    for (vwc, _), frame in zip(checks, frames, strict=True):
        assert frame["vwc_pct"] == pytest.approx(vwc, abs=2.5)


def _one_line_error(out: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    for needle in needles:
        assert needle in lines[0]
    assert "Traceback" not in out.stderr


def test_bad_row_names_the_line(tmp_path: Path) -> None:
    (tmp_path / "s.csv").write_text("mean_gray,vwc_pct\n100,20\n101,30\nabc,40\n", "utf-8")
    _one_line_error(run_cli("calibrate", str(tmp_path / "s.csv")), "line 4", "abc")


def test_too_few_points(tmp_path: Path) -> None:
    (tmp_path / "s.csv").write_text("mean_gray,vwc_pct\n100,20\n101,30\n102,35\n", "utf-8")
    _one_line_error(run_cli("calibrate", str(tmp_path / "s.csv"), "--order", "2"), "at least 4")


def test_missing_samples_and_bad_card(tmp_path: Path) -> None:
    _one_line_error(run_cli("calibrate", str(tmp_path / "none.csv")), "no such samples file")
    (tmp_path / "s.csv").write_text("mean_gray,vwc_pct\n100,20\n101,30\n103,35\n", "utf-8")
    _one_line_error(run_cli("calibrate", str(tmp_path / "s.csv"), "--card", "1,2"), "--card")
