"""XBee API codec against Digi's published example frames and digi-xbee's own packet classes."""

from __future__ import annotations

import pytest
from digi.xbee.models.address import XBee16BitAddress, XBee64BitAddress
from digi.xbee.models.mode import OperatingMode
from digi.xbee.models.status import ATCommandStatus
from digi.xbee.models.status import ModemStatus as DigiModemStatus
from digi.xbee.models.status import TransmitStatus as DigiTxStatus
from digi.xbee.packets import common as dp
from digi.xbee.packets import factory
from digi.xbee.packets.base import XBeeAPIPacket

from hardware.xbee import FrameDecoder, TextReading, checksum, encode_frame, parse_text_line
from hardware.xbee_frames import (
    ATCommand,
    ATResponse,
    FrameError,
    IOSampleFrame,
    ModemStatus,
    ReceivePacket,
    RemoteATCommand,
    RemoteATResponse,
    TransmitRequest,
    TransmitStatus,
    UnknownFrame,
    format_addr64,
    parse_addr64,
    parse_frame,
)

# Published examples from Digi's user guides, byte for byte.
# XBee/XBee-PRO S2C Zigbee guide, "I/O Data Sample Rx Indicator - 0x92": node
# 0013A20040522BAA / 7D84, AD1 analog, DIO2 and DIO4 digital inputs high, DIO3 output low.
DIGI_IO_SAMPLE = bytes.fromhex(
    "7E 00 14 92 00 13 A2 00 40 52 2B AA 7D 84 01 01 00 1C 02 00 14 02 25 F5"
)
# AT Command 0x08 examples: query NJ and NH (frame id 0x52), set BD=8 and BD=0x04B0.
DIGI_AT_NJ = bytes.fromhex("7E 00 04 08 52 4E 4A 0D")
DIGI_AT_NH = bytes.fromhex("7E 00 04 08 52 4E 48 0F")
DIGI_AT_BD8 = bytes.fromhex("7E 00 05 08 01 42 44 08 68")
DIGI_AT_BD1200 = bytes.fromhex("7E 00 06 08 01 42 44 04 B0 BC")
# Remote AT command 0x17: BH=1 on 0013A20040401122, apply changes.
DIGI_REMOTE_BH = bytes.fromhex("7E 00 10 17 01 00 13 A2 00 40 40 11 22 FF FE 02 42 48 01 F5")
# Transmit request 0x10 "TxData0A" to 0013A200400A0127 as printed for AP=2 (0x13 escaped).
DIGI_TX_ESCAPED = bytes.fromhex(
    "7E 00 16 10 01 00 7D 33 A2 00 40 0A 01 27 FF FE 00 00 54 78 44 61 74 61 30 41 7D 33"
)
# The escaping example of every API guide: 0x11 (XON) in the frame data.
DIGI_ESC_RAW = bytes.fromhex("7E 00 02 23 11 CB")
DIGI_ESC_ESCAPED = bytes.fromhex("7E 00 02 23 7D 31 CB")


def decode_one(raw: bytes, escaped: bool) -> bytes:
    decoder = FrameDecoder(escaped)
    frames = decoder.feed(raw)
    assert len(frames) == 1, (frames, decoder.bad_frames, decoder.dropped_bytes)
    assert decoder.dropped_bytes == 0 and decoder.bad_frames == 0
    return frames[0]


# --- Digi's published frames ------------------------------------------------------------


def test_digi_io_sample_example_decodes_to_the_documented_fields() -> None:
    frame = parse_frame(decode_one(DIGI_IO_SAMPLE, escaped=False))
    assert isinstance(frame, IOSampleFrame)
    assert frame.node == "0013A20040522BAA"
    assert frame.addr16 == 0x7D84
    assert frame.options == 0x01 and frame.num_samples == 1
    assert frame.digital_mask == 0x001C  # DIO2, DIO3, DIO4
    assert frame.digital == 0x0014  # DIO2 and DIO4 high, DIO3 low
    assert frame.channels == ("AD1",)
    assert frame.analog_by_channel() == {"AD1": 0x0225}
    assert frame.supply is None


