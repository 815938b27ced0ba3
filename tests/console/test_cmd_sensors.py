"""`fieldwatch sensors` end to end: the coordinator twin on a pty, the real CLI, its output."""

from __future__ import annotations

import json
import re
import threading
from pathlib import Path

import pytest

from console.cli import main
from hardware import serialport
from hardware.sim.xbee_twin import SimRouter, XBeeCoordinatorTwin

ROUTERS = (
    SimRouter("0013A20040522BAA", 0x7D84, "S1", ("AD1",)),
    SimRouter("0013A2004052C0DE", 0x1234, "S2", ("AD0", "AD2")),
)
TRUTH = {("S1", "AD1"): 0.512, ("S2", "AD0"): 0.250, ("S2", "AD2"): 1.100}
ADDR = {"S1": "0013A20040522BAA", "S2": "0013A2004052C0DE"}


def source(node: str, channel: str, t: float) -> float:
    return TRUTH[(node, channel)]


def counts(volts: float) -> int:
    return round(volts / 1.2 * 1023)


def json_lines(out: str) -> list[dict]:
    lines = [line for line in out.splitlines() if line.strip()]
    return [json.loads(line) for line in lines]


@pytest.mark.parametrize(("mode", "api_mode"), [("api1", 1), ("api2", 2), ("text", 0)])
def test_json_one_object_per_reading(
    mode: str, api_mode: int, capsys: pytest.CaptureFixture[str]
) -> None:
    with XBeeCoordinatorTwin(ROUTERS, api_mode=api_mode, interval_s=0.05, source=source) as twin:
        status = main(["sensors", "--port", twin.port, "--mode", mode, "--count", "6", "--json"])
    assert status == 0
    records = json_lines(capsys.readouterr().out)
    assert len(records) == 6
    for r in records:
        node = r["node"] if mode == "text" else next(k for k, v in ADDR.items() if v == r["node"])
        assert r["raw"] == counts(TRUTH[(node, r["channel"])])
        assert r["volts"] == pytest.approx(r["raw"] * 1.2 / 1023, abs=1e-4)
        assert r["time"].endswith("Z")
        assert r["dropped_bytes"] >= 0 and r["bad_frames"] == 0
        assert "subfield" not in r  # no config, no conversion
    assert {r["channel"] for r in records} == {"AD0", "AD1", "AD2"}


def write_config(tmp_path: Path, port: str, mode: str) -> Path:
    path = tmp_path / "field.toml"
    path.write_text(
        f"""
[field]
camera = "sim"

[robot]
port = "sim"

[network]
port = "{port}"
mode = "{mode}"

[[sensors]]
subfield = "S1"
node = "0013a20040522baa"
channel = "AD1"

[[sensors]]
subfield = "S2"
node = "0013A2004052C0DE"
channel = "AD2"
divider = 2.0
dry_v = 2.4
wet_v = 1.2
wet_pct = 40.0
""",
        encoding="utf-8",
    )
    return path


