"""One check per setting: the config file and the command line's options say the same.

`core.config.setting_value` is what `console.cli.setting` types call; these tests hold it to
the words `load_config` gives for the same value in a file, and cover `[field]
edge_overhang_mm`.
"""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import tomli_w

from core.checks import positive
from core.config import checked_value, load_config, setting_value
from core.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]
MINIMAL: dict[str, Any] = {
    "field": {"camera": "sim"},
    "robot": {"port": "/dev/ttyUSB0"},
    "network": {"port": "/dev/ttyUSB1"},
    "sensors": [{"subfield": "S1", "node": "0013A20041A70001"}],
}


def file_error(tmp_path: Path, key: str, value: Any) -> str:
    """What `load_config` says about `key = value` in a file, without the file and key."""
    section, name = key.split(".")
    doc = copy.deepcopy(MINIMAL)
    doc.setdefault(section, {})[name] = value
    path = tmp_path / "fw.toml"
    path.write_text(tomli_w.dumps(doc), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    prefix = f"{path}: {key}: "
    assert str(info.value).startswith(prefix), str(info.value)
    return str(info.value).removeprefix(prefix)


# (config key, the command-line option that sets the same, a wrong value)
OPTIONS = [
    ("field.min_white", "map --min-white", 0),
    ("field.min_white", "map --min-white", 1.5),
    ("field.clearance_mm", "map --clearance-mm", -1),
    ("camera.timeout_s", "moisture --timeout", -1),
    ("network.baudrate", "sensors --baud", 12345),
    ("robot.baudrate", "robot --baud", 7),
    ("robot.speed_mm_s", "robot --speed", 0),
    ("field.edge_overhang_mm", "(config only)", -5.0),
]


@pytest.mark.parametrize(("key", "option", "value"), OPTIONS)
def test_an_option_is_refused_in_the_words_the_config_file_gets(
    tmp_path: Path, key: str, option: str, value: Any
) -> None:
    with pytest.raises(ConfigError) as info:
        setting_value(key, value)
    assert str(info.value) == file_error(tmp_path, key, value)


def test_right_values_come_back_converted() -> None:
    assert setting_value("field.min_white", 1) == 1.0
    assert isinstance(setting_value("field.min_white", 1), float)
    assert setting_value("network.baudrate", 115200) == 115200
    assert setting_value("field.edge_overhang_mm", 0) == 0.0
    assert checked_value(2, float, positive) == 2.0
    with pytest.raises(ConfigError, match=r"^-1 is not valid, expected a number greater than 0$"):
        checked_value(-1, float, positive)
    with pytest.raises(ConfigError, match=r"^9600\.5 is not valid, expected an integer$"):
        setting_value("robot.baudrate", 9600.5)


def test_edge_overhang_is_read_checked_and_absent_means_the_tape(tmp_path: Path) -> None:
    path = tmp_path / "fw.toml"
    path.write_text(tomli_w.dumps(MINIMAL), encoding="utf-8")
    assert load_config(path).field.params.edge_overhang_mm is None  # the measured tape width
    doc = copy.deepcopy(MINIMAL)
    doc["field"]["edge_overhang_mm"] = 30
    path.write_text(tomli_w.dumps(doc), encoding="utf-8")
    assert load_config(path).field.params.edge_overhang_mm == 30.0
    assert file_error(tmp_path, "field.edge_overhang_mm", -1) == (
        "-1 is not valid, expected a number of 0 or more"
    )
    assert "expected a number" in file_error(tmp_path, "field.edge_overhang_mm", "wide")


def test_the_map_and_plan_options_use_the_configs_checks() -> None:
    # For `map`/`plan` (console/commands/field_map.py): --min-white 0 and --clearance-mm -1
    # refused as the config refuses them. Run as a program: one line, status 2.
    for argv, key, value in (
        (["map", "f.jpg", "--min-white", "0"], "field.min_white", 0),
        (["plan", "f.jpg", "--to", "S1", "--clearance-mm", "-1"], "field.clearance_mm", -1),
    ):
        out = subprocess.run(
            [sys.executable, "-m", "console", *argv],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=REPO,
        )
        with pytest.raises(ConfigError) as info:
            setting_value(key, value)
        assert out.returncode == 2
        assert len(out.stderr.splitlines()) == 1
        assert f"argument {argv[-2]}: {info.value}" in out.stderr