def test_digi_io_sample_example_round_trips_in_both_modes() -> None:
    data = decode_one(DIGI_IO_SAMPLE, escaped=False)
    assert encode_frame(data, escaped=False) == DIGI_IO_SAMPLE
    escaped = encode_frame(data, escaped=True)
    # 0x13 of the address and 0x7D of the 16-bit address are escaped in mode 2.
    assert escaped == bytes.fromhex(
        "7E 00 14 92 00 7D 33 A2 00 40 52 2B AA 7D 5D 84 01 01 00 1C 02 00 14 02 25 F5"
    )
    assert decode_one(escaped, escaped=True) == data
    assert parse_frame(data).build() == data


@pytest.mark.parametrize(
    ("raw", "frame_id", "command", "parameter"),
    [
        (DIGI_AT_NJ, 0x52, "NJ", b""),
        (DIGI_AT_NH, 0x52, "NH", b""),
        (DIGI_AT_BD8, 0x01, "BD", b"\x08"),
        (DIGI_AT_BD1200, 0x01, "BD", b"\x04\xb0"),
    ],
)
def test_digi_at_command_examples(
    raw: bytes, frame_id: int, command: str, parameter: bytes
) -> None:
    frame = parse_frame(decode_one(raw, escaped=False))
    assert frame == ATCommand(frame_id, command, parameter, queued=False)
    assert encode_frame(frame.build(), escaped=False) == raw


def test_digi_remote_at_example() -> None:
    frame = parse_frame(decode_one(DIGI_REMOTE_BH, escaped=False))
    assert frame == RemoteATCommand(
        frame_id=1, addr64=0x0013A20040401122, command="BH", parameter=b"\x01", options=0x02
    )
    assert frame.addr16 == 0xFFFE
    assert encode_frame(frame.build(), escaped=False) == DIGI_REMOTE_BH


def test_digi_escaped_transmit_request_example() -> None:
    frame = parse_frame(decode_one(DIGI_TX_ESCAPED, escaped=True))
    assert frame == TransmitRequest(
        frame_id=1, addr64=0x0013A200400A0127, data=b"TxData0A", addr16=0xFFFE
    )
    assert encode_frame(frame.build(), escaped=True) == DIGI_TX_ESCAPED


def test_digi_escaping_example_and_checksum() -> None:
    assert checksum(bytes.fromhex("23 11")) == 0xCB
    assert encode_frame(bytes.fromhex("23 11"), escaped=False) == DIGI_ESC_RAW
    assert encode_frame(bytes.fromhex("23 11"), escaped=True) == DIGI_ESC_ESCAPED
    assert decode_one(DIGI_ESC_ESCAPED, escaped=True) == bytes.fromhex("23 11")
    assert parse_frame(bytes.fromhex("23 11")) == UnknownFrame(0x23, b"\x11")


def test_length_and_checksum_bytes_are_escaped_too() -> None:
    data = bytes(range(0x11)) + bytes(0x7D - 0x11)  # length 0x7D -> escaped length byte
    raw = encode_frame(data, escaped=True)
    assert raw[1:4] == b"\x00\x7d\x5d"
    assert decode_one(raw, escaped=True) == data
    # Find frame data whose checksum is 0x7E: the checksum must be escaped as 7D 5E.
    payload = next(bytes((0x01, b)) for b in range(256) if checksum(bytes((0x01, b))) == 0x7E)
    raw = encode_frame(payload, escaped=True)
    assert raw.endswith(b"\x7d\x5e")
    assert decode_one(raw, escaped=True) == payload


# --- digi-xbee as an independent reference ----------------------------------------------

