"""Issue 9: in API mode 1 a noise burst costs at most one frame, never the frames after it.

In mode 1 a 0x7E inside a frame is plain data, so a noise byte 0x7E looks like a start and
its two following bytes like a length. The decoder may only wait for the bytes such a
length claims when it is a length a radio could send; the burst 7E 03 F0 claims 1008 bytes,
which held every reading back for ~4.5 s at 240 B/s (84 s at the simulated field's rate).

The bound the tests hold the decoder to is Digi's, not the decoder's own constant: the
largest API frame the radios fieldwatch reads can send is a 0x11 Explicit Addressing
Command frame (20 bytes of header) carrying the largest RF payload, NP = 0xFF on Zigbee
(Digi KB "Maximum payload size for Digi RF products"; fragmentation included) and 256
bytes on the 900HP DigiMesh radios. One such frame on the wire is 4 bytes more.
"""

from __future__ import annotations

import itertools

import pytest
from digi.xbee.models.address import XBee16BitAddress, XBee64BitAddress
from digi.xbee.packets import common as dp
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from hardware.xbee import MAX_FRAME_DATA, FrameDecoder, encode_frame
from hardware.xbee_frames import IOSampleFrame, ModemStatus, ReceivePacket, parse_frame

LARGEST_DIGI_FRAME = 20 + 256
"""Frame data bytes of the largest frame a radio sends (see the module docstring)."""
ONE_FRAME = LARGEST_DIGI_FRAME + 4
"""That frame on the wire: start byte, length, frame data, checksum."""
BURST = bytes.fromhex("7E 03 F0")

A64 = 0x0013A20040522BAA
X64 = XBee64BitAddress.from_hex_string(f"{A64:016X}")
X16 = XBee16BitAddress.from_hex_string("7D84")


def field_frames() -> list[bytes]:
    """Frame data of what a coordinator sends: samples, a text packet, a status, and the
    largest frame Zigbee firmware produces (0x91 with a 255-byte fragmented payload)."""
    sample = IOSampleFrame(A64, 0x7D84, 0x01, 0, 0x82, None, (0x0225,), supply=3300)
    other = IOSampleFrame(A64 + 1, 0x1234, 0x01, 0, 0x87, None, (0x7E, 0x17E, 0x3FF), supply=3210)
    largest = dp.ExplicitRXIndicatorPacket(
        X64, X16, 0xE8, 0xE8, 0x0011, 0xC105, 0x01, rf_data=bytearray(range(255))
    )
    return [
        sample.build(),
        ReceivePacket(A64, 0x7D84, 0x01, b"S1 612\r\n").build(),
        bytes(largest.output(escaped=False))[3:-1],
        ModemStatus(2).build(),
        other.build(),
    ]


def feed_bytewise(decoder: FrameDecoder, stream: bytes) -> list[tuple[bytes, int]]:
    """Each frame out with the number of bytes fed when it came out."""
    return [(f, i + 1) for i, b in enumerate(stream) for f in decoder.feed(bytes((b,)))]


def frame_ends(start: int, wires: list[bytes]) -> list[int]:
    return list(itertools.accumulate((len(w) for w in wires), initial=start))[1:]


def test_the_largest_frames_are_digis() -> None:
    # The decoder's limit is the largest frame Digi documents, and digi-xbee agrees on the
    # size of the largest frames of both directions (0x91 in, 0x11 out, 255-byte payload).
    assert MAX_FRAME_DATA == LARGEST_DIGI_FRAME
    rx = dp.ExplicitRXIndicatorPacket(X64, X16, 1, 1, 0x11, 0xC105, 1, rf_data=bytearray(255))
    tx = dp.ExplicitAddressingPacket(1, X64, X16, 1, 1, 0x11, 0xC105, rf_data=bytearray(255))
    for packet, size in ((rx, 18 + 255), (tx, 20 + 255)):
        wire = bytes(packet.output(escaped=False))
        assert int.from_bytes(wire[1:3], "big") == size <= MAX_FRAME_DATA
        decoder = FrameDecoder(escaped=False)
        assert decoder.feed(wire) == [wire[3:-1]]


