"""The coordinator twin as Digi's own library sees it, and its AT, text and fault behaviour."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator

import pytest
from digi.xbee.devices import RemoteXBeeDevice, XBeeDevice
from digi.xbee.exception import TransmitException
from digi.xbee.io import IOLine
from digi.xbee.models.address import XBee64BitAddress
from digi.xbee.models.mode import OperatingMode
from digi.xbee.models.protocol import Role, XBeeProtocol

from hardware.serialport import open_serial
from hardware.sim.xbee_twin import SimRouter, XBeeCoordinatorTwin
from hardware.xbee import FrameDecoder, encode_frame
from hardware.xbee_frames import ATCommand, ATResponse, IOSampleFrame, parse_frame

ROUTERS = (
    SimRouter("0013A20040522BAA", 0x7D84, "S1", ("AD1",)),
    SimRouter("0013A2004052C0DE", 0x1234, "S2", ("AD0", "AD2")),
)
TRUTH = {("S1", "AD1"): 0.512, ("S2", "AD0"): 0.250, ("S2", "AD2"): 1.100}


def source(node: str, channel: str, t: float) -> float:
    return TRUTH[(node, channel)]


def counts(volts: float) -> int:
    return round(volts / 1.2 * 1023)


@pytest.fixture(params=[1, 2], ids=["api1", "api2"])
def digi(request: pytest.FixtureRequest) -> Iterator[tuple[XBeeCoordinatorTwin, XBeeDevice]]:
    with XBeeCoordinatorTwin(
        ROUTERS, api_mode=request.param, interval_s=0.05, source=source
    ) as twin:
        device = XBeeDevice(twin.port, 9600)
        device.set_sync_ops_timeout(5)  # generous: a shared, busy machine
        device.open()
        try:
            yield twin, device
        finally:
            device.close()


def test_digi_xbee_opens_the_twin_as_a_zigbee_coordinator(
    digi: tuple[XBeeCoordinatorTwin, XBeeDevice],
) -> None:
    twin, device = digi
    assert device.get_protocol() == XBeeProtocol.ZIGBEE
    assert device.get_role() == Role.COORDINATOR
    assert str(device.get_64bit_addr()) == "0013A20041A7B2C3"
    assert device.get_node_id() == "FIELD-COORD"
    expected = OperatingMode.API_MODE if twin.api_mode == 1 else OperatingMode.ESCAPED_API_MODE
    assert device.operating_mode == expected
    # digi-xbee read these with queued (0x09) AT commands, as it does with real radios.
    assert {c.command for c in twin.at_log} >= {"AP", "HV", "VR", "SH", "SL", "NI", "MY", "CE"}


def test_digi_xbee_receives_the_twins_io_samples(
    digi: tuple[XBeeCoordinatorTwin, XBeeDevice],
) -> None:
    _, device = digi
    got: dict[str, object] = {}
    both = threading.Event()

    def on_sample(sample, remote, when) -> None:  # type: ignore[no-untyped-def]
        got[str(remote.get_64bit_addr())] = sample
        if len(got) == 2:
            both.set()

    device.add_io_sample_received_callback(on_sample)
    assert both.wait(5), f"digi-xbee got samples from {sorted(got)} only"
    s1, s2 = got["0013A20040522BAA"], got["0013A2004052C0DE"]
    assert s1.get_analog_value(IOLine.DIO1_AD1) == counts(0.512)  # type: ignore[attr-defined]
    assert s2.get_analog_value(IOLine.DIO0_AD0) == counts(0.250)  # type: ignore[attr-defined]
    assert s2.get_analog_value(IOLine.DIO2_AD2) == counts(1.100)  # type: ignore[attr-defined]
    assert s1.power_supply_value == 3300  # type: ignore[attr-defined]


def test_digi_xbee_discovers_the_routers_with_their_names(
    digi: tuple[XBeeCoordinatorTwin, XBeeDevice],
) -> None:
    twin, device = digi
    twin.params["NT"] = b"\x20"  # discovery time 3.2 s, the shortest Zigbee allows
    network = device.get_network()
    network.start_discovery_process()
    deadline = time.monotonic() + 30
    while network.is_discovery_running() and time.monotonic() < deadline:
        time.sleep(0.05)
    # digi-xbee's own parse of the twin's ND answers: address, 16-bit address, NI, role.
    found = {
        (str(r.get_64bit_addr()), str(r.get_16bit_addr()), r.get_node_id(), r.get_role())
        for r in network.get_devices()
    }
    assert found == {(r.addr64, f"{r.addr16:04X}", r.node_id, Role.ROUTER) for r in ROUTERS}


def test_digi_xbee_sets_parameters_applied_or_queued(
    digi: tuple[XBeeCoordinatorTwin, XBeeDevice],
) -> None:
    twin, device = digi
    device.set_parameter("NJ", b"\x3c")  # 0x08: applied at once
    assert twin.params["NJ"] == b"\x3c"
    assert device.get_parameter("NJ") == b"\x3c"
    device.enable_apply_changes(False)
    device.set_parameter("IR", b"\x03\xe8")  # 0x09: queued
    assert twin.params["IR"] == b"\x00\x00"
    device.apply_changes()  # AC
    assert twin.params["IR"] == b"\x03\xe8"


def test_digi_xbee_remote_at_and_transmit(digi: tuple[XBeeCoordinatorTwin, XBeeDevice]) -> None:
    twin, device = digi
    valve = RemoteXBeeDevice(device, XBee64BitAddress.from_hex_string("0013A2004052C0DE"))
    valve.set_parameter("D4", b"\x05")  # switch the remote pin high: a valve, later
    assert twin.remote_params["0013A2004052C0DE"]["D4"] == b"\x05"
    device.send_data(valve, "S2 confirmed")
    assert ("0013A2004052C0DE", b"S2 confirmed") in twin.transmissions
    nobody = RemoteXBeeDevice(device, XBee64BitAddress.from_hex_string("0013A200DEADBEEF"))
    with pytest.raises(TransmitException):
        device.send_data(nobody, "anyone?")


def exchange(port: str, frame: bytes, escaped: bool) -> list[object]:
    """Write one frame on a real port, return the frames that come back within 1 s."""
    with open_serial(port, timeout_s=0.1) as ser:
        ser.reset_input_buffer()
        ser.write(encode_frame(frame, escaped=escaped))
        decoder = FrameDecoder(escaped)
        out: list[object] = []
        for _ in range(10):
            out += [parse_frame(f) for f in decoder.feed(ser.read(256))]
            if any(isinstance(f, ATResponse) for f in out):
                break
        return out


@pytest.mark.parametrize(
    ("command", "parameter", "status", "data"),
    [
        ("SH", b"", 0, bytes.fromhex("0013A200")),
        ("SL", b"", 0, bytes.fromhex("41A7B2C3")),
        ("CE", b"", 0, b"\x01"),
        ("QQ", b"", 2, b""),  # not a command
        ("SH", b"\x00", 3, b""),  # read-only
    ],
)
def test_local_at_replies(command: str, parameter: bytes, status: int, data: bytes) -> None:
    with XBeeCoordinatorTwin(ROUTERS, api_mode=2, interval_s=0, source=source) as twin:
        replies = exchange(twin.port, ATCommand(0x33, command, parameter).build(), escaped=True)
    assert ATResponse(0x33, command, status, data) in replies


def test_frame_id_zero_gets_no_reply() -> None:
    with XBeeCoordinatorTwin(ROUTERS, api_mode=1, interval_s=0, source=source) as twin:
        replies = exchange(twin.port, ATCommand(0, "NJ", b"\x10").build(), escaped=False)
        assert not any(isinstance(f, ATResponse) for f in replies)
        assert twin.params["NJ"] == b"\x10"


def test_switching_ap_changes_the_encoding_after_the_reply() -> None:
    with XBeeCoordinatorTwin(ROUTERS, api_mode=1, interval_s=0, source=source) as twin:
        replies = exchange(twin.port, ATCommand(1, "AP", b"\x02").build(), escaped=False)
        assert ATResponse(1, "AP", 0, b"") in replies
        with open_serial(twin.port, timeout_s=0.1) as ser:
            twin.send_samples()
            raw = b"".join(ser.read(256) for _ in range(3))
    # S1's 16-bit address 0x7D84 goes out escaped now.
    assert b"\x7d\x5d\x84" in raw
    frames = [parse_frame(f) for f in FrameDecoder(escaped=True).feed(raw)]
    assert [f.node for f in frames if isinstance(f, IOSampleFrame)] == [
        "0013A20040522BAA",
        "0013A2004052C0DE",
    ]


@pytest.mark.parametrize("volts", [False, True], ids=["counts", "volts"])
def test_text_mode_lines(volts: bool) -> None:
    with (
        XBeeCoordinatorTwin(
            ROUTERS, api_mode=0, interval_s=0, source=source, text_volts=volts
        ) as twin,
        open_serial(twin.port, timeout_s=0.1) as ser,
    ):
        twin.send_samples()
        raw = b"".join(ser.read(256) for _ in range(3))
    if volts:
        assert raw == b"S1 0.512V\r\nS2 AD0 0.250V\r\nS2 AD2 1.100V\r\n"
    else:
        assert (
            raw
            == f"S1 {counts(0.512)}\r\nS2 AD0 {counts(0.25)}\r\nS2 AD2 {counts(1.1)}\r\n".encode()
        )


def test_interval_follows_the_injected_time() -> None:
    now = [1000.0]
    twin = XBeeCoordinatorTwin(
        ROUTERS[:1], api_mode=1, interval_s=10.0, source=source, time_fn=lambda: now[0]
    )
    decoder = FrameDecoder(escaped=False)

    def sample_frames(raw: bytes) -> list[IOSampleFrame]:
        return [f for f in map(parse_frame, decoder.feed(raw)) if isinstance(f, IOSampleFrame)]

    with twin, open_serial(twin.port, timeout_s=0.1) as ser:
        assert sample_frames(ser.read(64) + ser.read(64)) == []  # time stands still
        now[0] += 10.0
        assert len(sample_frames(ser.read(64))) == 1
    assert twin.samples_sent == 1


def test_unplug_removes_the_port_and_replug_brings_it_back() -> None:
    with XBeeCoordinatorTwin(ROUTERS, api_mode=1, interval_s=0, source=source) as twin:
        path = twin.port
        assert os.path.realpath(path) == twin.device
        twin.unplug()
        assert not os.path.lexists(path) and not twin.plugged
        twin.replug()
        assert twin.port == path and twin.plugged and os.path.realpath(path) == twin.device
        replies = exchange(path, ATCommand(5, "NI").build(), escaped=False)
        assert ATResponse(5, "NI", 0, b"FIELD-COORD") in replies


def test_garbage_and_corruption_reach_the_wire() -> None:
    twin = XBeeCoordinatorTwin(ROUTERS[:1], api_mode=2, interval_s=0, source=source)
    with twin, open_serial(twin.port, timeout_s=0.1) as ser:
        ser.reset_input_buffer()
        twin.inject_garbage(b"\x01\x02\x03")
        twin.corrupt_next()
        twin.send_samples()
        twin.send_samples()
        raw = b"".join(ser.read(256) for _ in range(3))
    decoder = FrameDecoder(escaped=True)
    samples = [f for f in map(parse_frame, decoder.feed(raw)) if isinstance(f, IOSampleFrame)]
    assert len(samples) == 1 and decoder.bad_frames == 1 and decoder.dropped_bytes >= 3


def test_nonsense_frames_do_not_stop_the_twin() -> None:
    with XBeeCoordinatorTwin(ROUTERS, api_mode=1, interval_s=0, source=source) as twin:
        exchange(twin.port, b"\x08\x01\xff\xfe", escaped=False)  # AT name not ASCII
        exchange(twin.port, b"\x17\x01\x00", escaped=False)  # remote AT cut short
        replies = exchange(twin.port, ATCommand(9, "NI").build(), escaped=False)
    assert ATResponse(9, "NI", 0, b"FIELD-COORD") in replies