A64 = "0013A20040522BAA"
X64 = XBee64BitAddress.from_hex_string(A64)
X16 = XBee16BitAddress.from_hex_string("7D84")


def digi_and_ours() -> list[tuple[object, object]]:
    """(digi-xbee packet, our equivalent frame) pairs covering every frame type we speak."""
    io_payload = bytes.fromhex("01 0000 8F 0123 0200 03FF 0011 0CE4")  # AD0..AD3 + supply
    return [
        (
            dp.IODataSampleRxIndicatorPacket(X64, X16, 0x41, rf_data=bytearray(io_payload)),
            IOSampleFrame(
                addr64=int(A64, 16),
                addr16=0x7D84,
                options=0x41,
                digital_mask=0,
                analog_mask=0x8F,
                digital=None,
                analog=(0x0123, 0x0200, 0x03FF, 0x0011),
                supply=0x0CE4,
            ),
        ),
        (
            dp.ReceivePacket(X64, X16, 0x01, rf_data=bytearray(b"S1 612\r\n")),
            ReceivePacket(int(A64, 16), 0x7D84, 0x01, b"S1 612\r\n"),
        ),
        (
            dp.TransmitPacket(0x11, X64, XBee16BitAddress.UNKNOWN_ADDRESS, 0, 0, bytearray(b"~}")),
            TransmitRequest(0x11, int(A64, 16), b"~}"),
        ),
        (
            dp.TransmitStatusPacket(0x13, X16, 2, DigiTxStatus.ADDRESS_NOT_FOUND),
            TransmitStatus(0x13, 0x7D84, 2, 0x24, 0),
        ),
        (
            dp.ATCommPacket(0x7E, "D1", parameter=bytearray(b"\x02")),
            ATCommand(0x7E, "D1", b"\x02"),
        ),
        (
            dp.ATCommQueuePacket(0x05, "IR", parameter=bytearray(b"\x13\x88")),
            ATCommand(0x05, "IR", b"\x13\x88", queued=True),
        ),
        (
            dp.ATCommResponsePacket(0x7D, "SL", ATCommandStatus.OK, bytearray(b"\x40\x52\x2b\xaa")),
            ATResponse(0x7D, "SL", 0, b"\x40\x52\x2b\xaa"),
        ),
        (
            dp.RemoteATCommandPacket(0x01, X64, X16, 0x02, "D4", parameter=bytearray(b"\x05")),
            RemoteATCommand(0x01, int(A64, 16), "D4", b"\x05", addr16=0x7D84, options=0x02),
        ),
        (
            dp.RemoteATCommandResponsePacket(0x01, X64, X16, "D4", ATCommandStatus.OK),
            RemoteATResponse(0x01, int(A64, 16), 0x7D84, "D4", 0, b""),
        ),
        (dp.ModemStatusPacket(DigiModemStatus.COORDINATOR_STARTED), ModemStatus(6)),
    ]


@pytest.mark.parametrize("escaped", [False, True], ids=["api1", "api2"])
@pytest.mark.parametrize(("digi", "ours"), digi_and_ours(), ids=lambda x: type(x).__name__)
def test_frames_match_digi_xbee(digi: object, ours: object, escaped: bool) -> None:
    wire = bytes(digi.output(escaped=escaped))  # type: ignore[attr-defined]
    # Same bytes on the wire as digi-xbee, both ways.
    assert encode_frame(ours.build(), escaped=escaped) == wire  # type: ignore[attr-defined]
    assert parse_frame(decode_one(wire, escaped=escaped)) == ours
    # And digi-xbee's parser (it takes frames its reader has already unescaped) reads back
    # what we encode.
    ours_wire = bytearray(encode_frame(ours.build(), escaped=escaped))  # type: ignore[attr-defined]
    if escaped:
        ours_wire = XBeeAPIPacket.unescape_data(ours_wire)
    mode = OperatingMode.ESCAPED_API_MODE if escaped else OperatingMode.API_MODE
    back = factory.build_frame(ours_wire, mode)
    assert bytes(back.output(escaped=False)) == bytes(digi.output(escaped=False))  # type: ignore[attr-defined]