@pytest.mark.parametrize("escaped", [False, True], ids=["api1", "api2"])
def test_length_over_the_largest_frame_is_rejected_at_once(escaped: bool) -> None:
    longest = bytes(range(256)) + bytes(LARGEST_DIGI_FRAME - 256)
    decoder = FrameDecoder(escaped)
    assert decoder.feed(encode_frame(longest, escaped=escaped)) == [longest]
    # One byte more than any radio sends: bad as soon as the length is read, nothing held.
    assert decoder.feed(b"\x7e" + (LARGEST_DIGI_FRAME + 1).to_bytes(2, "big")) == []
    assert (decoder.bad_frames, decoder.pending, decoder.dropped_bytes) == (1, 0, 3)


@pytest.mark.parametrize("bytewise", [False, True], ids=["one-chunk", "byte-by-byte"])
@pytest.mark.parametrize("escaped", [False, True], ids=["api1", "api2"])
def test_issue9_burst_7e_03_f0_holds_back_no_frame(escaped: bool, bytewise: bool) -> None:
    frames = field_frames()
    wires = [encode_frame(f, escaped=escaped) for f in frames]
    # Our encoder writes the bytes digi-xbee writes, for the sample and the largest frame.
    sample = dp.IODataSampleRxIndicatorPacket(
        X64, X16, 0x01, rf_data=bytearray(bytes.fromhex("01 0000 82 0225 0CE4"))
    )
    assert bytes(sample.output(escaped=escaped)) == wires[0]
    largest = dp.ExplicitRXIndicatorPacket(
        X64, X16, 0xE8, 0xE8, 0x0011, 0xC105, 0x01, rf_data=bytearray(range(255))
    )
    assert bytes(largest.output(escaped=escaped)) == wires[2]
    assert parse_frame(frames[0]) == IOSampleFrame(
        A64, 0x7D84, 0x01, 0, 0x82, None, (0x0225,), supply=3300
    )

    stream = BURST + b"".join(wires)
    decoder = FrameDecoder(escaped)
    if bytewise:
        got = feed_bytewise(decoder, stream)
        # Every frame comes out with its own last byte: the burst delays nothing.
        assert got == list(zip(frames, frame_ends(len(BURST), wires), strict=True))
    else:
        assert decoder.feed(stream) == frames
    assert (decoder.bad_frames, decoder.dropped_bytes, decoder.pending) == (1, len(BURST), 0)


def swallowing_stream(claimed: int) -> tuple[bytes, list[bytes], list[int]]:
    """Noise whose length field reaches into the frames after it, then frames up to past
    the longest wait; returns the stream, the frames and where each one ends."""
    noise = b"\x7e" + claimed.to_bytes(2, "big") + b"\x42\x00"
    frames: list[bytes] = []
    k = 0
    while len(noise) + sum(len(encode_frame(f, escaped=False)) for f in frames) < 2 * ONE_FRAME:
        frames.append(IOSampleFrame(A64 + k, 0x7D84, 1, 0, 0x82, None, (k * 37 % 1024,)).build())
        k += 1
    wires = [encode_frame(f, escaped=False) for f in frames]
    return noise + b"".join(wires), frames, frame_ends(len(noise), wires)


@pytest.mark.parametrize(
    "claimed",
    # Plausible lengths end inside the first frame, a few frames on, one Digi frame on;
    # then lengths no radio sends that the decoder used to wait for (0x03F0 is issue 9's).
    [0x0004, 0x0010, 0x0040, LARGEST_DIGI_FRAME, LARGEST_DIGI_FRAME + 1, 0x0200, 0x03F0],
)
@pytest.mark.parametrize("bytewise", [False, True], ids=["one-chunk", "byte-by-byte"])
def test_mode1_noise_swallowing_a_frame_start_resyncs_after_the_rejected_start(
    claimed: int, bytewise: bool
) -> None:
    stream, frames, ends = swallowing_stream(claimed)
    assert stream[5] == 0x7E  # the first real frame starts inside the claimed span
    stop = 3 + claimed
    if claimed <= LARGEST_DIGI_FRAME:
        # A length a radio could send: only the failing checksum exposes the noise.
        assert (sum(stream[3:stop]) + stream[stop]) & 0xFF != 0xFF
    decoder = FrameDecoder(escaped=False)
    if bytewise:
        got = feed_bytewise(decoder, stream)
        assert [f for f, _ in got] == frames
        for (_, at), end in zip(got, ends, strict=True):
            # Held back by at most one frame after the noise, never to the claimed end.
            assert at <= max(end, 5 + ONE_FRAME)
            if claimed > LARGEST_DIGI_FRAME:
                assert at == end
    else:
        assert decoder.feed(stream) == frames
    assert (decoder.bad_frames, decoder.dropped_bytes, decoder.pending) == (1, 5, 0)


