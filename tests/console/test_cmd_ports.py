"""`fieldwatch ports` through the real CLI, checked against pyserial's own port list."""

from __future__ import annotations

import json

import serial.tools.list_ports

from console.cli import main


def test_ports_json_lists_what_pyserial_sees(capsys):
    assert main(["ports", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert isinstance(doc, list)
    assert sorted(p["device"] for p in doc) == sorted(
        p.device for p in serial.tools.list_ports.comports()
    )
    for entry in doc:
        assert set(entry) >= {"device", "description", "hwid", "vid", "pid", "likely_xbee"}
        assert isinstance(entry["likely_xbee"], bool)


def test_ports_text_names_every_port(capsys):
    assert main(["ports"]) == 0
    out = capsys.readouterr().out
    devices = [p.device for p in serial.tools.list_ports.comports()]
    if devices:
        for device in devices:
            assert device in out
    else:
        assert "no serial ports found" in out