def test_io_sample_fields_agree_with_digi_xbee_io_sample() -> None:
    digi, ours = digi_and_ours()[0]
    sample = digi.io_sample  # type: ignore[attr-defined]
    from digi.xbee.io import IOLine

    values = {ch: sample.get_analog_value(IOLine.get(k)) for k, ch in enumerate(ours.channels)}  # type: ignore[attr-defined]
    assert values == ours.analog_by_channel()  # type: ignore[attr-defined]
    assert sample.power_supply_value == ours.supply  # type: ignore[attr-defined]


def test_io_sample_with_digital_lines_matches_digi_xbee() -> None:
    payload = bytearray.fromhex("01 0C0C 06 0408 0155 02AA")  # digital + AD1, AD2
    digi = dp.IODataSampleRxIndicatorPacket(X64, X16, 0x01, rf_data=payload)
    frame = parse_frame(decode_one(bytes(digi.output()), escaped=False))
    assert isinstance(frame, IOSampleFrame)
    assert frame.digital_mask == 0x0C0C and frame.digital == 0x0408
    assert frame.analog_by_channel() == {"AD1": 0x0155, "AD2": 0x02AA}


# --- malformed frames and the decoder's resync ------------------------------------------


def test_truncated_known_frames_raise_frame_error() -> None:
    data = decode_one(DIGI_IO_SAMPLE, escaped=False)
    with pytest.raises(FrameError):
        parse_frame(data[:-1])  # AD1 value cut
    with pytest.raises(FrameError):
        parse_frame(b"\x88\x01A")
    with pytest.raises(FrameError):
        parse_frame(b"")


@pytest.mark.parametrize("escaped", [False, True], ids=["api1", "api2"])
def test_garbage_and_bad_checksum_are_dropped_and_counted(escaped: bool) -> None:
    good = encode_frame(bytes.fromhex("08 52 4E 4A"), escaped=escaped)
    bad = bytearray(good)
    bad[-1] ^= 0x55  # wrong checksum
    stream = b"\x00\x01junk" + bytes(bad) + good + b"\xff\xfe" + good
    decoder = FrameDecoder(escaped)
    assert decoder.feed(stream) == [bytes.fromhex("08 52 4E 4A")] * 2
    assert decoder.bad_frames == 1
    assert decoder.dropped_bytes == 6 + len(bad) + 2
    assert decoder.pending == 0


@pytest.mark.parametrize("escaped", [False, True], ids=["api1", "api2"])
def test_split_anywhere_byte_by_byte(escaped: bool) -> None:
    frames = [decode_one(DIGI_IO_SAMPLE, escaped=False), bytes.fromhex("08 52 4E 4A"), b"\x7e\x7d"]
    stream = b"".join(encode_frame(f, escaped=escaped) for f in frames)
    decoder = FrameDecoder(escaped)
    out = [f for b in stream for f in decoder.feed(bytes((b,)))]
    assert out == frames


def test_mode2_frame_cut_short_by_a_start_byte_resyncs_there() -> None:
    good = encode_frame(bytes.fromhex("92") + bytes(20), escaped=True)
    decoder = FrameDecoder(escaped=True)
    # The first frame loses its tail (a radio reset mid-frame); the next start byte wins.
    out = decoder.feed(good[:9] + good)
    assert out == [bytes.fromhex("92") + bytes(20)]
    assert decoder.bad_frames == 1 and decoder.dropped_bytes == 9


def test_mode1_impossible_length_resyncs_on_next_start() -> None:
    decoder = FrameDecoder(escaped=False)
    good = encode_frame(b"\x8a\x06", escaped=False)
    out = decoder.feed(b"\x7e\xff\xff" + good)
    assert out == [b"\x8a\x06"]
    assert decoder.bad_frames == 1 and decoder.dropped_bytes == 3