def test_config_gives_subfield_and_moisture(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with XBeeCoordinatorTwin(ROUTERS, api_mode=2, interval_s=0.05, source=source) as twin:
        config = write_config(tmp_path, twin.port, "api2")
        status = main(["sensors", "--config", str(config), "--count", "6", "--json"])
    assert status == 0
    by = {(r["node"], r["channel"]): r for r in json_lines(capsys.readouterr().out)}
    s1 = by[(ADDR["S1"], "AD1")]
    pin = counts(0.512) * 1.2 / 1023
    assert s1["subfield"] == "S1"
    assert s1["sensor_v"] == pytest.approx(pin * 5 / 1.2, abs=1e-3)
    # Default two-point curve: 4.2 V -> 0 %, 1.5 V -> 50 %.
    assert s1["vwc_pct"] == pytest.approx((4.2 - pin * 5 / 1.2) / 2.7 * 50, abs=0.01)
    s2 = by[(ADDR["S2"], "AD2")]
    pin2 = counts(1.1) * 1.2 / 1023
    assert s2["subfield"] == "S2" and s2["sensor_v"] == pytest.approx(pin2 * 2, abs=1e-3)
    assert s2["vwc_pct"] == pytest.approx((2.4 - pin2 * 2) / 1.2 * 40, abs=0.01)
    unconfigured = by[(ADDR["S2"], "AD0")]
    assert unconfigured["subfield"] is None and unconfigured["vwc_pct"] is None


def test_human_output_shows_readings_and_drop_counts(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    with XBeeCoordinatorTwin(ROUTERS[:1], api_mode=1, interval_s=0.05, source=source) as twin:
        opened = serialport.serial.serial_for_url

        def open_then_fault(*args: object, **kwargs: object) -> object:
            # The faults go on the line once the port is open: opening flushes its input,
            # and bytes sent before it (a slow start on a loaded machine) never arrive.
            port = opened(*args, **kwargs)
            twin.inject_garbage(b"\x01\x02\x03\x04")
            twin.corrupt_next(1)
            return port

        monkeypatch.setattr(serialport.serial, "serial_for_url", open_then_fault)
        status = main(["sensors", "--port", twin.port, "--mode", "api1", "--count", "2"])
    assert status == 0
    out = capsys.readouterr().out.splitlines()
    readings = [line for line in out if ADDR["S1"] in line]
    assert len(readings) == 2 and all(f" {counts(0.512)} " in line for line in readings)
    assert out[-1].startswith("-- 2 readings;")
    assert "bad frames 1" in out[-1]
    assert any(line.startswith("-- frames") for line in out[:-1])  # drops shown when they happen


def test_missing_port_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(["sensors", "--port", str(tmp_path / "ttyUSB0"), "--count", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1
    assert "no such serial port" in err[0]


def test_no_port_at_all_is_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sensors"]) == 2
    assert "--port" in capsys.readouterr().err


def test_silent_coordinator_with_idle_timeout_is_exit_1(capsys: pytest.CaptureFixture[str]) -> None:
    with XBeeCoordinatorTwin(ROUTERS, api_mode=1, interval_s=0.05, source=source) as twin:
        twin.silence()
        status = main(["sensors", "--port", twin.port, "--idle-timeout", "0.6", "--json"])
    captured = capsys.readouterr()
    assert status == 1 and captured.out == ""
    assert "no reading for 0.6 s" in captured.err


def test_simulated_network_runs_the_paper_sensors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sensors", "--port", "sim", "--count", "5", "--json"]) == 0
    records = json_lines(capsys.readouterr().out)
    assert sorted(r["subfield"] for r in records) == ["S1", "S2", "S3", "S4", "S5"]
    assert all(0 <= r["vwc_pct"] <= 100 for r in records)


REPO = Path(__file__).resolve().parents[2]


def example_config_all_sim(tmp_path: Path) -> Path:
    """fieldwatch.example.toml with every device `"sim"`, as a first try of it would be."""
    text = (REPO / "fieldwatch.example.toml").read_text(encoding="utf-8")
    text = re.sub(r'^(port|camera|source) = "[^"]*"', r'\1 = "sim"', text, flags=re.M)
    path = tmp_path / "example-sim.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_the_example_config_on_the_simulated_network_matches_every_sensor(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # S3 is configured by its node identifier ("SOIL-3"), the others by address: the very
    # first round of readings must already find all five.
    config = example_config_all_sim(tmp_path)
    assert main(["sensors", "--config", str(config), "--count", "5", "--json"]) == 0
    records = json_lines(capsys.readouterr().out)
    assert sorted(r["subfield"] for r in records) == ["S1", "S2", "S3", "S4", "S5"]
    s3 = next(r for r in records if r["subfield"] == "S3")
    assert s3["name"] == "SOIL-3" and s3["vwc_pct"] is not None


@pytest.mark.parametrize(
    ("option", "value", "expected"),
    [
        ("--baud", "12345", "a baud rate: one of 1200, 2400, 4800, 9600"),
        ("--idle-timeout", "-1", "a number greater than 0"),
        ("--idle-timeout", "0", "a number greater than 0"),
    ],
)
def test_options_are_checked_in_the_configs_words(
    option: str, value: str, expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as done:
        main(["sensors", "--port", "sim", option, value])
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert f"argument {option}: {value} is not valid, expected {expected}" in err


def test_text_mode_counts_use_the_configs_adc_bits(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "twelve-bit.toml"
    with XBeeCoordinatorTwin(ROUTERS, api_mode=0, interval_s=0, source=source) as twin:
        path.write_text(
            f"""
[field]
camera = "sim"

[robot]
port = "sim"

[network]
port = "{twin.port}"
mode = "text"

[[sensors]]
subfield = "S7"
node = "S7"
adc_bits = 12
divider = 2.0
""",
            encoding="utf-8",
        )
        done = threading.Event()

        def node_s7() -> None:  # a 12-bit sensor node talking through a transparent router
            while not done.wait(0.05):
                twin.inject_garbage(b"S7 AD1 3000\r\n")

        sender = threading.Thread(target=node_s7, daemon=True)
        sender.start()
        try:
            status = main(
                ["sensors", "--config", str(path), "--count", "1", "--idle-timeout", "3", "--json"]
            )
        finally:
            done.set()
            sender.join()
    assert status == 0, capsys.readouterr().err
    (record,) = json_lines(capsys.readouterr().out)
    pin = 3000 * 1.2 / 4095  # 12 bits, the default 1.2 V reference
    assert record["subfield"] == "S7" and record["raw"] == 3000
    assert record["volts"] == pytest.approx(pin, abs=1e-4)
    assert record["sensor_v"] == pytest.approx(pin * 2.0, abs=1e-4)
    assert record["state"] == "ok" and record["bad_frames"] == 0