# --- the property: random noise between valid frames ------------------------------------


def bogus_starts() -> st.SearchStrategy[bytes]:
    """0x7E, a length field and a few bytes: what a decoder in mode 1 may take for a start."""
    lengths = st.one_of(
        st.integers(0, 48),  # plausible and short: judged while the next frames arrive
        st.integers(LARGEST_DIGI_FRAME - 32, LARGEST_DIGI_FRAME),  # plausible: the longest wait
        st.integers(LARGEST_DIGI_FRAME + 1, 0x0400),  # no radio sends these (7E 03 F0 is one)
        st.integers(0, 0xFFFF),
    )
    return st.tuples(lengths, st.binary(max_size=6)).map(
        lambda t: b"\x7e" + t[0].to_bytes(2, "big") + t[1]
    )


NOISE = st.lists(
    st.one_of(st.binary(min_size=1, max_size=16), bogus_starts()), min_size=1, max_size=3
).map(b"".join)
DATA = st.binary(min_size=1, max_size=40)  # 0x7E inside frames included: mode 1 sends it as is


@st.composite
def noisy_streams(
    draw: st.DrawFn,
) -> tuple[bytes, list[tuple[bytes, int, int | None]], list[int]]:
    """Valid frames with noise bursts (or frames damaged by noise) between them.

    Returns the stream, (frame data, end, end of the last noise before it or None) per
    valid frame, and the positions of the 0x7E bytes that do not start a valid frame.
    """
    out = bytearray()
    frames: list[tuple[bytes, int, int | None]] = []
    junk_starts: list[int] = []
    noise_end = None
    for burst in draw(st.lists(st.sampled_from(["none", "noise", "damaged"]), max_size=10)):
        if burst != "none":
            junk = draw(NOISE)
            if burst == "damaged":  # noise overwriting part of a frame: that frame is lost
                raw = encode_frame(draw(DATA), escaped=False)
                i = draw(st.integers(0, len(raw) - 1))
                j = draw(st.integers(i + 1, len(raw)))
                junk = raw[:i] + junk + raw[j:]
            junk_starts += [len(out) + k for k, b in enumerate(junk) if b == 0x7E]
            out += junk
            noise_end = len(out)
        data = draw(DATA)
        out += encode_frame(data, escaped=False)
        frames.append((data, len(out), noise_end))
    if draw(st.booleans()):
        junk = draw(NOISE)
        junk_starts += [len(out) + k for k, b in enumerate(junk) if b == 0x7E]
        out += junk
    # Filler without 0x7E, so that every bogus start's claimed span is complete and judged.
    out += bytes(ONE_FRAME)
    return bytes(out), frames, junk_starts


def passes_by_chance(stream: bytes, s: int) -> bool:
    """Whether the bytes a bogus start claims happen to carry a right checksum (~1/256)."""
    n = int.from_bytes(stream[s + 1 : s + 3], "big")
    stop = s + 3 + n
    return (
        n > 0 and stop < len(stream) and (sum(stream[s + 3 : stop]) + stream[stop]) & 0xFF == 0xFF
    )


@settings(max_examples=300, deadline=None)
@given(noisy_streams(), st.data())
def test_mode1_noise_delays_a_frame_by_at_most_one_frame(
    noisy: tuple[bytes, list[tuple[bytes, int, int | None]], list[int]], data: st.DataObject
) -> None:
    stream, frames, junk_starts = noisy
    # A bogus start whose claimed bytes pass the checksum is a frame as far as any mode 1
    # decoder can tell (it would swallow what it spans): API mode 2 exists for that. Leave
    # those rare draws out; every other valid frame must come out.
    assume(not any(passes_by_chance(stream, s) for s in junk_starts))
    expected = [f for f, _, _ in frames]

    assert FrameDecoder(escaped=False).feed(stream) == expected
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    decoder = FrameDecoder(escaped=False)
    parts = [stream[a:b] for a, b in itertools.pairwise([0, *cuts, len(stream)])]
    assert [f for part in parts for f in decoder.feed(part)] == expected

    got = feed_bytewise(FrameDecoder(escaped=False), stream)
    assert [f for f, _ in got] == expected
    for (_, at), (_, end, noise_end) in zip(got, frames, strict=True):
        # Out with its last byte, or at most one frame's worth of bytes after the noise.
        assert at == end if noise_end is None else at <= max(end, noise_end + ONE_FRAME)