def test_decoder_waits_for_the_rest_of_a_frame() -> None:
    decoder = FrameDecoder(escaped=True)
    raw = encode_frame(b"\x10\x01" + bytes(12) + b"\x7d\x7e", escaped=True)
    assert decoder.feed(raw[:-3]) == []
    assert decoder.pending == len(raw) - 3
    assert decoder.feed(raw[-3:]) == [b"\x10\x01" + bytes(12) + b"\x7d\x7e"]
    assert decoder.dropped_bytes == 0


def test_zero_length_frame_is_bad() -> None:
    decoder = FrameDecoder(escaped=False)
    assert decoder.feed(b"\x7e\x00\x00\xff" + encode_frame(b"\x8a\x00", escaped=False)) == [
        b"\x8a\x00"
    ]
    assert decoder.bad_frames == 1


def test_encode_rejects_empty_frame_data() -> None:
    with pytest.raises(ValueError):
        encode_frame(b"", escaped=False)


def test_addresses() -> None:
    assert format_addr64(0x0013A20040522BAA) == "0013A20040522BAA"
    assert parse_addr64("00:13:a2:00:40:52:2b:aa") == 0x0013A20040522BAA
    assert parse_addr64("0x0013A20040522BAA") == 0x0013A20040522BAA
    with pytest.raises(ValueError):
        parse_addr64("0013A2004052")


# --- transparent (text) convention ------------------------------------------------------


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("S1 612", TextReading("S1", "AD1", 612, None)),
        ("S1 0.93V\r", TextReading("S1", "AD1", None, 0.93)),
        ("0013a20040522baa AD2 17", TextReading("0013A20040522BAA", "AD2", 17, None)),
        ("north-bed ad0 1.100v", TextReading("north-bed", "AD0", None, 1.1)),
        ("", None),
        ("# comment", None),
        ("S1", None),
        ("S1 abc", None),
        ("S1 -3", None),
        ("S1 AD7 12", None),
        ("S1 nanV", None),
        ("S1 1 2 3", None),
    ],
)
def test_parse_text_line(line: str, expected: TextReading | None) -> None:
    assert parse_text_line(line) == expected


def test_mode2_start_byte_always_ends_a_cut_frame() -> None:
    # The cut frame claims 3 data bytes but holds one (0x7F). Read across the next
    # frame's start byte, "7F 7E 00" with checksum 02 would even pass (7F+7E+00+02 = FF):
    # only treating every unescaped 0x7E as a start keeps the next frame.
    cut = bytes.fromhex("7E 00 03 7F")
    good = DIGI_ESC_ESCAPED
    assert (0x7F + 0x7E + 0x00 + 0x02) & 0xFF == 0xFF
    decoder = FrameDecoder(escaped=True)
    assert decoder.feed(cut + good) == [bytes.fromhex("23 11")]
    assert decoder.bad_frames == 1 and decoder.dropped_bytes == len(cut)


def test_mode1_corrupt_length_does_not_swallow_the_frames_it_claims() -> None:
    a, b, c = b"\x8a\x00", bytes.fromhex("88 01 4E 49 00") + b"FIELD", b"\x8a\x06"
    first = bytearray(encode_frame(a, escaped=False))
    first[2] += 12  # the length now reaches into b: resync must restart right after a's start
    stream = bytes(first) + encode_frame(b, escaped=False) + encode_frame(c, escaped=False)
    claimed = stream[3 : 3 + first[2]]
    assert (sum(claimed) + stream[3 + first[2]]) & 0xFF != 0xFF  # checksum over it fails
    decoder = FrameDecoder(escaped=False)
    assert decoder.feed(stream) == [b, c]
    assert decoder.bad_frames == 1 and decoder.dropped_bytes == len(first)
